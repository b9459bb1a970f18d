// How uncertain a calibration is: standard deviations of every estimated parameter and of
// the projection across the image, from the Jacobian at the optimum and the measured
// residual noise (the first-order theory of least squares, as mrcal uses it).
//
// Model: corners are observed with independent Gaussian noise of the same sigma per
// coordinate. sigma is estimated from the residuals, sigma^2 = SSE / (2N - P) with N corners
// and P estimated parameters (free intrinsics plus 6 per view). The intrinsics' covariance is
// sigma^2 H^-1, H the Gauss-Newton normal matrix with every pose eliminated (Schur
// complement), so pose uncertainty is accounted for, not ignored.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/calibration_data.h"
#include "core/camera_model.h"
#include "core/levenberg_marquardt.h"

namespace calibd {

struct ProjectionUncertaintyOptions {
  // Grid over the whole image (corners included), >= 2 each.
  int grid_cols = 9;
  int grid_rows = 7;
  // Distance of the points projected, mm, > 0; mrcal's convention is "far away". The
  // uncertainty is of where a fixed point at this depth along each pixel's ray lands.
  double distance_mm = 1e6;
  std::vector<std::string> Validate() const;
};

struct CalibrationUncertainty {
  bool ok = false;
  std::string error;
  std::vector<std::string> names;  // the free parameters, packed order
  std::vector<double> std;         // their standard deviations, in their own units
  Eigen::MatrixXd covariance;      // free x free
  double residual_sigma_px = 0.0;  // estimated corner noise per coordinate
  int degrees_of_freedom = 0;      // 2N - P
  // Projection: per grid pixel, the 1-sigma radius sqrt(trace of the 2x2 covariance), px,
  // row-major grid_rows x grid_cols; and its summary.
  int grid_cols = 0, grid_rows = 0;
  std::vector<double> projection_std_px;
  double projection_std_mean_px = 0.0;
  double projection_std_max_px = 0.0;     // usually at an image corner
  double projection_std_center_px = 0.0;  // the grid point nearest the principal point
  double projection_std_corner_px = 0.0;  // the worst of the four image corners
  // The same with the part a small rotation of the whole camera explains removed (fitted by
  // least squares over the grid), as the split-half test and CompareProjections measure
  // differences: a principal-point error that a rotation undoes moves every far point alike
  // and does not bend a ray relative to the others. This is the figure the quality gate
  // judges at the image corners.
  std::vector<double> projection_std_aligned_px;
  double projection_std_aligned_mean_px = 0.0;
  double projection_std_aligned_max_px = 0.0;
  double projection_std_aligned_corner_px = 0.0;  // the worst of the four image corners

  // The std of `name` ("fx", "k1", ...), or 0 when that parameter was not estimated.
  double StdOf(const std::string& name) const;
};
void to_json(nlohmann::json& j, const CalibrationUncertainty& u);

// Uncertainty of a converged calibration: `intrinsics` and `poses` must be the least-squares
// optimum for `data` over the parameters in `mask` (e.g. the output of RefineLm).
CalibrationUncertainty EstimateUncertainty(const CalibrationData& data, const IntrinsicsMask& mask,
                                           const CameraIntrinsics& intrinsics,
                                           const std::vector<Pose>& poses,
                                           const ProjectionUncertaintyOptions& options = {});

}  // namespace calibd
