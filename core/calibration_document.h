// A calibration result as a typed document: the "calibd.calibration/1" schema that `calibd
// calibrate` writes as result.json and the daemon stores as its candidate and active
// calibrations, with one codec beside it (to_json and the strict reader
// CalibrationDocumentFromJson). Every field the document carries is a member; nothing is kept
// as raw JSON. DocumentFromResult builds it from a CalibrationResult without going through
// JSON, and to_json(CalibrationResult) (core/calibration.h) is to_json of that document, so
// there is one writer. `calibd report`, `export` and `verify` (core/report.h, core/export.h,
// core/verification.h) and the daemon work on this type.
//
// The document, field by field (the member it is read into in brackets; "written when" is the
// writer's rule, and a reader takes the field's absence as that rule's "not written"):
//  - "schema": exactly "calibd.calibration/1" (required);
//  - "usable" [usable]: a document saying false is refused by the reader (it holds no
//    calibration; the refusal quotes its "error"); absent reads as true;
//  - "termination" [termination], "method" [method], "error" [error, written when not empty];
//  - "image_size" [image_size] (required): [width, height], or {"width", "height"} on input;
//  - "board" [board, charuco] (required): a chessboard {cols, rows, square_mm} ("type"
//    absent or "chessboard"), or a ChArUco board {type: "charuco", squares_x, squares_y,
//    square_mm, marker_mm, dictionary, layout, cols, rows} (core/charuco_board.h; cols and rows
//    are its corners', squares - 1, and must say so when present; [board] is its
//    ChessboardEquivalent());
//  - "intrinsics" [intrinsics] (required): {fx, fy, cx, cy} required, skew k1 k2 p1 p2 k3
//    default to 0; "camera_matrix" and "distortion" are written from it (and not read);
//  - "free_parameters" [free_parameters] (required, not empty, names from
//    CameraIntrinsics::kParamNames in packed order), "requested_parameters",
//    "fixed_parameters" ([{name, value, estimate, std, reason}]);
//  - "rms_px" (required), "training_rms_px", "training_views", "sse_px2", "num_corners";
//  - "views" [views]: per image "image", "used", "num_corners", "num_corners_rejected",
//    "rms_px", "rvec", "tvec_mm" (num_corners, rms_px and the pose required for used views),
//    "reason" (written when not used, or set), "corners_px" (written when known: [[u, v],
//    ...]), "corner_ids" beside them (which board corner each is, id = row * cols + col;
//    one per corner, each in [0, cols * rows), none twice; required with corners_px for a
//    ChArUco board; absent for a chessboard view, whose corners_px are then every corner in
//    canonical order); an image without a board is {image, used: false, reason} only; a view kept
//    from a recording also has "frame", "timestamp_s", "sharpness_per_px", "num_frames_averaged";
//  - "initial" [initial]: Zhang's start, {camera_matrix, distortion, rms_px, sse_px2};
//  - "optimizer" [optimizer]: {name, particles, iterations, seed, evaluations, threads,
//    param_names (kParamNames, not read), history: [{phase, iteration, fitness, params,
//    evaluations}], qpso_report, lm_report, wall_s, zhang_wall_s, qpso_wall_s, lm_wall_s};
//  - "uncertainty" [uncertainty] (core/uncertainty.h's JSON), written when ok or with an
//    error; when "ok" its "estimated" must equal free_parameters and every estimated
//    parameter needs its "std", residual_sigma_px and degrees_of_freedom; "covariance"
//    (estimated x estimated, symmetric, variances >= 0) when the file has it (written since
//    the covariance was added to the JSON; without it only the std are known);
//  - "validation" [validation, validation_wall_s] (core/validation.h's JSON plus "wall_s"),
//    written when ok or with an error;
//  - "outliers" [outliers, outliers_wall_s] (core/outlier_rejection.h's JSON plus "wall_s"),
//    written when run or with an error; a rejected corner's "corner_id" is written for a
//    ChArUco board only (a chessboard's is its "corner", which it is read as when absent);
//  - "coverage", "verdict" [verdict: the quality gate's "pass" / "fail"; other words are
//    kept as they are], "verdict_reasons" [verdict_reasons: the gate's failed checks, or
//    strings] ("reasons" is read as its older spelling), "quality_gate" [quality_gate:
//    {evaluated, checks}];
//  - "verification" [verification]: {verdict, reasons}, a verification's verdict attached to
//    the document (read and written when present);
//  - "capture" [capture]: `calibd calibrate --replay`'s capture guidance (frames_seen, kept,
//    rejected, coverage, border_coverage, ready, missing, next_pose, fps), when present;
//  - the daemon's: "finished_at" (the daemon, when the calibration ended), "id" and
//    "activated_at" (the state store, on activation), "forced" (true when saved past a failed
//    gate); each written when set.
// Numbers must be finite where the calibration is (intrinsics, RMS, poses, uncertainty);
// figures that report on the run (timings, validation, outliers, gate values) may also be
// null, which is how a non-finite number is written, and read back as NaN.
//
// Every error names the field and what was wrong ("intrinsics.fx: missing",
// "image_size: expected [width, height] or {\"width\", \"height\"}"), quoting the offending
// value through JsonForMessage (never a whole document, never raw bytes). Fields the reader
// does not know are ignored. Nothing here throws: every malformed input, whatever its JSON
// types, is a false return with the error. A document the reader accepts is one the daemon,
// report, export and verify can use without further checks, and re-serializes to the JSON it
// was read from whenever that JSON was written by to_json.
#pragma once

