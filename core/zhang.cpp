#include "core/zhang.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <opencv2/calib3d.hpp>

#include "core/levenberg_marquardt.h"

namespace calibd {
namespace {

// Zhang's v_ij(H) row: h_i^T B h_j expressed linearly in b = (B11 B12 B22 B13 B23 B33).
Eigen::Matrix<double, 1, 6> Vij(const Eigen::Matrix3d& h, int i, int j) {
  Eigen::Matrix<double, 1, 6> v;
  v << h(0, i) * h(0, j), h(0, i) * h(1, j) + h(1, i) * h(0, j), h(1, i) * h(1, j),
      h(2, i) * h(0, j) + h(0, i) * h(2, j), h(2, i) * h(1, j) + h(1, i) * h(2, j),
      h(2, i) * h(2, j);
  return v;
}

// Step 4: joint LM of the pinhole part (fx fy [skew] cx cy; nothing with one view) and the
// poses, the distortion held; kept only when it lowers the SSE.
void RefinePinholePart(const CalibrationData& data, bool skew, ZhangResult* result) {
  IntrinsicsMask mask = IntrinsicsMask::Pinhole(skew);
  if (data.views.size() == 1) mask = IntrinsicsMask::None();
  LmOptions lm;
  lm.max_iterations = 50;
  lm.function_tolerance = 1e-10;
  CameraIntrinsics refined = result->intrinsics;
  std::vector<Pose> poses = result->poses;
  const LmSummary s = RefineLm(data, mask, lm, &refined, &poses);
  if (s.usable && s.final_sse_px2 <= result->sse_px2) {
    result->intrinsics = refined;
    result->poses = poses;
    result->sse_px2 = s.final_sse_px2;
  }
}

bool Homography(const CalibrationView& view, Eigen::Matrix3d* h) {
  std::vector<cv::Point2d> src, dst;
  for (int k = 0; k < view.NumPoints(); ++k) {
    src.emplace_back(view.p_in_board[k].x(), view.p_in_board[k].y());
    dst.emplace_back(view.corners_px[k].x(), view.corners_px[k].y());
  }
  const cv::Mat hm = cv::findHomography(src, dst, 0);
  if (hm.empty()) return false;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) (*h)(r, c) = hm.at<double>(r, c);
  }
  return h->allFinite();
}

Pose PoseFromHomography(const Eigen::Matrix3d& k, const Eigen::Matrix3d& h) {
  const Eigen::Matrix3d m = k.inverse() * h;
  double scale = 1.0 / m.col(0).norm();
  if (m(2, 2) * scale < 0) scale = -scale;  // the board must be in front of the camera
  Eigen::Matrix3d r;
  r.col(0) = scale * m.col(0);
  r.col(1) = scale * m.col(1);
  r.col(2) = r.col(0).cross(r.col(1));
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(r, Eigen::ComputeFullU | Eigen::ComputeFullV);
  r = svd.matrixU() * svd.matrixV().transpose();
  if (r.determinant() < 0) r = -r;
  Pose p;
  p.rvec = AngleAxisFromRotation(r);
  p.tvec_mm = scale * m.col(2);
  return p;
}

}  // namespace

