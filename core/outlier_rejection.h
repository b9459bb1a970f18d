// Outlier rejection at two levels, around a least-squares calibration:
//
//  - Corners: fit, estimate the corner noise robustly, reject every corner whose residual is
//    beyond k sigma, refit; repeat until the set of rejected corners does not change (a corner
//    rejected early may come back once a worse one is gone). The noise is the per-coordinate
//    sigma of the uncertainty model (core/uncertainty.h), estimated from the median residual
//    norm: for isotropic Gaussian noise the norm is Rayleigh distributed, median
//    sigma * sqrt(2 ln 2), so sigma = median / 1.1774, times sqrt(2N / (2N - P)) for the
//    degrees of freedom the fit used. A clean corner's norm exceeds k sigma with probability
//    exp(-k^2 / 2): 3.7e-6 at the default k = 5 (at k = 4 it is 3.4e-4, one false rejection
//    in every second clean set of 1500 corners).
//  - Views: a misdetected or moving board, or a view from another camera, is not a few bad
//    corners but a view whose corners all disagree with the model the others fit. Each view's
//    leave-one-view-out RMS over its inlier corners (core/validation.h: refit without it, solve
//    only its pose) is compared with the other views' robustly (median + k MAD, and a ratio to
//    the median); a view that is far beyond, or that lost more than a fraction of its corners
//    to the corner test, is rejected whole (its corners are then not counted as corner
//    outliers), one view per round, worst first, and everything is refitted.
#pragma once

#include <stop_token>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/calibration_data.h"
#include "core/camera_model.h"
#include "core/internal/fields.h"
#include "core/levenberg_marquardt.h"

namespace calibd {

struct OutlierOptions {
  // Whether Calibrate() runs the rejection at all.
  bool enabled = true;
  // Corner level: reject corners whose residual norm exceeds corner_k_sigma times the robust
  // per-coordinate noise sigma, in [2, 100], and at least corner_min_threshold_px, >= 0 (so
  // rendered data with 0.01 px noise do not lose corners a hundredth of a pixel off).
  bool reject_corners = true;
  double corner_k_sigma = 5.0;
  double corner_min_threshold_px = 0.5;
  // View level (needs >= 4 views kept): reject the view whose held-out RMS exceeds the
  // median held-out RMS of the views by more than view_k_mad robust standard deviations
  // (1.4826 MAD), > 0, and by more than view_min_excess_px, >= 0, and is more than
  // view_min_ratio times the median, >= 1; or that lost more than
  // view_max_rejected_corner_fraction of its corners to the corner test, in (0, 1].
  bool reject_views = true;
  double view_k_mad = 5.0;
  double view_min_excess_px = 0.1;
  double view_min_ratio = 2.0;
  double view_max_rejected_corner_fraction = 0.25;
  // Never reject more than this fraction of the views, in [0, 1).
  double max_rejected_view_fraction = 0.34;
  // Refits at most, corner and view rounds together, in [1, 100].
  int max_rounds = 20;

  // Every violated rule ("outliers.corner_k_sigma = 1: must be in [2, 100]").
  std::vector<std::string> Validate() const;
};
CALIBD_FIELDS(OutlierOptions, enabled, reject_corners, corner_k_sigma, corner_min_threshold_px,
              reject_views, view_k_mad, view_min_excess_px, view_min_ratio,
              view_max_rejected_corner_fraction, max_rejected_view_fraction, max_rounds)

struct RejectedCorner {
  int view = 0;              // index into CalibrationData::views
  std::string image;         // that view's name
  int corner = 0;            // index within the view's points
  int corner_id = 0;         // the board corner it is (CalibrationView::CornerId)
  double residual_px = 0.0;  // norm of its residual under the final fit
  std::string reason;
};

struct RejectedView {
  int view = 0;
  std::string image;
  double held_out_rms_px = 0.0;         // when it was rejected
  double median_held_out_rms_px = 0.0;  // of all views then
  double rejected_corner_fraction = 0.0;
  std::string reason;
};

struct OutlierResult {
  bool run = false;  // false: not requested or not applicable (`error` says which)
  bool ok = false;   // true: the final fit is usable
  std::string error;
  int rounds = 0;                       // refits made
  double sigma_px = 0.0;                // robust per-coordinate corner noise, final
  double threshold_px = 0.0;            // corner rejection threshold on the residual norm, final
  double rms_before_px = 0.0;           // of the fit to every corner
  double rms_after_px = 0.0;            // of the final fit, over the used corners
  int num_corners_total = 0;            // every corner of every view
  int num_corners_considered = 0;       // the corners of the views kept
  std::vector<RejectedCorner> corners;  // in the views kept
  std::vector<RejectedView> views;
  std::vector<bool> view_used;                 // per view
  std::vector<std::vector<bool>> corner_used;  // per view, per corner
  std::vector<std::string> warnings;

  // Rejected corners among the corners of the views kept, in [0, 1].
  double CornerFraction() const;
  int NumCornersUsed() const;
  // `data` with only the used views and corners; *used_views gets their indices.
  CalibrationData Apply(const CalibrationData& data, std::vector<int>* used_views) const;
};
void to_json(nlohmann::json& j, const OutlierResult& r);

// Robust per-coordinate noise sigma from residual norms (see the file comment), corrected for
// `num_parameters` fitted to the 2 * norms.size() coordinates; 0 for no norms.
double RobustSigmaPx(std::vector<double> norms, int num_parameters);

// On entry *intrinsics and *poses (one per view of `data`) are the least-squares fit over
// `mask` to every corner; on return they are the fit to the corners kept, and a rejected
// view's pose is re-solved under the final intrinsics. Refits are joint LM with `lm`.
OutlierResult RejectOutliers(const CalibrationData& data, const IntrinsicsMask& mask,
                             const OutlierOptions& options, const LmOptions& lm,
                             CameraIntrinsics* intrinsics, std::vector<Pose>* poses,
                             std::stop_token stop = {});

}  // namespace calibd
