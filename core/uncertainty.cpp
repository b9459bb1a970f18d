#include "core/uncertainty.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Cholesky>

#include "core/internal/projection_jacobian.h"

namespace calibd {

std::vector<std::string> ProjectionUncertaintyOptions::Validate() const {
  std::vector<std::string> e;
  if (grid_cols < 2)
    e.push_back("uncertainty.grid_cols = " + std::to_string(grid_cols) + ": must be >= 2");
  if (grid_rows < 2)
    e.push_back("uncertainty.grid_rows = " + std::to_string(grid_rows) + ": must be >= 2");
  if (!(distance_mm > 0))
    e.push_back("uncertainty.distance_mm = " + std::to_string(distance_mm) + ": must be > 0");
  return e;
}

double CalibrationUncertainty::StdOf(const std::string& name) const {
  for (size_t i = 0; i < names.size(); ++i) {
    if (names[i] == name) return std[i];
  }
  return 0.0;
}

void to_json(nlohmann::json& j, const CalibrationUncertainty& u) {
  nlohmann::json std_by_name = nlohmann::json::object();
  // opencv5's ten, as always (0 when not estimated), and any other parameter estimated.
  for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
    const char* name = CameraIntrinsics::kParamNames[i];
    if (i < CameraIntrinsics::kNumOpenCv5Params ||
        std::find(u.names.begin(), u.names.end(), name) != u.names.end()) {
      std_by_name[name] = u.StdOf(name);
    }
  }
  j = nlohmann::json{{"ok", u.ok},
                     {"std", std_by_name},
                     {"estimated", u.names},
                     {"residual_sigma_px", u.residual_sigma_px},
                     {"degrees_of_freedom", u.degrees_of_freedom},
                     {"projection",
                      {{"std_mean_px", u.projection_std_mean_px},
                       {"std_max_px", u.projection_std_max_px},
                       {"std_center_px", u.projection_std_center_px},
                       {"std_corner_px", u.projection_std_corner_px},
                       {"aligned_std_mean_px", u.projection_std_aligned_mean_px},
                       {"aligned_std_max_px", u.projection_std_aligned_max_px},
                       {"aligned_std_corner_px", u.projection_std_aligned_corner_px},
                       {"aligned_grid_std_px", u.projection_std_aligned_px},
                       {"grid_cols", u.grid_cols},
                       {"grid_rows", u.grid_rows},
                       {"grid_std_px", u.projection_std_px}}}};
  if (!u.error.empty()) j["error"] = u.error;
  // The full covariance (rows and columns in `estimated` order, units of the parameters
  // squared), so a reader can test a parameter difference against it (core/verification.h);
  // the std above are the square roots of its diagonal.
  if (u.covariance.size() > 0) {
    nlohmann::json rows = nlohmann::json::array();
    for (int r = 0; r < u.covariance.rows(); ++r) {
      nlohmann::json row = nlohmann::json::array();
      for (int c = 0; c < u.covariance.cols(); ++c) row.push_back(u.covariance(r, c));
      rows.push_back(std::move(row));
    }
    j["covariance"] = std::move(rows);
  }
}

