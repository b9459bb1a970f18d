#include "core/corner_refiner.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <numbers>

#include <Eigen/Cholesky>

#include "core/internal/option_checks.h"

namespace calibd {
namespace {

constexpr int kNumParams = 7;  // u, v, phi1, phi2, sigma, a, b
using Vec7 = Eigen::Matrix<double, kNumParams, 1>;
using Mat7 = Eigen::Matrix<double, kNumParams, kNumParams>;

struct Window {
  std::vector<double> x, y, value;  // pixel centres relative to (cx0, cy0), grey levels
  std::vector<double> weight;
  double cx0 = 0.0, cy0 = 0.0;
};

// erf(z) and exp(-z^2) together: Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7, i.e. < 1e-4
// grey levels here), sharing the exponential the derivative needs; about 3x faster than
// std::erf plus std::exp.
inline double ErfWithGauss(double z, double* gauss) {
  const double x = std::abs(z);
  const double g = std::exp(-x * x);
  const double t = 1.0 / (1.0 + 0.3275911 * x);
  const double poly =
      t *
      (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))));
  *gauss = g;
  const double e = 1.0 - poly * g;
  return z < 0.0 ? -e : e;
}

// Cost 0.5 * sum w r^2; with jtj/jtr filled when non-null.
double Evaluate(const Window& w, const Vec7& p, Mat7* jtj, Vec7* jtr) {
  constexpr double kTwoOverSqrtPi = 2.0 * std::numbers::inv_sqrtpi;
  const double u = p[0], v = p[1];
  const double s1 = std::sin(p[2]), c1 = std::cos(p[2]);
  const double s2 = std::sin(p[3]), c2 = std::cos(p[3]);
  const double sigma = p[4], a = p[5], b = p[6];
  const double k = 1.0 / (std::numbers::sqrt2 * sigma);
  if (jtj) {
    jtj->setZero();
    jtr->setZero();
  }
  double cost = 0.0;
  Eigen::Matrix<double, kNumParams, 1> g;
  const size_t n = w.value.size();
  for (size_t i = 0; i < n; ++i) {
    const double dx = w.x[i] - u, dy = w.y[i] - v;
    const double d1 = -s1 * dx + c1 * dy;
    const double d2 = -s2 * dx + c2 * dy;
    const double z1 = d1 * k, z2 = d2 * k;
    double x1, x2;
    const double e1 = ErfWithGauss(z1, &x1), e2 = ErfWithGauss(z2, &x2);
    const double wi = w.weight[i];
    const double r = a + b * e1 * e2 - w.value[i];
    cost += 0.5 * wi * r * r;
    if (!jtj) continue;
    // d erf(d k) / d d = 2/sqrt(pi) exp(-(d k)^2) k
    const double g1 = kTwoOverSqrtPi * x1 * k;
    const double g2 = kTwoOverSqrtPi * x2 * k;
    const double di_dd1 = b * g1 * e2, di_dd2 = b * e1 * g2;
    // d d_k / d u = s_k, d d_k / d v = -c_k, d d_k / d phi_k = -(dx c_k + dy s_k)
    g[0] = di_dd1 * s1 + di_dd2 * s2;
    g[1] = -di_dd1 * c1 - di_dd2 * c2;
    g[2] = -di_dd1 * (dx * c1 + dy * s1);
    g[3] = -di_dd2 * (dx * c2 + dy * s2);
    // d erf(d k)/d sigma = g * (-d / sigma)
    g[4] = -(di_dd1 * d1 + di_dd2 * d2) / sigma;
    g[5] = 1.0;
    g[6] = e1 * e2;
    // Lower triangle only (Eigen's rankUpdate is not inlined for 7x7 and costs as much as the
    // model itself).
    for (int a_idx = 0; a_idx < kNumParams; ++a_idx) {
      const double wg = wi * g[a_idx];
      for (int b_idx = 0; b_idx <= a_idx; ++b_idx) (*jtj)(a_idx, b_idx) += wg * g[b_idx];
      (*jtr)[a_idx] += wg * r;
    }
  }
  if (jtj) {
    for (int a_idx = 0; a_idx < kNumParams; ++a_idx) {
      for (int b_idx = a_idx + 1; b_idx < kNumParams; ++b_idx)
        (*jtj)(a_idx, b_idx) = (*jtj)(b_idx, a_idx);
    }
  }
  return cost;
}

double AngleDiff(double a, double b) {
  // Lines are undirected: compare modulo pi.
  double d = std::fmod(a - b, std::numbers::pi);
  if (d < -std::numbers::pi / 2) d += std::numbers::pi;
  if (d > std::numbers::pi / 2) d -= std::numbers::pi;
  return d;
}

}  // namespace

