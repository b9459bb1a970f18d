// The quality gate: whether a calibration is good enough for a production line to use, with
// the evidence. Every check compares one figure of the result with a configured limit; the
// verdict is "pass" only when every check passes, and every failed check is a reason naming
// the figure, its value and the limit ("held_out_rms_px = 1.31: must be <= 1").
//
// The figures (QualityFigures) come from the calibration result: views and corners used,
// image coverage of the used corners (ImageCoverage), held-out error (core/validation.h),
// projection uncertainty at the image corners (core/uncertainty.h) and the outlier fractions
// (core/outlier_rejection.h). A figure that could not be computed (e.g. no held-out
// validation for the paper method) fails its check: a line cannot trust what was not shown.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/calibration_data.h"
#include "core/internal/fields.h"

namespace calibd {

struct QualityGateOptions {
  // Views used in the final fit (after outlier rejection), >= 0. OpenCV's advice is 10-20.
  int min_views = 10;
  // Fraction of the image's coverage cells holding at least one used corner, in [0, 1], on a
  // coverage_cols x coverage_rows grid (each in [1, 64]; the capture scheduler's default 8x6).
  double min_coverage = 0.6;
  int coverage_cols = 8;
  int coverage_rows = 6;
  // Leave-one-view-out RMS, px, > 0, and relative to the training RMS, >= 1. Good data reach
  // about 1.05-1.15 (the held-out view's 6 pose parameters are still fitted).
  double max_held_out_rms_px = 1.0;
  double max_held_out_over_training = 1.3;
  // Projection uncertainty (1-sigma radius of where a far point lands, with what a rotation
  // of the whole camera explains removed: CalibrationUncertainty's "aligned" figure) at the
  // four image corners, the worst of them, px, > 0. 15 views with 0.1 px corner noise
  // covering 77% of a 1624x1234 image give about 0.6 px.
  double max_corner_projection_std_px = 1.0;
  // Corners rejected as outliers among the corners of the views used, in [0, 1] (the
  // issue's alarm: more than about 3% means the detection or the board is suspect), and
  // whole views rejected among all views, in [0, 1].
  double max_outlier_corner_fraction = 0.03;
  double max_rejected_view_fraction = 0.2;

  // Every violated rule ("gate.min_coverage = 2: must be in [0, 1]").
  std::vector<std::string> Validate() const;
};
CALIBD_FIELDS(QualityGateOptions, min_views, min_coverage, coverage_cols, coverage_rows,
              max_held_out_rms_px, max_held_out_over_training, max_corner_projection_std_px,
              max_outlier_corner_fraction, max_rejected_view_fraction)

// The figures the gate judges. A figure whose `*_ok` is false was not computed; `*_error`
// says why.
struct QualityFigures {
  bool usable = false;
  int num_views = 0;               // used in the final fit
  int num_views_total = 0;         // given
  int num_views_rejected = 0;      // rejected as outliers
  double coverage = 0.0;           // ImageCoverage of the used corners
  int num_corners_considered = 0;  // corners of the used views
  int num_corners_rejected = 0;    // among them, rejected as outliers
  bool held_out_ok = false;
  std::string held_out_error;
  double held_out_rms_px = 0.0;
  double training_rms_px = 0.0;
  bool uncertainty_ok = false;
  std::string uncertainty_error;
  double corner_projection_std_px = 0.0;  // aligned, worst of the four image corners
  // The lens model's guard (CheckModelValidity): judged for every model but opencv5 (whose
  // documents keep the checks they always had). A model whose mapping folds back, or whose
  // rational denominator vanishes, inside the image fails with `model_problem`.
  bool model_checked = false;
  bool model_valid = true;
  double model_valid_radius_px = 0.0;
  double image_radius_px = 0.0;
  std::string model_problem;
};

// One check: `figure` compared with `limit` by `rule` ("<=" or ">=").
struct GateCheck {
  std::string figure;
  double value = 0.0;
  double limit = 0.0;
  std::string rule;
  bool passed = false;
  std::string message;  // "coverage = 0.42: must be >= 0.6", or why it was not computed
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(GateCheck, figure, value, limit, rule, passed, message)

struct QualityVerdict {
  bool evaluated = false;  // false: the gate has not run (verdict "fail")
  bool pass = false;
  std::vector<GateCheck> checks;  // every check, in a fixed order
  // The failed checks.
  std::vector<GateCheck> Reasons() const;
  const char* Name() const { return pass ? "pass" : "fail"; }
};

// One entry of a verdict's reasons, as a result document holds it: the quality gate's
// "verdict_reasons" are GateCheck objects (figure, value, limit, rule, passed, message), a
// verification's "reasons" (core/verification.h) are strings. Every reader of a document
// (report, calibctl, the daemon's log) shows a reason through these, so both forms read alike.
//   - VerdictReasonMessage: the string itself, or the object's "message" when it is a string;
//     nullopt for anything else (for strict readers, which refuse a malformed document);
//   - VerdictReasonText: the same, with anything else shown as its JSON text cut to 200
//     bytes (for logs and screens, which show whatever a document holds).
std::optional<std::string> VerdictReasonMessage(const nlohmann::json& reason);
std::string VerdictReasonText(const nlohmann::json& reason);

// Fraction of the cols x rows cells of the image that hold at least one corner of `data`
// (every view's corners together), in [0, 1]; 0 for an empty image size.
double ImageCoverage(const CalibrationData& data, int cols, int rows);

QualityVerdict EvaluateQualityGate(const QualityFigures& figures,
                                   const QualityGateOptions& options);

}  // namespace calibd
