// Does an active calibration still hold? Verification on fresh views of the board, with
// figures a per-view pose refit cannot hide.
//
// Two checks:
//  (a) Residuals with the intrinsics FIXED. Each fresh view's pose is solved (PnP, then LM
//      over the 6 pose parameters only) under the active intrinsics, and the sum of squared
//      residuals is compared with what the calibration predicts for these views:
//        predicted_sse = sigma^2 (2N - 6V) + trace(H C)
//      sigma the calibration's corner noise per coordinate (its residual_sigma_px), N corners,
//      V views, H the fresh views' Gauss-Newton matrix of the intrinsics with every pose
//      eliminated (Schur complement) and C the calibration's intrinsics covariance. The first
//      term is the noise left after fitting 6 pose parameters per view, the second the part of
//      the calibration's own error that the poses cannot absorb (its projection uncertainty as
//      these views see it). residual_ratio = sse / predicted_sse is about 1 (chi-square with
//      2N - 6V degrees of freedom, divided by them) when the camera is unchanged and the
//      corners are as noisy as during calibration. A pose refit absorbs much of a change of
//      focal length (into distance) or principal point (into rotation), but not all of it on
//      tilted views: what remains shows up here.
//  (b) Intrinsics refit (when there are at least min_views_for_refit views). The same free
//      parameters are refitted on the fresh views (joint LM, from the active intrinsics) with
//      their own covariance C_fresh (core/uncertainty.h), and compared with the active ones:
//      d = fresh - active, D^2 = d^T (C + C_fresh)^-1 d. With an unchanged camera D^2 follows a
//      chi-square with k = number of free parameters degrees of freedom; it is reported as a
//      Gaussian-equivalent significance `significance_sigma` z: the z whose two-sided tail
//      P(|N(0,1)| >= z) equals the chi-square tail P(chi2_k >= D^2) (for k = 1, z = |d| / std).
//      Next to it the size of the change where it matters, in the image: the projection
//      difference between the two models over a 32 x 24 grid covering the whole image, a
//      small camera rotation absorbed (CompareProjections, the way mrcal compares models).
//
// A calibration without uncertainty (the paper method computes none: its extrinsics are held
// fixed) is verified too, with less to go on: the corner noise sigma is its RMS per
// coordinate (rms_px / sqrt(2)) and its own error is taken as zero (C = 0 in (a) and (b)), so
// both predictions are too small and the verdict errs toward degraded and drifted. The refit
// says "covariance_source": "none", and a last reason says so.
//
// Verdict (worst of the rules that apply; `reasons` lists every rule that fired):
//  - drifted: the intrinsics changed significantly AND by an amount that matters:
//      significance_sigma >= drifted_sigma (5) and projection RMS >= drifted_projection_px;
//    or, when no refit was run (too few views), residual_ratio >= residual_ratio_drifted.
//  - degraded: significance_sigma >= degraded_sigma (3) and projection RMS >=
//    degraded_projection_px; or residual_ratio >= residual_ratio_degraded.
//  - ok otherwise.
// Why both significance and size: significance alone flags changes far too small to matter
// when the corners are very clean (0.01 px noise makes a 0.05% focal change a 5 sigma
// event); a size alone flags the noise of a refit on a few views as drift. When a refit ran,
// the residual ratio alone never says drifted: the refit separates a changed camera from
// noisier corners (blur, lighting), and noisier corners are a degraded measurement, not a
// moved camera.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/calibration_data.h"
#include "core/calibration_document.h"
#include "core/camera_model.h"
#include "core/internal/enum_names.h"
#include "core/levenberg_marquardt.h"

namespace calibd {

struct VerificationOptions {
  // (a) residual_ratio (variance ratio: measured / predicted SSE) at or above which the
  // verdict is at least degraded. 2.0 = RMS 1.41x the prediction: far beyond chance for any
  // realistic number of corners (with 5 views of 88 corners the ratio's chance spread is
  // +/- 0.05, sqrt(2 / (2N - 6V))), and beyond the noise change of ordinary lighting
  // differences. > 1.
  double residual_ratio_degraded = 2.0;
  // (a) residual_ratio at or above which the verdict is drifted when no refit could be run
  // (RMS 5x the prediction: a camera model error, not a noise change). > residual_ratio_degraded.
  double residual_ratio_drifted = 25.0;
  // (b) Gaussian-equivalent significance of the intrinsics difference (see header), sigma.
  // 0 < degraded_sigma <= drifted_sigma.
  double degraded_sigma = 3.0;
  double drifted_sigma = 5.0;
  // (b) RMS projection difference over the image (rotation absorbed), px, below which a
  // significant difference is too small to matter. 0 <= degraded_projection_px <=
  // drifted_projection_px. 0.1 px is the order of a good calibration's own projection
  // uncertainty; 0.5 px is where measurements made with the old model visibly go wrong.
  double degraded_projection_px = 0.1;
  double drifted_projection_px = 0.5;
  // (b) The refit needs this many views (>= 3; fewer do not determine 8 intrinsics well);
  // with fewer, only (a) decides. `refit_intrinsics` false skips (b) altogether.
  bool refit_intrinsics = true;
  int min_views_for_refit = 4;
  // Pose solves and the refit.
  LmOptions lm;