std::vector<std::string> CornerRefinerOptions::Validate() const {
  internal::OptionChecks c("refiner.");
  c.RequireInt(half_window_px >= 2 && half_window_px <= 20, "half_window_px", half_window_px,
               "must be in [2, 20]");
  c.RequireInt(max_iterations >= 1 && max_iterations <= 100, "max_iterations", max_iterations,
               "must be in [1, 100]");
  c.Require(weight_sigma_px >= 0.0 && std::isfinite(weight_sigma_px), "weight_sigma_px",
            weight_sigma_px, "must be >= 0");
  c.RequireInt(num_passes >= 1 && num_passes <= 5, "num_passes", num_passes, "must be in [1, 5]");
  c.Require(step_tolerance_px > 0.0, "step_tolerance_px", step_tolerance_px, "must be > 0");
  c.Require(max_shift_px > 0.0, "max_shift_px", max_shift_px, "must be > 0");
  c.Require(min_contrast >= 0.0, "min_contrast", min_contrast, "must be >= 0");
  c.Require(max_relative_residual > 0.0 && max_relative_residual <= 1.0, "max_relative_residual",
            max_relative_residual, "must be in (0, 1]");
  if (!(min_sigma_px > 0.0 && min_sigma_px < max_sigma_px)) {
    c.Fail("min_sigma_px",
           internal::FormatG(min_sigma_px) + ", max_sigma_px = " + internal::FormatG(max_sigma_px),
           "must be 0 < min_sigma_px < max_sigma_px");
  }
  return c.Take();
}

CornerFit RefineCorner(const cv::Mat& image, const Eigen::Vector2d& start_px,
                       double edge_angle1_rad, double edge_angle2_rad,
                       const CornerRefinerOptions& options) {
  CornerFit fit;
  fit.corner_px = start_px;
  if (image.type() != CV_8UC1 && image.type() != CV_32FC1) {
    fit.status = CornerFitStatus::kInvalidInput;
    return fit;
  }
  const int h = options.half_window_px;
  if (!start_px.allFinite()) {
    fit.status = CornerFitStatus::kOutsideImage;
    return fit;
  }
  const int cu = static_cast<int>(std::lround(start_px.x()));
  const int cv0 = static_cast<int>(std::lround(start_px.y()));
  if (cu - h < 0 || cv0 - h < 0 || cu + h >= image.cols || cv0 + h >= image.rows) {
    fit.status = CornerFitStatus::kOutsideImage;
    return fit;
  }
  Window w;
  w.cx0 = cu;
  w.cy0 = cv0;
  const int n = (2 * h + 1) * (2 * h + 1);
  w.x.reserve(n);
  w.y.reserve(n);
  w.value.reserve(n);
  for (int dy = -h; dy <= h; ++dy) {
    for (int dx = -h; dx <= h; ++dx) {
      w.x.push_back(dx);
      w.y.push_back(dy);
      w.value.push_back(image.type() == CV_8UC1 ? image.at<uint8_t>(cv0 + dy, cu + dx)
                                                : image.at<float>(cv0 + dy, cu + dx));
    }
  }

  Vec7 p;
  p << start_px.x() - cu, start_px.y() - cv0, edge_angle1_rad, edge_angle2_rad, 1.0, 0.0, 0.0;
  {
    // Levels by linear least squares for the starting geometry.
    const double s1 = std::sin(p[2]), c1 = std::cos(p[2]);
    const double s2 = std::sin(p[3]), c2 = std::cos(p[3]);
    const double k = 1.0 / (std::numbers::sqrt2 * p[4]);
    Eigen::Matrix2d ata = Eigen::Matrix2d::Zero();
    Eigen::Vector2d atb = Eigen::Vector2d::Zero();
    for (int i = 0; i < n; ++i) {
      const double dx = w.x[i] - p[0], dy = w.y[i] - p[1];
      const double e = std::erf((-s1 * dx + c1 * dy) * k) * std::erf((-s2 * dx + c2 * dy) * k);
      const Eigen::Vector2d row(1.0, e);
      ata += row * row.transpose();
      atb += row * w.value[i];
    }
    const Eigen::Vector2d ab = ata.ldlt().solve(atb);
    if (!ab.allFinite()) {
      fit.status = CornerFitStatus::kBadFit;
      return fit;
    }
    p[5] = ab[0];
    p[6] = ab[1];
  }

  // Levenberg-Marquardt; returns whether it converged.
  double cost = 0.0;
  int it = 0;
  auto run_lm = [&]() {
    Mat7 jtj;
    Vec7 jtr;
    cost = Evaluate(w, p, &jtj, &jtr);
    double lambda = 1e-3;
    for (int pass_it = 0; pass_it < options.max_iterations; ++pass_it, ++it) {
      bool accepted = false;
      for (int attempt = 0; attempt < 10 && !accepted; ++attempt) {
        Mat7 a = jtj;
        for (int j = 0; j < kNumParams; ++j) a(j, j) += lambda * std::max(jtj(j, j), 1e-9);
        const Vec7 step = a.ldlt().solve(-jtr);
        if (!step.allFinite()) break;
        Vec7 candidate = p + step;
        if (candidate[4] <= 0.05) candidate[4] = 0.05;
        // One pass gives the candidate's cost and its normal equations, used if accepted.
        Mat7 candidate_jtj;
        Vec7 candidate_jtr;
        const double new_cost = Evaluate(w, candidate, &candidate_jtj, &candidate_jtr);
        if (new_cost < cost) {
          accepted = true;
          p = candidate;
          cost = new_cost;
          jtj = candidate_jtj;
          jtr = candidate_jtr;
          lambda = std::max(lambda / 3.0, 1e-9);
          if (std::hypot(step[0], step[1]) < options.step_tolerance_px) {
            ++it;
            return true;
          }
        } else {
          lambda *= 4.0;
        }
      }
      // No decrease at any damping: p is at a minimum to working precision.
      if (!accepted) return true;
    }
    return false;
  };
  auto set_weights = [&]() {
    // A smooth radial weight centred on the current corner estimate: the model's mismatch
    // near a skewed junction is point symmetric about the corner, so a window symmetric about
    // it (rather than about the rounded start pixel) keeps that mismatch from biasing c.
    const double inv = options.weight_sigma_px > 0.0
                           ? 1.0 / (2.0 * options.weight_sigma_px * options.weight_sigma_px)
                           : 0.0;
    for (int i = 0; i < n; ++i) {
      const double dx = w.x[i] - p[0], dy = w.y[i] - p[1];
      w.weight[i] = std::exp(-(dx * dx + dy * dy) * inv);
    }
  };
  w.weight.assign(n, 1.0);
  bool converged = false;
  for (int pass = 0; pass < options.num_passes; ++pass) {
    set_weights();
    converged = run_lm();
    if (!converged) break;
  }
  double weight_sum = 0.0;
  for (double x : w.weight) weight_sum += x;
  fit.num_iterations = it;
  fit.sigma_px = p[4];
  fit.contrast = 2.0 * std::abs(p[6]);
  fit.residual_rms = std::sqrt(2.0 * cost / weight_sum);
  fit.edge_angles_rad[0] = p[2];
  fit.edge_angles_rad[1] = p[3];
  const Eigen::Vector2d corner(p[0] + cu, p[1] + cv0);
  if (!converged) {
    fit.status = CornerFitStatus::kNoConvergence;
  } else if (!corner.allFinite() || (corner - start_px).norm() > options.max_shift_px) {
    fit.status = CornerFitStatus::kMovedTooFar;
  } else if (fit.contrast < options.min_contrast) {
    fit.status = CornerFitStatus::kLowContrast;
  } else if (fit.residual_rms > options.max_relative_residual * fit.contrast ||
             p[4] < options.min_sigma_px || p[4] > options.max_sigma_px ||
             std::abs(std::sin(AngleDiff(p[2], p[3]))) < 0.2) {
    fit.status = CornerFitStatus::kBadFit;
  } else {
    fit.status = CornerFitStatus::kConverged;
    fit.corner_px = corner;
  }
  return fit;
}

