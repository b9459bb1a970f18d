// Choosing the lens model by evidence (`--model auto`): fit every candidate model, compare
// what each leaves on views it was not fitted to, and take the simplest model whose held-out
// error is not significantly worse than the best's, unless its two halves disagree more than
// their noise explains. Neither the training RMS nor the quality gate can make this choice: a
// five-coefficient fit of a wide lens reaches a small RMS and a "pass" while missing the image
// corners by pixels (README, "Lens models").
//
// The evidence, per candidate (core/validation.h, computed by every least-squares Calibrate):
//  - leave-one-view-out: each view's RMS under the intrinsics fitted without it. Two
//    candidates are compared view by view (paired by view name): d_v = n_v (rms_c,v^2 -
//    rms_best,v^2), the held-out squared error the candidate adds on view v. Its excess is
//    sum(d_v) / sum(n_v rms_best,v^2); its significance is a paired t over the N views both
//    used of l_v = log(rms_c,v / rms_best,v): t = mean(l) / (sd(l) / sqrt(N)) (scale-free, so
//    the views' own difficulty cancels and a few hard views do not drown a difference that
//    every view shows).
//  - split-half (mrcal's cross-validation diff): the projection difference between the models
//    fitted to the even and to the odd views, over the image, against the difference their
//    own uncertainties predict (ratio = measured / predicted, about 1 when the model is rich
//    enough; well above 1 when what the model cannot represent depends on where the views
//    were).
// A candidate is adequate when its held-out error is not significantly worse than the best
// candidate's (t <= significance_sigma, or an excess below min_relative_excess, too small to
// matter) and its split-half ratio is at most max_split_half_ratio (or the smallest ratio of
// the validated candidates times split_half_tolerance, whichever is larger: a set whose most
// consistent model still disagrees across halves is judged relative to it). The chosen model is the
// first adequate candidate in order of simplicity: fewer free parameters first, and among equals
// the order of `candidates` (by default the pinhole family before the fisheye). If no candidate is
// adequate (none could be validated), the candidate with the lowest held-out RMS is chosen, and the
// reason says so.
#pragma once

#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/camera_model.h"
#include "core/validation.h"

namespace calibd {

struct ModelSelectionOptions {
  // The models fitted, at least one, each once. The order breaks ties in simplicity.
  std::vector<LensModel> candidates = {LensModel::kOpenCv5, LensModel::kFisheye,
                                       LensModel::kRational, LensModel::kThinPrism};
  // One-sided paired test on the held-out squared error, in standard errors, > 0.
  double significance_sigma = 2.0;
  // A held-out excess below this fraction of the best's held-out squared error is too small to
  // matter whatever its significance, in [0, 1).
  double min_relative_excess = 0.01;
  // Split-half ratio at or below which the halves agree well enough, >= 1, and the factor over
  // the most self-consistent candidate's ratio still accepted, >= 1. One split and 64 samples
  // make the ratio noisy: the true model of the rendered seed camera shows 1.8, the five
  // coefficients of the wide lens 5.2 (README, "Lens models").
  double max_split_half_ratio = 3.0;
  double split_half_tolerance = 1.5;

  // Every violated rule ("model_selection.significance_sigma = 0: must be > 0").
  std::vector<std::string> Validate() const;
};

struct ModelCandidate {
  LensModel model = LensModel::kOpenCv5;
  bool usable = false;  // the fit produced a usable result
  std::string error;    // why not, or why it could not be validated
  int num_free_parameters = 0;
  std::string verdict;  // the quality gate's verdict of this fit ("pass", "fail")
  double training_rms_px = 0.0;
  bool validated = false;  // held-out figures computed
  double held_out_rms_px = 0.0;
  bool split_half_run = false;
  double split_half_difference_px = 0.0;
  double split_half_predicted_px = 0.0;
  double split_half_ratio = 0.0;
  // Against the candidate with the lowest held-out RMS (0 for that one): the held-out squared
  // error this one adds, as a fraction of the best's, its paired significance in standard
  // errors, and the views compared.
  double held_out_excess = 0.0;
  double excess_sigma = 0.0;
  int num_views_compared = 0;
  bool adequate = false;
  std::string assessment;  // one line: why adequate or not
};
void to_json(nlohmann::json& j, const ModelCandidate& c);
void from_json(const nlohmann::json& j, ModelCandidate& c);

struct ModelSelection {
  LensModel chosen = LensModel::kOpenCv5;
  LensModel best_held_out = LensModel::kOpenCv5;  // the lowest held-out RMS
  std::string reason;                             // why `chosen` won, one sentence
  std::vector<ModelCandidate> candidates;         // in the order fitted
};
void to_json(nlohmann::json& j, const ModelSelection& s);
void from_json(const nlohmann::json& j, ModelSelection& s);

// Judges filled-in candidates (every field up to num_views_compared's inputs: usable,
// validated, the held-out and split-half figures) and the per-view held-out errors: fills
// held_out_excess, excess_sigma, num_views_compared, adequate, assessment, and returns the
// selection. `held_out_views[i]` holds candidate i's leave-one-view-out views
// (ValidationResult::views). Pure; the rule is in the file comment.
ModelSelection JudgeCandidates(std::vector<ModelCandidate> candidates,
                               const std::vector<std::vector<HeldOutView>>& held_out_views,
                               const ModelSelectionOptions& options);

// A table for people, one row per candidate (model, parameters, training and held-out RMS,
// excess and its sigma, split-half difference and ratio, adequate), then the reason.
std::string ModelSelectionTable(const ModelSelection& selection);

}  // namespace calibd
