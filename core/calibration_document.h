// A calibration result read back from its JSON document ("schema": "calibd.calibration/1", as
// written by `calibd calibrate` and to_json(CalibrationResult)): the one way to load a result
// file, shared by `calibd verify`, `report` and `export`.
//
// What is read, and what must be there:
//  - required: "schema" (exactly "calibd.calibration/1"), "image_size" ([width, height] as
//    written, or {"width", "height"}), "board" ({cols, rows, square_mm}), "intrinsics"
//    ({fx, fy, cx, cy} required; skew, k1, k2, p1, p2, k3 default to 0), "free_parameters"
//    (names from CameraIntrinsics::kParamNames), "rms_px";
//  - optional: "usable" (a document saying false is rejected: it holds no calibration),
//    "id", "verdict", "method", "termination", "finished_at", "activated_at" (strings),
//    "num_corners", "sse_px2", "views" (per image: "image", "used", and for used views
//    "num_corners", "rms_px", "rvec", "tvec_mm"; otherwise "reason"), "verdict_reasons" (an
//    array), "validation" (an object), "uncertainty" (see CalibrationDocumentUncertainty).
//    Every field the daemon reads from a stored result is in this list, so a document this
//    parser accepts is one the daemon can use without further type checks.
// Every error names the field and what was wrong ("intrinsics.fx: missing",
// "image_size: expected [width, height] or {\"width\", \"height\"}"), quoting the offending
// value through JsonForMessage (never a whole document, never raw bytes). Fields this parser
// does not know are kept in `raw`, untouched. Nothing here throws: every malformed input,
// whatever its JSON types, is a false return with the error.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/board.h"
#include "core/camera_model.h"
#include "core/levenberg_marquardt.h"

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

// One entry of the document's "views".
struct CalibrationDocumentView {
  std::string image;
  bool used = false;
  std::string reason;  // why not used (used == false)
  int num_corners = 0;
  double rms_px = 0.0;
  Pose pose;  // cam_from_board, when used
};

// The document's "uncertainty" (core/uncertainty.h), when present and "ok".
struct CalibrationDocumentUncertainty {
  bool present = false;            // "uncertainty" exists with "ok": true
  std::vector<std::string> names;  // "estimated": the free parameters, packed order
  std::vector<double> std;         // their standard deviations (from "std", by name)
  // "covariance" (names x names) when the file has it (written since the covariance was
  // added to the JSON); has_covariance false means only `std` is known.
  bool has_covariance = false;
  Eigen::MatrixXd covariance;
  double residual_sigma_px = 0.0;  // corner noise per coordinate, px
  int degrees_of_freedom = 0;
  // "projection": the 1-sigma projection radius on a grid_rows x grid_cols grid over the
  // image (row-major), and its summary, px. Empty grid when the file has none.
  int grid_cols = 0, grid_rows = 0;
  std::vector<double> grid_std_px;
  double projection_std_mean_px = 0.0;
  double projection_std_max_px = 0.0;
  double projection_std_center_px = 0.0;

  // The covariance of the free parameters: the full matrix when the file has it, otherwise
  // the diagonal std^2 (correlations unknown). Empty when !present.
  Eigen::MatrixXd CovarianceOrDiagonal() const;
};

struct CalibrationDocument {
  std::string id;            // "id", empty when absent
  std::string verdict;       // "verdict", empty when absent
  std::string method;        // "method", empty when absent
  std::string termination;   // "termination", empty when absent
  std::string finished_at;   // "finished_at" (when the calibration ended), empty when absent
  std::string activated_at;  // "activated_at" (set by the daemon's state store), or empty
  ImageSize image_size;
  BoardSpec board;
  CameraIntrinsics intrinsics;
  std::vector<std::string> free_parameters;  // packed order
  double rms_px = 0.0;
  int num_corners = 0;  // 0 when absent
  double sse_px2 = 0.0;
  std::vector<CalibrationDocumentView> views;
  CalibrationDocumentUncertainty uncertainty;
  nlohmann::json raw;  // the whole document as read

  // The free parameters as an optimizer mask.
  IntrinsicsMask FreeMask() const;
};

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