std::vector<CornerFit> RefineBoardCorners(const cv::Mat& image,
                                          const std::vector<Eigen::Vector2d>& corners, int cols,
                                          int rows, const CornerRefinerOptions& options) {
  std::vector<CornerFit> fits(corners.size());
  if (cols < 2 || rows < 2 || static_cast<int>(corners.size()) != cols * rows ||
      !options.Validate().empty()) {
    for (size_t i = 0; i < corners.size(); ++i) {
      fits[i].status = CornerFitStatus::kInvalidInput;
      fits[i].corner_px = corners[i];
    }
    return fits;
  }
  auto at = [&](int c, int r) -> const Eigen::Vector2d& { return corners[r * cols + c]; };
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      // Grid directions from the neighbours (central differences inside the grid).
      const Eigen::Vector2d along_row =
          at(std::min(c + 1, cols - 1), r) - at(std::max(c - 1, 0), r);
      const Eigen::Vector2d along_col =
          at(c, std::min(r + 1, rows - 1)) - at(c, std::max(r - 1, 0));
      const double spacing_row =
          along_row.norm() / (std::min(c + 1, cols - 1) - std::max(c - 1, 0));
      const double spacing_col =
          along_col.norm() / (std::min(r + 1, rows - 1) - std::max(r - 1, 0));
      CornerRefinerOptions local = options;
      const int limit = static_cast<int>(0.4 * std::min(spacing_row, spacing_col));
      local.half_window_px = std::clamp(limit, 2, options.half_window_px);
      fits[r * cols + c] = RefineCorner(image, at(c, r), std::atan2(along_row.y(), along_row.x()),
                                        std::atan2(along_col.y(), along_col.x()), local);
    }
  }
  return fits;
}

}  // namespace calibd
