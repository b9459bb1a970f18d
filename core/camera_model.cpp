#include "core/camera_model.h"

#include <algorithm>
#include <cstdio>
#include <stdexcept>

#include <Eigen/Geometry>

namespace calibd {

const char* LensModelName(LensModel model) { return internal::NameOf(kLensModelNames, model); }

std::optional<LensModel> ParseLensModel(std::string_view name) {
  return internal::ParseName(kLensModelNames, name);
}

int NumDistortionCoefficients(LensModel model) {
  switch (model) {
    case LensModel::kOpenCv5:
      return 5;
    case LensModel::kRational:
      return 8;
    case LensModel::kThinPrism:
      return 12;
    case LensModel::kFisheye:
      return 4;
  }
  return 5;
}

int NumPackedParams(LensModel model) {
  switch (model) {
    case LensModel::kOpenCv5:
      return 10;
    case LensModel::kRational:
      return 13;
    case LensModel::kThinPrism:
      return 17;
    case LensModel::kFisheye:
      return 11;
  }
  return 10;
}

bool ModelHasParam(LensModel model, int index) {
  if (index < 0 || index >= NumPackedParams(model)) return false;
  if (model == LensModel::kFisheye) {
    return index != CameraIntrinsics::kP1 && index != CameraIntrinsics::kP2;
  }
  return true;
}

std::array<double, CameraIntrinsics::kNumParams> CameraIntrinsics::ToArray() const {
  return {fx_px, fy_px, skew_px, cx_px, cy_px, k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4};
}

CameraIntrinsics CameraIntrinsics::FromArray(LensModel model, const double* p) {
  CameraIntrinsics c;
  c.model = model;
  c.fx_px = p[kFx];
  c.fy_px = p[kFy];
  c.skew_px = p[kSkew];
  c.cx_px = p[kCx];
  c.cy_px = p[kCy];
  double* slots[] = {&c.k1, &c.k2, &c.p1, &c.p2, &c.k3, &c.k4,
                     &c.k5, &c.k6, &c.s1, &c.s2, &c.s3, &c.s4};
  for (int i = kK1; i < kNumParams; ++i) {
    *slots[i - kK1] = ModelHasParam(model, i) ? p[i] : 0.0;
  }
  return c;
}

std::string CameraIntrinsics::Text() const {
  char line[256];
  std::snprintf(line, sizeof(line), "fx %.4f  fy %.4f  skew %.5f  cx %.4f  cy %.4f\n", fx_px, fy_px,
                skew_px, cx_px, cy_px);
  std::string out = line;
  if (model == LensModel::kOpenCv5) {
    std::snprintf(line, sizeof(line), "k1 %.6f  k2 %.6f  p1 %.6e  p2 %.6e  k3 %.6f\n", k1, k2, p1,
                  p2, k3);
    return out + line;
  }
  out += std::string("model ") + LensModelName(model) + ", distortion (OpenCV's order):";
  for (double d : Distortion()) {
    std::snprintf(line, sizeof(line), " %.6g", d);
    out += line;
  }
  return out + "\n";
}

cv::Matx33d CameraIntrinsics::CameraMatrix() const {
  return cv::Matx33d(fx_px, skew_px, cx_px, 0.0, fy_px, cy_px, 0.0, 0.0, 1.0);
}

std::vector<double> CameraIntrinsics::Distortion() const {
  switch (model) {
    case LensModel::kOpenCv5:
      return {k1, k2, p1, p2, k3};
    case LensModel::kRational:
      return {k1, k2, p1, p2, k3, k4, k5, k6};
    case LensModel::kThinPrism:
      return {k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4};
    case LensModel::kFisheye:
      return {k1, k2, k3, k4};
  }
  return {k1, k2, p1, p2, k3};
}

CameraIntrinsics CameraIntrinsics::FromOpenCv(LensModel model, const cv::Matx33d& k,
                                              const std::vector<double>& d) {
  CameraIntrinsics c;
  c.model = model;
  c.fx_px = k(0, 0);
  c.skew_px = k(0, 1);
  c.cx_px = k(0, 2);
  c.fy_px = k(1, 1);
  c.cy_px = k(1, 2);
  auto at = [&](size_t i) { return i < d.size() ? d[i] : 0.0; };
  if (model == LensModel::kFisheye) {
    c.k1 = at(0);
    c.k2 = at(1);
    c.k3 = at(2);
    c.k4 = at(3);
    return c;
  }
  c.k1 = at(0);
  c.k2 = at(1);
  c.p1 = at(2);
  c.p2 = at(3);
  c.k3 = at(4);
  if (model == LensModel::kOpenCv5) return c;
  c.k4 = at(5);
  c.k5 = at(6);
  c.k6 = at(7);
  if (model == LensModel::kRational) return c;
  c.s1 = at(8);
  c.s2 = at(9);
  c.s3 = at(10);
  c.s4 = at(11);
  return c;
}

Eigen::Vector2d Project(const CameraIntrinsics& intrinsics, const Eigen::Vector3d& p_in_cam) {
  const auto params = intrinsics.ToArray();
  double uv[2];
  DistortAndApplyCameraMatrix(intrinsics.model, params.data(), p_in_cam.x() / p_in_cam.z(),
                              p_in_cam.y() / p_in_cam.z(), uv);
  return {uv[0], uv[1]};
}

Eigen::Vector2d ProjectBoardPoint(const CameraIntrinsics& intrinsics, const Pose& cam_from_board,
                                  const Eigen::Vector3d& p_in_board) {
  const auto params = intrinsics.ToArray();
  double uv[2];
  ProjectBoardPoint(intrinsics.model, params.data(), cam_from_board.rvec.data(),
                    cam_from_board.tvec_mm.data(), p_in_board.data(), uv);
  return {uv[0], uv[1]};
}

namespace {

// theta_d(theta) of the fisheye model and its derivative.
double FisheyeThetaD(const CameraIntrinsics& c, double theta, double* derivative) {
  const double t2 = theta * theta;
  const double poly = 1.0 + t2 * (c.k1 + t2 * (c.k2 + t2 * (c.k3 + t2 * c.k4)));
  if (derivative != nullptr) {
    *derivative = 1.0 + t2 * (3.0 * c.k1 + t2 * (5.0 * c.k2 + t2 * (7.0 * c.k3 + t2 * 9.0 * c.k4)));
  }
  return theta * poly;
}

bool UnprojectFisheye(const CameraIntrinsics& c, const Eigen::Vector2d& uv_px,
                      Eigen::Vector2d* xy) {
  const double yd = (uv_px.y() - c.cy_px) / c.fy_px;
  const double xd = (uv_px.x() - c.cx_px - c.skew_px * yd) / c.fx_px;
  const double theta_d = std::hypot(xd, yd);
  if (theta_d < 1e-15) {
    *xy = Eigen::Vector2d(xd, yd);
    return true;
  }
  double theta = theta_d;
  for (int it = 0; it < 50; ++it) {
    double slope = 0.0;
    const double f = FisheyeThetaD(c, theta, &slope) - theta_d;
    if (!(slope > 0.0)) return false;  // past a fold: no unique ray
    theta -= f / slope;
    if (!std::isfinite(theta)) return false;
    if (std::abs(f) < 1e-15) break;
  }
  if (!(theta >= 0.0 && theta < M_PI / 2)) return false;
  const double scale = std::tan(theta) / theta_d;
  *xy = Eigen::Vector2d(xd * scale, yd * scale);
  const Eigen::Vector2d back = Project(c, Eigen::Vector3d(xy->x(), xy->y(), 1.0));
  return (back - uv_px).norm() < 1e-6;
}

}  // namespace

bool Unproject(const CameraIntrinsics& c, const Eigen::Vector2d& uv_px, Eigen::Vector2d* xy) {
  if (c.model == LensModel::kFisheye) return UnprojectFisheye(c, uv_px, xy);
  const auto params = c.ToArray();
  // Undistorted guess from the camera matrix alone.
  const double yd0 = (uv_px.y() - c.cy_px) / c.fy_px;
  const double xd0 = (uv_px.x() - c.cx_px - c.skew_px * yd0) / c.fx_px;
  Eigen::Vector2d x(xd0, yd0);
  constexpr double kStep = 1e-7;
  for (int it = 0; it < 50; ++it) {
    double uv[2];
    DistortAndApplyCameraMatrix(c.model, params.data(), x.x(), x.y(), uv);
    const Eigen::Vector2d r(uv[0] - uv_px.x(), uv[1] - uv_px.y());
    if (r.norm() < 1e-9) {
      *xy = x;
      return true;
    }
    // Numerical 2x2 Jacobian: cheap, and this is not on any hot path.
    Eigen::Matrix2d jac;
    for (int k = 0; k < 2; ++k) {
      Eigen::Vector2d xp = x;
      xp[k] += kStep;
      double uvp[2];
      DistortAndApplyCameraMatrix(c.model, params.data(), xp.x(), xp.y(), uvp);
      jac(0, k) = (uvp[0] - uv[0]) / kStep;
      jac(1, k) = (uvp[1] - uv[1]) / kStep;
    }
    x -= jac.lu().solve(r);
    if (!x.allFinite()) return false;
  }
  double uv[2];
  DistortAndApplyCameraMatrix(c.model, params.data(), x.x(), x.y(), uv);
  *xy = x;
  return std::hypot(uv[0] - uv_px.x(), uv[1] - uv_px.y()) < 1e-6;
}

ModelValidity CheckModelValidity(const CameraIntrinsics& c, const ImageSize& size) {
  ModelValidity v;
  double reach = 0.0;  // normalized-distorted radius of the farthest image corner
  for (const double u : {-0.5, size.width - 0.5}) {
    for (const double w : {-0.5, size.height - 0.5}) {
      const double yd = (w - c.cy_px) / c.fy_px;
      const double xd = (u - c.cx_px - c.skew_px * yd) / c.fx_px;
      reach = std::max(reach, std::hypot(xd, yd));
    }
  }
  v.image_radius_px = reach * c.fx_px;
  v.valid_radius_px = v.image_radius_px;
  // March outward in the undistorted radius until the distorted radius passes the image's
  // reach: the mapping must grow all the way (and a rational denominator stay positive).
  const bool fisheye = c.model == LensModel::kFisheye;
  const double limit = fisheye ? M_PI : 1e3;  // theta below 180 deg; r below 1000 (89.9 deg)
  double prev_rd = 0.0;
  const int kSteps = 20000;
  // Steps fine near the axis, coarser out: r = limit * (i / kSteps)^2.
  for (int i = 1; i <= kSteps; ++i) {
    const double t = static_cast<double>(i) / kSteps;
    const double r = limit * t * t;
    double rd = 0.0;
    std::string what;
    if (fisheye) {
      rd = FisheyeThetaD(c, r, nullptr);
    } else {
      const double r2 = r * r;
      const double num = 1.0 + r2 * (c.k1 + r2 * (c.k2 + r2 * c.k3));
      const double den = 1.0 + r2 * (c.k4 + r2 * (c.k5 + r2 * c.k6));
      if (!(den > 0.0)) {
        what = "its denominator vanishes";
      } else {
        rd = r * num / den;
      }
    }
    if (what.empty() && !(rd > prev_rd)) {
      what = "the radial mapping folds back";
    }
    if (!what.empty()) {
      const double at_px = prev_rd * c.fx_px;
      v.valid_radius_px = std::min(at_px, v.image_radius_px);
      if (prev_rd < reach) {
        char text[256];
        std::snprintf(text, sizeof(text),
                      "%s: %s at r = %.0f px (inside the image, which reaches %.0f px)",
                      LensModelName(c.model), what.c_str(), at_px, v.image_radius_px);
        v.valid = false;
        v.problem = text;
      }
      return v;
    }
    if (rd > reach) return v;  // past the image's farthest corner, still valid
    prev_rd = rd;
  }
  return v;
}

Eigen::Matrix3d RotationFromAngleAxis(const Eigen::Vector3d& rvec) {
  const double theta = rvec.norm();
  if (theta < 1e-15) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(theta, rvec / theta).toRotationMatrix();
}

Eigen::Vector3d AngleAxisFromRotation(const Eigen::Matrix3d& rotation) {
  const Eigen::AngleAxisd aa(rotation);
  return aa.angle() * aa.axis();
}

namespace {

// The coefficient keys of each model, beside fx fy skew cx cy, with their packed index.
std::vector<int> CoefficientIndices(LensModel model) {
  std::vector<int> out;
  for (int i = CameraIntrinsics::kK1; i < CameraIntrinsics::kNumParams; ++i) {
    if (ModelHasParam(model, i)) out.push_back(i);
  }
  return out;
}

}  // namespace

void to_json(nlohmann::json& j, const CameraIntrinsics& c) {
  const auto p = c.ToArray();
  j = nlohmann::json{
      {"fx", c.fx_px}, {"fy", c.fy_px}, {"skew", c.skew_px}, {"cx", c.cx_px}, {"cy", c.cy_px}};
  for (int i : CoefficientIndices(c.model)) j[CameraIntrinsics::kParamNames[i]] = p[i];
  // opencv5 is written as it always was, without the key.
  if (c.model != LensModel::kOpenCv5) j["model"] = LensModelName(c.model);
}

void from_json(const nlohmann::json& j, CameraIntrinsics& c) {
  LensModel model = LensModel::kOpenCv5;
  if (j.contains("model")) {
    const nlohmann::json& m = j.at("model");
    const auto parsed = m.is_string() ? ParseLensModel(m.get<std::string>()) : std::nullopt;
    if (!parsed) {
      throw std::invalid_argument("model = " + m.dump() + ": must be one of " +
                                  internal::NameList(kLensModelNames));
    }
    model = *parsed;
  }
  for (int i = CameraIntrinsics::kK1; i < CameraIntrinsics::kNumParams; ++i) {
    if (!ModelHasParam(model, i) && j.contains(CameraIntrinsics::kParamNames[i])) {
      throw std::invalid_argument(std::string(CameraIntrinsics::kParamNames[i]) +
                                  ": not a coefficient of the " + LensModelName(model) + " model");
    }
  }
  std::array<double, CameraIntrinsics::kNumParams> p{};
  p[CameraIntrinsics::kFx] = j.at("fx").get<double>();
  p[CameraIntrinsics::kFy] = j.at("fy").get<double>();
  p[CameraIntrinsics::kSkew] = j.value("skew", 0.0);
  p[CameraIntrinsics::kCx] = j.at("cx").get<double>();
  p[CameraIntrinsics::kCy] = j.at("cy").get<double>();
  for (int i : CoefficientIndices(model)) p[i] = j.value(CameraIntrinsics::kParamNames[i], 0.0);
  c = CameraIntrinsics::FromArray(model, p.data());
}

}  // namespace calibd
