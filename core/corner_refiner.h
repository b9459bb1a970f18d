// Sub-pixel chessboard corner refinement by fitting a blurred X-junction model.
//
// Around a corner estimate, the image is modelled as an ideal X-junction (two straight edge
// lines crossing at the corner, alternating dark and light quadrants) blurred by an
// isotropic Gaussian:
//
//   I(p) = a + b * erf(d1(p) / (sqrt(2) sigma)) * erf(d2(p) / (sqrt(2) sigma))
//   d_k(p) = (p - c) . n_k,   n_k = (-sin phi_k, cos phi_k)
//
// with 7 parameters: the corner c = (u, v) in px, the two edge directions phi_1, phi_2 (rad,
// each line has its own angle, so perspective-skewed corners fit), the blur sigma (px), the
// mean level a and half-contrast b (grey levels; the sign of b says which quadrants are
// dark). Far from the corner along an edge the model is the exact blurred step; at the
// corner it is exact for perpendicular edges, and for skewed edges it stays point symmetric
// about c just like the true junction, so the fitted c is not biased by the approximation.
// The sensor's pixel area (a box of 1 px) is absorbed into sigma (box variance 1/12 px^2).
// The fit is Levenberg-Marquardt over the pixels of a (2 h + 1)^2 window centred on the
// rounded start, started from the given estimate (for example cv::cornerSubPix's) and edge
// directions (for example towards the neighbouring corners of the grid).
//
// Measured on 15 rendered Manta G-201 views (tools/render, 1624 x 1234, noise sigma 2 grey
// levels, optical blur 0.8 px, seed 15): RMS corner error against ground truth 0.010 px with
// the defaults (half window 6), against 0.038 px for cv::cornerSubPix with an 11 x 11 window
// on the same images; about 45 us per corner (4 ms per 88-corner board). See
// tests/core/corner_refiner_test.cpp.
//
// Pixel coordinates follow ARCHITECTURE.md: (0, 0) is the centre of the top-left pixel.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/internal/enum_names.h"

namespace calibd {

struct CornerRefinerOptions {
  // Half size of the fitting window, px: the window is (2 h + 1)^2 pixels, in [2, 20]. It
  // should stay clear of the neighbouring corners: RefineBoardCorners shrinks it to 40% of the
  // local corner spacing when that is smaller.
  int half_window_px = 6;
  // Pixels are weighted by a Gaussian of this sigma (px) centred on the current corner
  // estimate, re-centred after each of num_passes fits; 0 = uniform weights. >= 0.
  // (Measured on the rendered Manta set: uniform weights over the full window are the most
  // accurate, hence the defaults; weighting helps when clutter intrudes into the window.)
  double weight_sigma_px = 0.0;
  // Number of fits (each re-centring the weights), in [1, 5].
  int num_passes = 1;
  // Levenberg-Marquardt iterations per pass, in [1, 100].
  int max_iterations = 20;
  // Convergence: stop when the corner moves less than this in one step, px, > 0.
  double step_tolerance_px = 1e-4;
  // A fit whose corner ends farther than this from the start is rejected, px, > 0.
  double max_shift_px = 2.0;
  // A fit whose black-to-white step 2|b| is below this is rejected, grey levels, >= 0.
  double min_contrast = 10.0;
  // A fit whose RMS residual exceeds this fraction of the step 2|b| is rejected, in (0, 1].
  double max_relative_residual = 0.2;
  // Accepted range of the fitted blur sigma, px: 0 < min_sigma_px < max_sigma_px.
  double min_sigma_px = 0.15;
  double max_sigma_px = 6.0;

  // Every violated rule, one line each, naming the field, its value and the rule.
  std::vector<std::string> Validate() const;
};

// JSON: every field by name; fields missing from the input keep their defaults.
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE_WITH_DEFAULT(CornerRefinerOptions, half_window_px,
                                                weight_sigma_px, num_passes, max_iterations,
                                                step_tolerance_px, max_shift_px, min_contrast,
                                                max_relative_residual, min_sigma_px, max_sigma_px)

enum class CornerFitStatus {
  kNotRun,         // no fit was attempted
  kConverged,      // the fit converged and passed every check: corner_px is the fitted corner
  kOutsideImage,   // the window does not fit inside the image
  kNoConvergence,  // max_iterations reached without convergence
  kMovedTooFar,    // the fitted corner is more than max_shift_px from the start
  kLowContrast,    // the fitted step is below min_contrast
  kBadFit,         // residual too large, sigma out of range, or the edge lines nearly parallel
  kInvalidInput,   // nothing fitted: the image type, the grid or the options are not usable
};
inline constexpr internal::EnumName<CornerFitStatus> kCornerFitStatusNames[] = {
    {CornerFitStatus::kNotRun, "not_run"},
    {CornerFitStatus::kConverged, "converged"},
    {CornerFitStatus::kOutsideImage, "outside_image"},
    {CornerFitStatus::kNoConvergence, "no_convergence"},
    {CornerFitStatus::kMovedTooFar, "moved_too_far"},
    {CornerFitStatus::kLowContrast, "low_contrast"},
    {CornerFitStatus::kBadFit, "bad_fit"},
    {CornerFitStatus::kInvalidInput, "invalid_input"}};
CALIBD_ENUM_JSON(CornerFitStatus, kCornerFitStatusNames)

struct CornerFit {
  CornerFitStatus status = CornerFitStatus::kNotRun;
  // The fitted corner when status == kConverged, otherwise the start estimate unchanged.
  Eigen::Vector2d corner_px = Eigen::Vector2d::Zero();
  double sigma_px = 0.0;                   // fitted blur sigma (optics + pixel area), px
  double contrast = 0.0;                   // fitted black-to-white step 2|b|, grey levels
  double residual_rms = 0.0;               // RMS of the fit residuals, grey levels
  double edge_angles_rad[2] = {0.0, 0.0};  // fitted phi_1, phi_2
  int num_iterations = 0;

  bool ok() const { return status == CornerFitStatus::kConverged; }
};

// Fits the model around `start_px` in `image` (CV_8UC1 or CV_32FC1; any other type gives
// kInvalidInput, as images come from outside). edge_angle*_rad: approximate directions of the two
// edge lines through the corner (any two non-parallel directions within ~20 deg of the true ones;
// the grid directions towards neighbouring corners are ideal).
CornerFit RefineCorner(const cv::Mat& image, const Eigen::Vector2d& start_px,
                       double edge_angle1_rad, double edge_angle2_rad,
                       const CornerRefinerOptions& options);

// Refines every corner of a detected cols x rows grid given in canonical row-major order (any
// consistent grid order works), taking the edge directions and the local corner spacing from
// the grid neighbours. Returns one CornerFit per corner; failed fits keep their start. A grid
// that is not cols x rows (cols, rows >= 2) or invalid options give kInvalidInput for every
// corner.
std::vector<CornerFit> RefineBoardCorners(const cv::Mat& image,
                                          const std::vector<Eigen::Vector2d>& corners_px, int cols,
                                          int rows, const CornerRefinerOptions& options);

}  // namespace calibd