#include <cmath>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/board.h"
#include "core/calibration.h"
#include "core/camera_model.h"
#include "core/charuco_board.h"
#include "core/levenberg_marquardt.h"
#include "core/outlier_rejection.h"
#include "core/quality_gate.h"
#include "core/uncertainty.h"
#include "core/validation.h"

namespace calibd {

inline constexpr const char* kCalibrationSchema = "calibd.calibration/1";

// Largest board side a document may name, inner corners (a board's corner count must fit an
// int with room to spare; no real target comes near).
inline constexpr int kMaxBoardSideCorners = 1000;

// Untrusted text made fit for an error message or a log line: printable ASCII as is, every
// other byte as \xHH, at most `max_bytes` of the input (longer input ends in
// "... (N bytes)"). For file contents, parser messages that quote them, names from requests.
std::string EscapeForMessage(std::string_view bytes, size_t max_bytes = 64);
// A JSON value as an error quotes it: numbers, booleans and null as JSON; strings as JSON
// with every non-ASCII character escaped, cut to 64 bytes; arrays and objects by their size
// only ("an array of 3", "an object of 2 keys"), so an error never copies a document.
std::string JsonForMessage(const nlohmann::json& value);
// nlohmann's parse_error text (e.what()) with the input bytes it quotes ("last read: '...'")
// escaped and cut as EscapeForMessage does.
std::string JsonParseErrorForMessage(std::string_view what);

// One reason of a verdict: the quality gate's failed check (written as the GateCheck
// object), or a verification's sentence (written as a string). On input a check needs its
// "message" string; its other fields default as GateCheck's do.
struct VerdictReason {
  std::optional<GateCheck> check;
  std::string text;  // when !check
  // What a reader shows: the check's message, or the text.
  const std::string& Message() const { return check ? check->message : text; }
};

// What the capture scheduler said of a view kept from a recording (`calibd calibrate
// --replay`): the view's "frame", "timestamp_s", "sharpness_per_px", "num_frames_averaged"
// (its "reason" is then what the view added).
struct CalibrationDocumentViewCapture {
  uint64_t frame = 0;
  double timestamp_s = 0.0;
  double sharpness_per_px = 0.0;
  int num_frames_averaged = 1;
};

// One entry of the document's "views": a view of the calibration (ViewResult: its `name` is
// "image", `num_points` is "num_corners"), or, with `fitted` false, an image `calibd
// calibrate` found no board in (written as {image, used: false, reason} only).
struct CalibrationDocumentView : ViewResult {
  bool fitted = true;
  std::optional<CalibrationDocumentViewCapture> capture;
};

// The document's "capture" (`calibd calibrate --replay`): the capture scheduler's guidance
// at the end of the recording (core/capture_scheduler.h) and the frame rate replayed at.
struct CalibrationDocumentCapture {
  int frames_seen = 0;
  int kept = 0;
  std::map<std::string, int> rejected;  // frames by reason
  double coverage = 0.0;
  double border_coverage = 0.0;
  bool ready = false;
  std::vector<std::string> missing;
  struct NextPose {
    bool valid = false;
    double center_u_px = 0.0, center_v_px = 0.0;
    double size = 0.0;
    double tilt_x_deg = 0.0, tilt_y_deg = 0.0;
    std::string text;
  } next_pose;
  double fps = 0.0;
};

// The document's "initial": Zhang's start (or the given initial intrinsics).
struct CalibrationDocumentInitial {
  CameraIntrinsics intrinsics;  // from "camera_matrix" and "distortion"
  double rms_px = 0.0;
  double sse_px2 = 0.0;
};

// The document's "optimizer": CalibrationResult's bookkeeping.
struct CalibrationDocumentOptimizer {
  std::string name;  // "lm" for the lm method, "qpso" for the others
  int particles = 0;
  int iterations = 0;
  uint64_t seed = 0;
  int64_t num_evaluations = 0;  // "evaluations"
  int num_threads = 1;          // "threads"
  std::vector<HistoryEntry> history;
  std::string qpso_report, lm_report;
  double wall_s = 0.0, zhang_wall_s = 0.0, qpso_wall_s = 0.0, lm_wall_s = 0.0;
};

// The document's "verification": a verification's verdict attached to the calibration.
struct CalibrationDocumentVerification {
  std::string verdict;  // "ok", "degraded", "drifted", or as written
  std::vector<VerdictReason> reasons;
};

struct CalibrationDocument {
  // Set by the daemon (see the file comment); empty / false when absent.
  std::string id;
  std::string activated_at;  // ISO 8601 UTC
  std::string finished_at;   // ISO 8601 UTC, when the calibration ended
  bool forced = false;