  // Every violated rule, one line each ("verification.drifted_sigma = 2: must be >=
  // verification.degraded_sigma = 3").
  std::vector<std::string> Validate() const;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE_WITH_DEFAULT(VerificationOptions, residual_ratio_degraded,
                                                residual_ratio_drifted, degraded_sigma,
                                                drifted_sigma, degraded_projection_px,
                                                drifted_projection_px, refit_intrinsics,
                                                min_views_for_refit)

enum class Verdict { kOk, kDegraded, kDrifted };
inline constexpr internal::EnumName<Verdict> kVerdictNames[] = {
    {Verdict::kOk, "ok"}, {Verdict::kDegraded, "degraded"}, {Verdict::kDrifted, "drifted"}};
CALIBD_ENUM_JSON(Verdict, kVerdictNames)
const char* VerdictName(Verdict verdict);

enum class VerificationTermination {
  kNotRun,
  kDone,          // verdict and figures are set
  kInvalidInput,  // bad options, data, or a calibration without uncertainty: see `error`
  kFailed,        // a fresh view has no pose under the active intrinsics: see `error`
};
inline constexpr internal::EnumName<VerificationTermination> kVerificationTerminationNames[] = {
    {VerificationTermination::kNotRun, "not_run"},
    {VerificationTermination::kDone, "done"},
    {VerificationTermination::kInvalidInput, "invalid_input"},
    {VerificationTermination::kFailed, "failed"}};
CALIBD_ENUM_JSON(VerificationTermination, kVerificationTerminationNames)

// (a) Fresh views' residuals with the intrinsics fixed.
struct ResidualCheck {
  int num_views = 0;
  int num_points = 0;
  int degrees_of_freedom = 0;  // 2N - 6V
  double sse_px2 = 0.0;
  double rms_px = 0.0;                         // sqrt(sse / N), per corner
  double calibration_sigma_px = 0.0;           // the calibration's corner noise per coordinate
  double predicted_noise_sse_px2 = 0.0;        // sigma^2 (2N - 6V)
  double predicted_calibration_sse_px2 = 0.0;  // trace(H C)
  double predicted_sse_px2 = 0.0;
  double predicted_rms_px = 0.0;  // sqrt(predicted_sse / N)
  double residual_ratio = 0.0;    // sse / predicted_sse
  struct View {
    std::string name;
    int num_points = 0;
    double rms_px = 0.0;
    Pose pose;  // cam_from_board under the active intrinsics
  };
  std::vector<View> views;
};

// (b) The intrinsics refitted on the fresh views against the active ones.
struct RefitCheck {
  bool run = false;
  std::string not_run_reason;  // when !run
  std::string lm_report;
  CameraIntrinsics intrinsics;  // refitted
  double rms_px = 0.0;          // of the refit
  double fresh_sigma_px = 0.0;  // the fresh views' corner noise per coordinate, from the refit
  struct Parameter {
    std::string name;
    double active = 0.0, fresh = 0.0, difference = 0.0;
    double combined_std = 0.0;  // sqrt(active var + fresh var)
    double z = 0.0;             // difference / combined_std
  };
  std::vector<Parameter> parameters;  // the free ones, packed order
  // "full": the calibration file holds the intrinsics covariance; "diagonal": it holds only
  // the standard deviations, correlations taken as 0 (less exact; re-run calibrate to get the
  // covariance); "none": it holds no uncertainty, the calibration's own error is taken as 0
  // (see the header).
  std::string covariance_source;
  int dof = 0;                      // k, the number of free parameters
  double chi2 = 0.0;                // D^2
  double mahalanobis = 0.0;         // D
  double significance_sigma = 0.0;  // Gaussian-equivalent z (see header)
  double projection_rms_px = 0.0;   // active vs refit, over the image, rotation absorbed
  double projection_max_px = 0.0;
};

struct VerificationResult {
  VerificationTermination termination = VerificationTermination::kNotRun;
  bool usable = false;
  std::string error;
  Verdict verdict = Verdict::kOk;
  std::vector<std::string> reasons;  // every rule that fired, or why ok
  ResidualCheck residuals;
  RefitCheck refit;
  VerificationOptions options;  // as used (the thresholds)
  std::string calibration_id;   // the active document's id, if it has one
  double wall_s = 0.0;

  // e.g. "drifted: residuals 31.2x predicted (RMS 0.061 px vs 0.011 px); intrinsics differ
  // at 48.1 sigma, projection 7.92 px RMS".
  std::string BriefReport() const;
};
// Document in the "calibd.verification/1" schema: verdict, reasons, residuals, refit,
// thresholds, termination, error.
void to_json(nlohmann::json& j, const VerificationResult& result);

// Verifies `active` on `fresh_views`, which must use the calibration's image size and board.
// The calibration should carry its uncertainty (calibd calibrate writes it for lm, qpso and
// hybrid); without it (paper) the verification is the cruder one the header describes. Never
// throws: bad input gives kInvalidInput with every reason in `error`.
VerificationResult VerifyCalibration(const CalibrationDocument& active,
                                     const CalibrationData& fresh_views,
                                     const VerificationOptions& options = {});

// The decision rules of the header on given figures (what VerifyCalibration applies);
// appends every rule that fired to *reasons.
Verdict DecideVerdict(const ResidualCheck& residuals, const RefitCheck& refit,
                      const VerificationOptions& options, std::vector<std::string>* reasons);

// Gaussian-equivalent significance of a chi-square value with `dof` degrees of freedom: the
// z >= 0 with P(|N(0,1)| >= z) = P(chi2_dof >= chi2). Exact for any chi2 (computed in log
// space, so z = 40 is still resolved); for dof = 1 it equals sqrt(chi2).
double ChiSquareSignificanceSigma(double chi2, int dof);

}  // namespace calibd