ZhangResult ZhangInitialEstimate(const CalibrationData& data, const ZhangOptions& options) {
  ZhangResult result;
  if (const auto errors = data.Validate(); !errors.empty()) {
    result.error = errors.front();
    return result;
  }
  const int n = static_cast<int>(data.views.size());
  std::vector<Eigen::Matrix3d> hs(n);
  for (int i = 0; i < n; ++i) {
    if (!Homography(data.views[i], &hs[i])) {
      result.error = "view '" + data.views[i].name + "': no homography (degenerate corners)";
      return result;
    }
  }
  const bool skew = options.estimate_skew && n >= 3;
  Eigen::Matrix3d k = Eigen::Matrix3d::Identity();
  const double cx0 = 0.5 * (data.image_size.width - 1), cy0 = 0.5 * (data.image_size.height - 1);
  if (n == 1) {
    // Principal point at the centre, square pixels, no skew: each orthogonality constraint
    // then gives f^2 in closed form; average the two.
    Eigen::Matrix3d t;
    t << 1, 0, -cx0, 0, 1, -cy0, 0, 0, 1;
    const Eigen::Matrix3d h = t * hs[0];
    // h1.h2/f^2 + h31 h32 = 0 and (|h1|^2-|h2|^2)/f^2 + (h31^2 - h32^2) = 0 on the xy part.
    const double a1 = h(0, 0) * h(0, 1) + h(1, 0) * h(1, 1), b1 = h(2, 0) * h(2, 1);
    const double a2 = h(0, 0) * h(0, 0) + h(1, 0) * h(1, 0) - h(0, 1) * h(0, 1) - h(1, 1) * h(1, 1);
    const double b2 = h(2, 0) * h(2, 0) - h(2, 1) * h(2, 1);
    // Least squares for x = 1/f^2 in a x + b = 0.
    const double x = -(a1 * b1 + a2 * b2) / (b1 * b1 + b2 * b2);
    if (!(x > 0) || !std::isfinite(x)) {
      result.error = "one view seen nearly fronto-parallel: its focal length is undetermined";
      return result;
    }
    const double f = 1.0 / std::sqrt(x);
    k << f, 0, cx0, 0, f, cy0, 0, 0, 1;
  } else {
    // Condition the system: in raw pixels the entries of b differ by ~7 orders of magnitude
    // (B11 ~ 1/f^2, B33 ~ 1). Work with T * H, T mapping the image to about [-1, 1]; T has
    // the same scale on both axes, so skew = 0 <=> B12 = 0 still holds, and K = T^-1 K'.
    const double s = 0.5 * std::max(data.image_size.width, data.image_size.height);
    Eigen::Matrix3d t;
    t << 1 / s, 0, -cx0 / s, 0, 1 / s, -cy0 / s, 0, 0, 1;
    Eigen::MatrixXd v(2 * n + (skew ? 0 : 1), 6);
    for (int i = 0; i < n; ++i) {
      // Normalise each homography so every view weighs the same.
      Eigen::Matrix3d h = t * hs[i];
      h /= h.norm();
      v.row(2 * i) = Vij(h, 0, 1);
      v.row(2 * i + 1) = Vij(h, 0, 0) - Vij(h, 1, 1);
    }
    if (!skew) {
      v.row(2 * n).setZero();
      v(2 * n, 1) = 1.0;  // B12 = 0 <=> skew = 0
    }
    Eigen::JacobiSVD<Eigen::MatrixXd> svd(v, Eigen::ComputeFullV);
    Eigen::Matrix<double, 6, 1> b = svd.matrixV().col(5);
    const double b11 = b[0], b12 = b[1], b22 = b[2], b13 = b[3], b23 = b[4], b33 = b[5];
    const double den = b11 * b22 - b12 * b12;
    const double v0 = (b12 * b13 - b11 * b23) / den;
    const double lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    const double alpha2 = lambda / b11, beta2 = lambda * b11 / den;
    if (!(alpha2 > 0) || !(beta2 > 0) || !std::isfinite(alpha2) || !std::isfinite(beta2)) {
      result.error =
          "Zhang's closed form failed: the views do not constrain the focal length "
          "(too few or too similar board tilts)";
      return result;
    }
    const double alpha = std::sqrt(alpha2), beta = std::sqrt(beta2);
    const double gamma = skew ? -b12 * alpha * alpha * beta / lambda : 0.0;
    const double u0 = gamma * v0 / beta - b13 * alpha * alpha / lambda;
    Eigen::Matrix3d k_normalized;
    k_normalized << alpha, gamma, u0, 0, beta, v0, 0, 0, 1;
    k = t.inverse() * k_normalized;
    if (n == 2) {
      // Two views fix the focal lengths poorly; keep the principal point estimate only if sane.
      if (!(k(0, 2) > 0 && k(0, 2) < data.image_size.width && k(1, 2) > 0 &&
            k(1, 2) < data.image_size.height)) {
        k(0, 2) = cx0;
        k(1, 2) = cy0;
      }
    }
  }
  result.intrinsics.fx_px = k(0, 0);
  result.intrinsics.skew_px = k(0, 1);
  result.intrinsics.cx_px = k(0, 2);
  result.intrinsics.fy_px = k(1, 1);
  result.intrinsics.cy_px = k(1, 2);
  for (int i = 0; i < n; ++i) result.poses.push_back(PoseFromHomography(k, hs[i]));
  result.closed_form_sse_px2 = TotalSse(data, result.intrinsics, result.poses);
  result.sse_px2 = result.closed_form_sse_px2;
  if (options.refine) RefinePinholePart(data, skew, &result);
  result.ok = true;
  return result;
}

ZhangResult FisheyeInitialEstimate(const CalibrationData& data, const ZhangOptions& options) {
  ZhangResult result;
  if (data.views.empty()) {
    result.error = "no views";
    return result;
  }
  const double w = data.image_size.width, h = data.image_size.height;
  const double half_diagonal = 0.5 * std::hypot(w, h);
  CameraIntrinsics k;
  k.model = LensModel::kFisheye;
  k.cx_px = (w - 1.0) / 2.0;
  k.cy_px = (h - 1.0) / 2.0;
  double best_sse = std::numeric_limits<double>::infinity();
  // f such that the half diagonal is 1/8 .. 2 rad from the axis (7 .. 115 degrees), 40 steps.
  constexpr int kSteps = 40;
  for (int i = 0; i <= kSteps; ++i) {
    const double theta_corner = 0.125 * std::pow(16.0, static_cast<double>(i) / kSteps);
    CameraIntrinsics candidate = k;
    candidate.fx_px = candidate.fy_px = half_diagonal / theta_corner;
    std::vector<Pose> poses;
    if (!InitialPoses(data, candidate, &poses)) continue;
    const double sse = TotalSse(data, candidate, poses);
    if (std::isfinite(sse) && sse < best_sse) {
      best_sse = sse;
      result.intrinsics = candidate;
      result.poses = std::move(poses);
    }
  }
  if (!std::isfinite(best_sse)) {
    result.error = "no focal length gave a pose for every view under the equidistant model";
    return result;
  }
  result.closed_form_sse_px2 = result.sse_px2 = best_sse;
  if (options.refine) {
    RefinePinholePart(data, options.estimate_skew && data.views.size() >= 3, &result);
  }
  result.ok = true;
  return result;
}

}  // namespace calibd