  std::string termination;  // CalibrationTermination's name ("converged", ...)
  bool usable = true;
  std::string error;
  std::string method;  // CalibrationMethod's name ("hybrid", ...)
  ImageSize image_size;
  BoardSpec board;
  std::optional<CharucoBoardSpec> charuco;  // the target, when it is a ChArUco board
  // With its model ("model"; a document without it is opencv5).
  CameraIntrinsics intrinsics;
  std::vector<std::string> free_parameters;  // packed order
  std::vector<std::string> requested_parameters;
  std::vector<FixedParameter> fixed_parameters;
  double rms_px = 0.0;
  double training_rms_px = 0.0;
  std::vector<int> training_views;
  double sse_px2 = 0.0;
  int num_corners = 0;
  std::vector<CalibrationDocumentView> views;
  CalibrationDocumentInitial initial;
  CalibrationDocumentOptimizer optimizer;
  // Sections written when computed or refused (ok / run, or an error); see the file comment.
  CalibrationUncertainty uncertainty;
  ValidationResult validation;
  double validation_wall_s = 0.0;
  // The document has a "validation" section (with its held-out RMS): it was run or refused.
  bool HasValidation() const { return validation.ok || !validation.error.empty(); }
  // The outlier rejection as written: `ok`, `view_used` and `corner_used` are not in the
  // document (read back as false and empty).
  OutlierResult outliers;
  double outliers_wall_s = 0.0;
  double coverage = 0.0;
  // "valid_region" (not written for opencv5); computed false when absent.
  ValidRegion valid_region;
  // "model_selection" (`--model auto`: core/model_selection.h); absent otherwise.
  std::optional<ModelSelection> model_selection;
  std::string verdict;
  std::vector<VerdictReason> verdict_reasons;
  // "quality_gate": `evaluated` and `checks`; `pass` is read as verdict == "pass".
  QualityVerdict quality_gate;
  std::optional<CalibrationDocumentVerification> verification;
  std::optional<CalibrationDocumentCapture> capture;

  // The free parameters as an optimizer mask.
  IntrinsicsMask FreeMask() const;
  // The intrinsics' covariance (free x free, packed order): the full matrix when the
  // document has it, otherwise the diagonal std^2 (correlations unknown). Empty without an
  // uncertainty (uncertainty.ok false).
  Eigen::MatrixXd CovarianceOrDiagonal() const;
  bool HasCovariance() const { return uncertainty.ok && uncertainty.covariance.size() > 0; }
};

// The document of a calibration result, field for field (no JSON in between).
CalibrationDocument DocumentFromResult(const CalibrationResult& result);

// The document's JSON (see the file comment).
void to_json(nlohmann::json& j, const CalibrationDocument& document);

// Parses a document. Returns false and sets *error (naming the field) when it is not a usable
// calibration document; *doc is then unspecified.
bool CalibrationDocumentFromJson(const nlohmann::json& j, CalibrationDocument* doc,
                                 std::string* error);
// As above from JSON text; a syntax error is reported with nlohmann's position.
bool ParseCalibrationDocument(const std::string& text, CalibrationDocument* doc,
                              std::string* error);
// Reads and parses the file at `path`; errors start with the path ("'/x/r.json': no such
// file", "'/x/r.json': intrinsics.fx: missing").
bool ReadCalibrationDocumentFile(const std::string& path, CalibrationDocument* doc,
                                 std::string* error);

}  // namespace calibd