CalibrationUncertainty EstimateUncertainty(const CalibrationData& data, const IntrinsicsMask& mask,
                                           const CameraIntrinsics& intrinsics,
                                           const std::vector<Pose>& poses,
                                           const ProjectionUncertaintyOptions& options) {
  CalibrationUncertainty u;
  if (const auto e = options.Validate(); !e.empty()) {
    u.error = e.front();
    return u;
  }
  const std::vector<int> free = mask.FreeIndices();
  const int p = static_cast<int>(free.size()) + 6 * static_cast<int>(data.views.size());
  u.degrees_of_freedom = 2 * data.NumPoints() - p;
  if (u.degrees_of_freedom <= 0) {
    u.error = "no degrees of freedom left: " + std::to_string(data.NumPoints()) + " corners for " +
              std::to_string(p) + " parameters";
    return u;
  }
  Eigen::MatrixXd h;
  Eigen::VectorXd g;
  double sse = 0.0;
  if (!ReducedNormalEquations(data, mask, intrinsics, poses, &h, &g, &sse)) {
    u.error = "the normal equations at this estimate are singular or not finite";
    return u;
  }
  u.residual_sigma_px = std::sqrt(sse / u.degrees_of_freedom);
  const Eigen::LDLT<Eigen::MatrixXd> ldlt(h);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().array() > 0).all()) {
    u.error = "the data do not determine every estimated parameter (singular information matrix)";
    return u;
  }
  u.covariance = u.residual_sigma_px * u.residual_sigma_px *
                 ldlt.solve(Eigen::MatrixXd::Identity(h.rows(), h.cols()));
  u.names = mask.FreeNames();
  for (int i = 0; i < u.covariance.rows(); ++i) u.std.push_back(std::sqrt(u.covariance(i, i)));

  // Projection uncertainty of points far along each grid pixel's ray.
  u.grid_cols = options.grid_cols;
  u.grid_rows = options.grid_rows;
  const auto params = intrinsics.ToArray();
  const double zero[3] = {0, 0, 0};
  Eigen::Matrix<double, 2, internal::kNumJacobianCols> jac;
  Eigen::MatrixXd j_free(2, free.size());
  double best_center = 1e300;
  double sum = 0.0;
  // Stacked over the grid: d uv / d free intrinsics, and d uv / d camera rotation.
  const int num_grid = options.grid_rows * options.grid_cols;
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(2 * num_grid, free.size());
  Eigen::MatrixXd b = Eigen::MatrixXd::Zero(2 * num_grid, 3);
  for (int r = 0; r < options.grid_rows; ++r) {
    for (int c = 0; c < options.grid_cols; ++c) {
      const Eigen::Vector2d q(c * (data.image_size.width - 1.0) / (options.grid_cols - 1),
                              r * (data.image_size.height - 1.0) / (options.grid_rows - 1));
      Eigen::Vector2d xy;
      double s = 0.0;
      if (Unproject(intrinsics, q, &xy)) {
        const Eigen::Vector3d point = Eigen::Vector3d(xy.x(), xy.y(), 1.0) * options.distance_mm;
        double uv[2];
        internal::ProjectWithJacobian(intrinsics.model, params.data(), zero, zero, point, uv, &jac);
        for (size_t f = 0; f < free.size(); ++f) j_free.col(f) = jac.col(free[f]);
        s = std::sqrt((j_free * u.covariance * j_free.transpose()).trace());
        const int g = r * options.grid_cols + c;
        a.middleRows(2 * g, 2) = j_free;
        // With the camera at the origin, d uv / d rvec at rvec = 0 is the rotation's effect.
        b.middleRows(2 * g, 2) = jac.middleCols(CameraIntrinsics::kNumParams, 3);
      }
      u.projection_std_px.push_back(s);
      sum += s;
      u.projection_std_max_px = std::max(u.projection_std_max_px, s);
      const double d = (q - Eigen::Vector2d(intrinsics.cx_px, intrinsics.cy_px)).norm();
      if (d < best_center) {
        best_center = d;
        u.projection_std_center_px = s;
      }
    }
  }
  u.projection_std_mean_px = sum / u.projection_std_px.size();
  const int gc = options.grid_cols, gr = options.grid_rows;
  const int corners[4] = {0, gc - 1, (gr - 1) * gc, gr * gc - 1};
  for (int i : corners)
    u.projection_std_corner_px = std::max(u.projection_std_corner_px, u.projection_std_px[i]);
  // Rotation absorbed: M = (I - B (B^T B)^-1 B^T) A maps a parameter error to what is left of
  // the grid's projection change once the best-fitting rotation is taken out.
  const Eigen::MatrixXd btb = b.transpose() * b;
  const Eigen::LDLT<Eigen::MatrixXd> rot(btb);
  const Eigen::MatrixXd m = a - b * rot.solve(b.transpose() * a);
  const Eigen::MatrixXd cov = m * u.covariance * m.transpose();
  double aligned_sum = 0.0;
  for (int g = 0; g < num_grid; ++g) {
    const double s = std::sqrt(std::max(0.0, cov(2 * g, 2 * g) + cov(2 * g + 1, 2 * g + 1)));
    u.projection_std_aligned_px.push_back(s);
    aligned_sum += s;
    u.projection_std_aligned_max_px = std::max(u.projection_std_aligned_max_px, s);
  }
  u.projection_std_aligned_mean_px = aligned_sum / num_grid;
  for (int i : corners) {
    u.projection_std_aligned_corner_px =
        std::max(u.projection_std_aligned_corner_px, u.projection_std_aligned_px[i]);
  }
  u.ok = true;
  return u;
}

}  // namespace calibd
