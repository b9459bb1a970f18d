// Held-out validation of a calibration: what its error is on views it was not fitted to.
//
//  - Leave-one-view-out: for every view, refit (joint LM, warm-started from the full fit) on
//    all the others, then solve only that view's pose under the refitted intrinsics and
//    measure its residuals. The held-out RMS pools those residuals. With 6 pose parameters
//    still fitted per held-out view it is slightly above the training RMS on good data;
//    much above means the intrinsics do not generalise (overfitting, or a bad view).
//  - Split-half cross-validation: fit the even and the odd views separately and compare the
//    two models' projections over the image (CompareProjections, rotation absorbed) with the
//    difference their own uncertainties predict; a ratio well above 1 means the halves
//    disagree more than noise explains.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/calibration_data.h"
#include "core/camera_model.h"
#include "core/levenberg_marquardt.h"

namespace calibd {

struct ValidationOptions {
  LmOptions lm;            // for the refits
  bool split_half = true;  // also run the split-half cross-validation (needs >= 4 views)
  // Split-half: models drawn from each half's covariance to predict the difference, >= 1;
  // `seed` makes the prediction reproducible.
  int num_samples = 64;
  uint64_t seed = 1;
  std::vector<std::string> Validate() const {
    std::vector<std::string> e = lm.Validate();
    if (num_samples < 1)
      e.push_back("validation.num_samples = " + std::to_string(num_samples) + ": must be >= 1");
    return e;
  }
};

struct HeldOutView {
  std::string name;
  int num_points = 0;
  double rms_px = 0.0;  // of this view under the intrinsics fitted without it
};

struct ValidationResult {
  bool ok = false;
  std::string error;
  double training_rms_px = 0.0;  // of the full fit, for comparison
  double held_out_rms_px = 0.0;  // leave-one-view-out, pooled over every corner
  std::vector<HeldOutView> views;
  // Split-half (when run): RMS projection difference between the two halves' models over the
  // image (rotation absorbed), and the difference their uncertainties predict, measured the
  // same way on models drawn from each half's covariance; ratio = measured / predicted, about
  // 1 when the halves agree as well as their noise allows.
  bool split_half_run = false;
  double split_half_difference_px = 0.0;
  double split_half_predicted_px = 0.0;
  double split_half_ratio = 0.0;
};
void to_json(nlohmann::json& j, const ValidationResult& v);

// `intrinsics` and `poses` are the full fit over `mask` (e.g. RefineLm's output).
ValidationResult ValidateCalibration(const CalibrationData& data, const IntrinsicsMask& mask,
                                     const CameraIntrinsics& intrinsics,
                                     const std::vector<Pose>& poses,
                                     const ValidationOptions& options = {});

}  // namespace calibd
