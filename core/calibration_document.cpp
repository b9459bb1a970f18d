#include "core/calibration_document.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "core/internal/charuco_names.h"

namespace calibd {
namespace {

using nlohmann::json;

// Thrown inside this file only, caught by CalibrationDocumentFromJson: lets the field readers
// stay one line each.
struct FieldError {
  std::string message;
};

[[noreturn]] void Fail(const std::string& field, const std::string& what) {
  throw FieldError{field + ": " + what};
}

std::string Join(const std::string& parent_path, const std::string& key) {
  return parent_path.empty() ? key : parent_path + "." + key;
}

std::string Index(const std::string& path, size_t i) {
  return path + "[" + std::to_string(i) + "]";
}

const json& Require(const json& parent, const std::string& parent_path, const char* key) {
  if (!parent.contains(key)) Fail(Join(parent_path, key), "missing");
  return parent[key];
}

double Number(const json& v, const std::string& field) {
  if (!v.is_number()) Fail(field, "expected a number, got " + JsonForMessage(v));
  const double d = v.get<double>();
  if (!std::isfinite(d)) Fail(field, "must be finite");
  return d;
}

// A figure about the run: a number, or null (a non-finite number as nlohmann writes it).
double Figure(const json& v, const std::string& field) {
  if (v.is_null()) return std::numeric_limits<double>::quiet_NaN();
  if (!v.is_number()) Fail(field, "expected a number or null, got " + JsonForMessage(v));
  return v.get<double>();
}

int Integer(const json& v, const std::string& field) {
  if (!v.is_number_integer()) Fail(field, "expected an integer, got " + JsonForMessage(v));
  // Compared, not std::abs()ed: abs(INT64_MIN) overflows.
  if (v.is_number_unsigned() ? v.get<uint64_t>() > 1000000000u
                             : v.get<int64_t>() > 1000000000 || v.get<int64_t>() < -1000000000) {
    Fail(field, JsonForMessage(v) + ": out of range");
  }
  return static_cast<int>(v.get<int64_t>());
}

int64_t Integer64(const json& v, const std::string& field) {
  if (!v.is_number_integer()) Fail(field, "expected an integer, got " + JsonForMessage(v));
  if (v.is_number_unsigned() &&
      v.get<uint64_t>() > static_cast<uint64_t>(std::numeric_limits<int64_t>::max())) {
    Fail(field, JsonForMessage(v) + ": out of range");
  }
  return v.get<int64_t>();
}

uint64_t Unsigned64(const json& v, const std::string& field) {
  if (!v.is_number_unsigned() && !(v.is_number_integer() && v.get<int64_t>() >= 0)) {
    Fail(field, "expected an integer >= 0, got " + JsonForMessage(v));
  }
  return v.get<uint64_t>();
}

bool Boolean(const json& v, const std::string& field) {
  if (!v.is_boolean()) Fail(field, "expected true or false");
  return v.get<bool>();
}

std::string String(const json& v, const std::string& field) {
  if (!v.is_string()) Fail(field, "expected a string, got " + JsonForMessage(v));
  return v.get<std::string>();
}

void RequireObject(const json& v, const std::string& field) {
  if (!v.is_object()) Fail(field, "expected an object, got " + JsonForMessage(v));
}

void RequireArray(const json& v, const std::string& field) {
  if (!v.is_array()) Fail(field, "expected an array, got " + JsonForMessage(v));
}

// Optional members of an object: untouched when absent, type-checked when present.
void Read(const json& o, const std::string& path, const char* key, std::string* out) {
  if (o.contains(key)) *out = String(o[key], Join(path, key));
}
void Read(const json& o, const std::string& path, const char* key, bool* out) {
  if (o.contains(key)) *out = Boolean(o[key], Join(path, key));
}
void Read(const json& o, const std::string& path, const char* key, int* out) {
  if (o.contains(key)) *out = Integer(o[key], Join(path, key));
}
void ReadNumber(const json& o, const std::string& path, const char* key, double* out) {
  if (o.contains(key)) *out = Number(o[key], Join(path, key));
}
void ReadFigure(const json& o, const std::string& path, const char* key, double* out) {
  if (o.contains(key)) *out = Figure(o[key], Join(path, key));
}

double RequireNumber(const json& parent, const std::string& path, const char* key) {
  return Number(Require(parent, path, key), Join(path, key));
}

std::vector<double> Numbers(const json& v, const std::string& field,
                            double (*element)(const json&, const std::string&)) {
  RequireArray(v, field);
  std::vector<double> out;
  out.reserve(v.size());
  for (size_t i = 0; i < v.size(); ++i) out.push_back(element(v[i], Index(field, i)));
  return out;
}

std::vector<std::string> Strings(const json& v, const std::string& field) {
  RequireArray(v, field);
  std::vector<std::string> out;
  for (size_t i = 0; i < v.size(); ++i) out.push_back(String(v[i], Index(field, i)));
  return out;
}

Eigen::Vector3d Vector3(const json& v, const std::string& field) {
  if (!v.is_array() || v.size() != 3) Fail(field, "expected an array of 3 numbers");
  return {Number(v[0], field + "[0]"), Number(v[1], field + "[1]"), Number(v[2], field + "[2]")};
}

int ParamIndex(const std::string& name) {
  for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
    if (name == CameraIntrinsics::kParamNames[i]) return i;
  }
  return -1;
}

std::vector<std::string> ParamNames(const json& v, const std::string& field) {
  if (!v.is_array()) Fail(field, "expected an array of parameter names");
  std::vector<std::string> names;
  int last = -1;
  for (size_t i = 0; i < v.size(); ++i) {
    const std::string item = Index(field, i);
    const std::string name = String(v[i], item);
    const int index = ParamIndex(name);
    if (index < 0) {
      Fail(item, "'" + EscapeForMessage(name) +
                     "' is not a parameter (fx fy skew cx cy k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4)");
    }
    if (index <= last) Fail(item, "'" + name + "' out of packed order or repeated");
    last = index;
    names.push_back(name);
  }
  return names;
}

ImageSize ReadImageSize(const json& v) {
  ImageSize size;
  if (v.is_array() && v.size() == 2) {
    size.width = Integer(v[0], "image_size[0]");
    size.height = Integer(v[1], "image_size[1]");
  } else if (v.is_object()) {
    size.width = Integer(Require(v, "image_size", "width"), "image_size.width");
    size.height = Integer(Require(v, "image_size", "height"), "image_size.height");
  } else {
    Fail("image_size",
         "expected [width, height] or {\"width\", \"height\"}, got " + JsonForMessage(v));
  }
  if (size.width <= 0 || size.height <= 0) {
    Fail("image_size",
         std::to_string(size.width) + "x" + std::to_string(size.height) + ": must be positive");
  }
  return size;
}

BoardSpec ReadChessboard(const json& v) {
  BoardSpec board;
  board.cols = Integer(Require(v, "board", "cols"), "board.cols");
  board.rows = Integer(Require(v, "board", "rows"), "board.rows");
  board.square_mm = RequireNumber(v, "board", "square_mm");
  if (const auto e = board.Validate(); !e.empty()) Fail("board", e.front());
  if (board.cols > kMaxBoardSideCorners || board.rows > kMaxBoardSideCorners) {
    Fail("board",
         std::to_string(board.cols) + "x" + std::to_string(board.rows) +
             " inner corners: each side must be <= " + std::to_string(kMaxBoardSideCorners));
  }
  return board;
}

// A ChArUco board's definition; its "cols" and "rows", when written, must be its corners'.
CharucoBoardSpec ReadCharucoBoard(const json& v) {
  CharucoBoardSpec c;
  c.squares_x = Integer(Require(v, "board", "squares_x"), "board.squares_x");
  c.squares_y = Integer(Require(v, "board", "squares_y"), "board.squares_y");
  c.square_mm = RequireNumber(v, "board", "square_mm");
  c.marker_mm = RequireNumber(v, "board", "marker_mm");
  c.dictionary = String(Require(v, "board", "dictionary"), "board.dictionary");
  Read(v, "board", "layout", &c.layout);
  // Checked here first: Validate() quotes the names as they are, and a document's are untrusted.
  if (std::string field, message; !internal::CharucoNamesAreKnown(c, &field, &message)) {
    Fail("board." + field, message);
  }
  if (const auto e = c.Validate(); !e.empty()) Fail("board", e.front());
  const BoardSpec equivalent = c.ChessboardEquivalent();
  if (v.contains("cols") && Integer(v["cols"], "board.cols") != equivalent.cols) {
    Fail("board.cols", JsonForMessage(v["cols"]) +
                           ": must be squares_x - 1 = " + std::to_string(equivalent.cols));
  }
  if (v.contains("rows") && Integer(v["rows"], "board.rows") != equivalent.rows) {
    Fail("board.rows", JsonForMessage(v["rows"]) +
                           ": must be squares_y - 1 = " + std::to_string(equivalent.rows));
  }
  return c;
}

// "board": a chessboard {cols, rows, square_mm} ("type" absent or "chessboard"), or a ChArUco
// board {type: "charuco", squares_x, squares_y, square_mm, marker_mm, dictionary, layout}.
BoardSpec ReadBoard(const json& v, std::optional<CharucoBoardSpec>* charuco) {
  RequireObject(v, "board");
  std::string type = "chessboard";
  Read(v, "board", "type", &type);
  if (type == "chessboard") {
    charuco->reset();
    return ReadChessboard(v);
  }
  if (type != "charuco") {
    Fail("board.type", "'" + EscapeForMessage(type) + "': must be \"chessboard\" or \"charuco\"");
  }
  *charuco = ReadCharucoBoard(v);
  return (*charuco)->ChessboardEquivalent();
}

json BoardJson(const BoardSpec& board, const std::optional<CharucoBoardSpec>& charuco) {
  if (!charuco) return board;
  json j = *charuco;
  j["type"] = "charuco";
  j["cols"] = board.cols;
  j["rows"] = board.rows;
  return j;
}

// A lens model's name at `field` ("model"): one of LensModel's, nothing else.
LensModel ReadLensModel(const json& v, const std::string& field) {
  const auto model = v.is_string() ? ParseLensModel(v.get<std::string>()) : std::nullopt;
  if (!model) {
    Fail(field, JsonForMessage(v) + ": must be one of " + internal::NameList(kLensModelNames));
  }
  return *model;
}

CameraIntrinsics ReadIntrinsics(const json& v) {
  RequireObject(v, "intrinsics");
  // Without "model", opencv5 (every document before there were others).
  const LensModel model =
      v.contains("model") ? ReadLensModel(v["model"], "intrinsics.model") : LensModel::kOpenCv5;
  std::array<double, CameraIntrinsics::kNumParams> p{};
  p[CameraIntrinsics::kFx] = RequireNumber(v, "intrinsics", "fx");
  p[CameraIntrinsics::kFy] = RequireNumber(v, "intrinsics", "fy");
  p[CameraIntrinsics::kCx] = RequireNumber(v, "intrinsics", "cx");
  p[CameraIntrinsics::kCy] = RequireNumber(v, "intrinsics", "cy");
  ReadNumber(v, "intrinsics", "skew", &p[CameraIntrinsics::kSkew]);
  for (int i = CameraIntrinsics::kK1; i < CameraIntrinsics::kNumParams; ++i) {
    const char* name = CameraIntrinsics::kParamNames[i];
    if (ModelHasParam(model, i)) {
      ReadNumber(v, "intrinsics", name, &p[i]);
    } else if (v.contains(name)) {
      Fail(std::string("intrinsics.") + name,
           std::string("not a coefficient of the ") + LensModelName(model) + " model");
    }
  }
  CameraIntrinsics k = CameraIntrinsics::FromArray(model, p.data());
  if (!(k.fx_px > 0)) Fail("intrinsics.fx", std::to_string(k.fx_px) + ": must be > 0");
  if (!(k.fy_px > 0)) Fail("intrinsics.fy", std::to_string(k.fy_px) + ": must be > 0");
  return k;
}

json CameraMatrixJson(const CameraIntrinsics& c) {
  return json::array({json::array({c.fx_px, c.skew_px, c.cx_px}),
                      json::array({0.0, c.fy_px, c.cy_px}), json::array({0.0, 0.0, 1.0})});
}

// "camera_matrix" [[fx, skew, cx], [0, fy, cy], [0, 0, 1]] and "distortion" [k1 k2 p1 p2 k3]
// of `parent`, each when present.
void ReadCameraMatrix(const json& parent, const std::string& path, CameraIntrinsics* k) {
  const LensModel model = k->model;
  if (parent.contains("camera_matrix")) {
    const std::string field = Join(path, "camera_matrix");
    const json& m = parent["camera_matrix"];
    if (!m.is_array() || m.size() != 3 || !m[0].is_array() || m[0].size() != 3 ||
        !m[1].is_array() || m[1].size() != 3 || !m[2].is_array() || m[2].size() != 3) {
      Fail(field, "expected 3 rows of 3 numbers");
    }
    for (size_t r = 0; r < 3; ++r) {
      for (size_t c = 0; c < 3; ++c) {
        Number(m[r][c], Index(Index(field, r), c));
      }
    }
    k->fx_px = m[0][0].get<double>();
    k->skew_px = m[0][1].get<double>();
    k->cx_px = m[0][2].get<double>();
    k->fy_px = m[1][1].get<double>();
    k->cy_px = m[1][2].get<double>();
  }
  if (parent.contains("distortion")) {
    const std::string field = Join(path, "distortion");
    const json& d = parent["distortion"];
    const size_t n = NumDistortionCoefficients(model);
    if (!d.is_array() || d.size() != n) {
      Fail(field, "expected " + std::to_string(n) + " numbers (the " + LensModelName(model) +
                      " model's coefficients in OpenCV's order)");
    }
    std::vector<double> coefficients;
    for (size_t i = 0; i < n; ++i) coefficients.push_back(Number(d[i], Index(field, i)));
    *k = CameraIntrinsics::FromOpenCv(model, k->CameraMatrix(), coefficients);
  }
}

std::vector<Eigen::Vector2d> ReadCorners(const json& c, const std::string& path) {
  if (!c.is_array()) Fail(path, "must be an array of [u, v]");
  std::vector<Eigen::Vector2d> corners;
  corners.reserve(c.size());
  for (const auto& p : c) {
    if (!p.is_array() || p.size() != 2 || !p[0].is_number() || !p[1].is_number() ||
        !std::isfinite(p[0].get<double>()) || !std::isfinite(p[1].get<double>())) {
      Fail(path, "every entry must be [u, v], finite numbers, got " + JsonForMessage(p));
    }
    corners.emplace_back(p[0].get<double>(), p[1].get<double>());
  }
  return corners;
}

// A view's "corner_ids": one per corner of "corners_px", each a corner of the board, none twice.
std::vector<int> ReadCornerIds(const json& c, const std::string& path, size_t num_corners_px,
                               const BoardSpec& board) {
  RequireArray(c, path);
  if (c.size() != num_corners_px) {
    Fail(path, std::to_string(c.size()) + " ids for " + std::to_string(num_corners_px) +
                   " corners_px: must be one per corner");
  }
  std::vector<bool> seen(board.NumCorners(), false);
  std::vector<int> ids;
  ids.reserve(c.size());
  for (size_t i = 0; i < c.size(); ++i) {
    const std::string item = Index(path, i);
    const int id = Integer(c[i], item);
    if (id < 0 || id >= board.NumCorners()) {
      Fail(item, std::to_string(id) + ": must be in [0, " + std::to_string(board.NumCorners()) +
                     ") (the board's corners)");
    }
    if (seen[id]) Fail(item, std::to_string(id) + ": a duplicate (every corner at most once)");
    seen[id] = true;
    ids.push_back(id);
  }
  return ids;
}

std::vector<CalibrationDocumentView> ReadViews(const json& v, const BoardSpec& board,
                                               bool coded_target) {
  if (!v.is_array()) Fail("views", "expected an array");
  std::vector<CalibrationDocumentView> views;
  for (size_t i = 0; i < v.size(); ++i) {
    const std::string path = Index("views", i);
    const json& e = v[i];
    RequireObject(e, path);
    CalibrationDocumentView view;
    view.name = String(Require(e, path, "image"), path + ".image");
    view.used = Boolean(Require(e, path, "used"), path + ".used");
    Read(e, path, "reason", &view.reason);
    // An unused entry without figures is an image without a board.
    view.fitted = view.used || e.contains("num_corners");
    if (view.fitted) {
      view.num_points = Integer(Require(e, path, "num_corners"), path + ".num_corners");
      view.rms_px = RequireNumber(e, path, "rms_px");
      view.pose.rvec = Vector3(Require(e, path, "rvec"), path + ".rvec");
      view.pose.tvec_mm = Vector3(Require(e, path, "tvec_mm"), path + ".tvec_mm");
    }
    Read(e, path, "num_corners_rejected", &view.num_corners_rejected);
    if (e.contains("corners_px"))
      view.corners_px = ReadCorners(e["corners_px"], path + ".corners_px");
    if (e.contains("corner_ids")) {
      if (!e.contains("corners_px")) Fail(path + ".corner_ids", "given without corners_px");
      view.corner_ids =
          ReadCornerIds(e["corner_ids"], path + ".corner_ids", view.corners_px.size(), board);
    } else if (coded_target && !view.corners_px.empty()) {
      Fail(path + ".corner_ids", "missing: a ChArUco view's corners_px need their ids");
    }
    if (e.contains("frame")) {
      CalibrationDocumentViewCapture c;
      c.frame = Unsigned64(e["frame"], path + ".frame");
      ReadFigure(e, path, "timestamp_s", &c.timestamp_s);
      ReadFigure(e, path, "sharpness_per_px", &c.sharpness_per_px);
      Read(e, path, "num_frames_averaged", &c.num_frames_averaged);
      view.capture = c;
    }
    views.push_back(std::move(view));
  }
  return views;
}

CalibrationDocumentCapture ReadCapture(const json& v) {
  const std::string path = "capture";
  RequireObject(v, path);
  CalibrationDocumentCapture c;
  Read(v, path, "frames_seen", &c.frames_seen);
  Read(v, path, "kept", &c.kept);
  if (v.contains("rejected")) {
    const json& r = v["rejected"];
    RequireObject(r, "capture.rejected");
    for (const auto& item : r.items()) {
      c.rejected[item.key()] =
          Integer(item.value(), "capture.rejected." + EscapeForMessage(item.key()));
    }
  }
  ReadFigure(v, path, "coverage", &c.coverage);
  ReadFigure(v, path, "border_coverage", &c.border_coverage);
  Read(v, path, "ready", &c.ready);
  if (v.contains("missing")) c.missing = Strings(v["missing"], "capture.missing");
  if (v.contains("next_pose")) {
    const json& p = v["next_pose"];
    const std::string pp = "capture.next_pose";
    RequireObject(p, pp);
    auto& n = c.next_pose;
    Read(p, pp, "valid", &n.valid);
    ReadFigure(p, pp, "center_u_px", &n.center_u_px);
    ReadFigure(p, pp, "center_v_px", &n.center_v_px);
    ReadFigure(p, pp, "size", &n.size);
    ReadFigure(p, pp, "tilt_x_deg", &n.tilt_x_deg);
    ReadFigure(p, pp, "tilt_y_deg", &n.tilt_y_deg);
    Read(p, pp, "text", &n.text);
  }
  ReadFigure(v, path, "fps", &c.fps);
  return c;
}

std::vector<FixedParameter> ReadFixedParameters(const json& v) {
  RequireArray(v, "fixed_parameters");
  std::vector<FixedParameter> out;
  for (size_t i = 0; i < v.size(); ++i) {
    const std::string path = Index("fixed_parameters", i);
    RequireObject(v[i], path);
    FixedParameter f;
    f.name = String(Require(v[i], path, "name"), path + ".name");
    if (ParamIndex(f.name) < 0) {
      Fail(path + ".name", "'" + EscapeForMessage(f.name) + "' is not a parameter");
    }
    ReadNumber(v[i], path, "value", &f.value);
    ReadFigure(v[i], path, "estimate", &f.estimate);
    ReadFigure(v[i], path, "std", &f.std);
    Read(v[i], path, "reason", &f.reason);
    out.push_back(std::move(f));
  }
  return out;
}

CalibrationDocumentInitial ReadInitial(const json& v, LensModel model) {
  RequireObject(v, "initial");
  CalibrationDocumentInitial initial;
  initial.intrinsics.model = model;
  ReadCameraMatrix(v, "initial", &initial.intrinsics);
  ReadFigure(v, "initial", "rms_px", &initial.rms_px);
  ReadFigure(v, "initial", "sse_px2", &initial.sse_px2);
  return initial;
}

CalibrationDocumentOptimizer ReadOptimizer(const json& v, LensModel model) {
  const std::string path = "optimizer";
  RequireObject(v, path);
  CalibrationDocumentOptimizer o;
  Read(v, path, "name", &o.name);
  Read(v, path, "particles", &o.particles);
  Read(v, path, "iterations", &o.iterations);
  if (v.contains("seed")) o.seed = Unsigned64(v["seed"], "optimizer.seed");
  if (v.contains("evaluations"))
    o.num_evaluations = Integer64(v["evaluations"], "optimizer.evaluations");
  Read(v, path, "threads", &o.num_threads);
  if (v.contains("history")) {
    const json& h = v["history"];
    RequireArray(h, "optimizer.history");
    for (size_t i = 0; i < h.size(); ++i) {
      const std::string item = Index("optimizer.history", i);
      RequireObject(h[i], item);
      HistoryEntry e;
      Read(h[i], item, "phase", &e.phase);
      Read(h[i], item, "iteration", &e.iteration);
      ReadFigure(h[i], item, "fitness", &e.fitness_px2);
      if (h[i].contains("params")) {
        const json& p = h[i]["params"];
        // The model's leading packed parameters (10 for opencv5).
        const size_t n = NumPackedParams(model);
        if (!p.is_array() || p.size() != n) {
          Fail(item + ".params", "expected " + std::to_string(n) + " numbers");
        }
        for (size_t k = 0; k < n; ++k) e.params[k] = Figure(p[k], Index(item + ".params", k));
      }
      if (h[i].contains("evaluations")) {
        e.num_evaluations = Integer64(h[i]["evaluations"], item + ".evaluations");
      }
      o.history.push_back(std::move(e));
    }
  }
  Read(v, path, "qpso_report", &o.qpso_report);
  Read(v, path, "lm_report", &o.lm_report);
  ReadFigure(v, path, "wall_s", &o.wall_s);
  ReadFigure(v, path, "zhang_wall_s", &o.zhang_wall_s);
  ReadFigure(v, path, "qpso_wall_s", &o.qpso_wall_s);
  ReadFigure(v, path, "lm_wall_s", &o.lm_wall_s);
  return o;
}

CalibrationUncertainty ReadUncertainty(const json& v,
                                       const std::vector<std::string>& free_parameters) {
  const std::string path = "uncertainty";
  RequireObject(v, path);
  CalibrationUncertainty u;
  u.ok = Boolean(Require(v, path, "ok"), "uncertainty.ok");
  Read(v, path, "error", &u.error);
  // Not estimated (the file says why in "error"): what it holds is read, nothing required.
  if (u.ok || v.contains("estimated")) {
    u.names = ParamNames(Require(v, path, "estimated"), "uncertainty.estimated");
  }
  if (u.ok && u.names != free_parameters) {
    Fail("uncertainty.estimated", "does not match free_parameters");
  }
  if (u.ok || v.contains("std")) {
    const json& std_by_name = Require(v, path, "std");
    RequireObject(std_by_name, "uncertainty.std");
    for (const auto& name : u.names) {
      double s = 0.0;
      if (u.ok || std_by_name.contains(name)) {
        s = RequireNumber(std_by_name, "uncertainty.std", name.c_str());
      }
      if (!(s >= 0)) Fail("uncertainty.std." + name, "must be >= 0");
      u.std.push_back(s);
    }
  }
  if (u.ok) {
    u.residual_sigma_px = RequireNumber(v, path, "residual_sigma_px");
    u.degrees_of_freedom =
        Integer(Require(v, path, "degrees_of_freedom"), "uncertainty.degrees_of_freedom");
  } else {
    ReadNumber(v, path, "residual_sigma_px", &u.residual_sigma_px);
    Read(v, path, "degrees_of_freedom", &u.degrees_of_freedom);
  }
  if (!(u.residual_sigma_px >= 0)) Fail("uncertainty.residual_sigma_px", "must be >= 0");
  if (v.contains("covariance")) {
    const json& c = v["covariance"];
    const size_t n = u.names.size();
    if (!c.is_array() || c.size() != n) {
      Fail("uncertainty.covariance",
           "expected " + std::to_string(n) + " rows (one per estimated parameter)");
    }
    u.covariance.resize(n, n);
    for (size_t r = 0; r < n; ++r) {
      const std::string row = Index("uncertainty.covariance", r);
      if (!c[r].is_array() || c[r].size() != n) {
        Fail(row, "expected " + std::to_string(n) + " numbers");
      }
      for (size_t k = 0; k < n; ++k) u.covariance(r, k) = Number(c[r][k], Index(row, k));
    }
    if (!u.covariance.isApprox(u.covariance.transpose(), 1e-9)) {
      Fail("uncertainty.covariance", "not symmetric");
    }
    for (size_t r = 0; r < n; ++r) {
      if (!(u.covariance(r, r) >= 0)) {
        Fail(Index(Index("uncertainty.covariance", r), r), "a variance must be >= 0");
      }
    }
  }
  if (v.contains("projection")) {
    const json& p = v["projection"];
    const std::string pp = "uncertainty.projection";
    RequireObject(p, pp);
    ReadNumber(p, pp, "std_mean_px", &u.projection_std_mean_px);
    ReadNumber(p, pp, "std_max_px", &u.projection_std_max_px);
    ReadNumber(p, pp, "std_center_px", &u.projection_std_center_px);
    ReadNumber(p, pp, "std_corner_px", &u.projection_std_corner_px);
    ReadNumber(p, pp, "aligned_std_mean_px", &u.projection_std_aligned_mean_px);
    ReadNumber(p, pp, "aligned_std_max_px", &u.projection_std_aligned_max_px);
    ReadNumber(p, pp, "aligned_std_corner_px", &u.projection_std_aligned_corner_px);
    if (p.contains("aligned_grid_std_px")) {
      u.projection_std_aligned_px =
          Numbers(p["aligned_grid_std_px"], pp + ".aligned_grid_std_px", Number);
    }
    if (p.contains("grid_std_px")) {
      u.grid_cols = Integer(Require(p, pp, "grid_cols"), pp + ".grid_cols");
      u.grid_rows = Integer(Require(p, pp, "grid_rows"), pp + ".grid_rows");
      const json& g = p["grid_std_px"];
      if (u.grid_cols < 0 || u.grid_rows < 0 || !g.is_array() ||
          g.size() != static_cast<size_t>(u.grid_cols) * u.grid_rows) {
        Fail(pp + ".grid_std_px",
             "expected grid_rows x grid_cols = " + std::to_string(u.grid_rows) + " x " +
                 std::to_string(u.grid_cols) + " numbers");
      }
      u.projection_std_px = Numbers(g, pp + ".grid_std_px", Number);
    } else {
      Read(p, pp, "grid_cols", &u.grid_cols);
      Read(p, pp, "grid_rows", &u.grid_rows);
    }
  }
  return u;
}

ValidationResult ReadValidation(const json& v, double* wall_s) {
  const std::string path = "validation";
  RequireObject(v, path);
  ValidationResult r;
  Read(v, path, "ok", &r.ok);
  Read(v, path, "error", &r.error);
  ReadFigure(v, path, "training_rms_px", &r.training_rms_px);
  ReadFigure(v, path, "held_out_rms_px", &r.held_out_rms_px);
  if (v.contains("leave_one_view_out")) {
    const json& lv = v["leave_one_view_out"];
    RequireArray(lv, "validation.leave_one_view_out");
    for (size_t i = 0; i < lv.size(); ++i) {
      const std::string item = Index("validation.leave_one_view_out", i);
      RequireObject(lv[i], item);
      HeldOutView h;
      h.name = String(Require(lv[i], item, "image"), item + ".image");
      Read(lv[i], item, "num_corners", &h.num_points);
      ReadFigure(lv[i], item, "held_out_rms_px", &h.rms_px);
      r.views.push_back(std::move(h));
    }
  }
  if (v.contains("split_half")) {
    const json& s = v["split_half"];
    const std::string sp = "validation.split_half";
    RequireObject(s, sp);
    r.split_half_run = true;
    ReadFigure(s, sp, "difference_px", &r.split_half_difference_px);
    ReadFigure(s, sp, "predicted_px", &r.split_half_predicted_px);
    ReadFigure(s, sp, "ratio", &r.split_half_ratio);
  }
  ReadFigure(v, path, "wall_s", wall_s);
  return r;
}

OutlierResult ReadOutliers(const json& v, double* wall_s) {
  const std::string path = "outliers";
  RequireObject(v, path);
  OutlierResult r;
  Read(v, path, "run", &r.run);
  Read(v, path, "error", &r.error);
  Read(v, path, "rounds", &r.rounds);
  ReadFigure(v, path, "sigma_px", &r.sigma_px);
  ReadFigure(v, path, "threshold_px", &r.threshold_px);
  ReadFigure(v, path, "rms_before_px", &r.rms_before_px);
  ReadFigure(v, path, "rms_after_px", &r.rms_after_px);
  Read(v, path, "num_corners_total", &r.num_corners_total);
  Read(v, path, "num_corners_considered", &r.num_corners_considered);
  if (v.contains("corners")) {
    const json& c = v["corners"];
    RequireArray(c, "outliers.corners");
    for (size_t i = 0; i < c.size(); ++i) {
      const std::string item = Index("outliers.corners", i);
      RequireObject(c[i], item);
      RejectedCorner rc;
      Read(c[i], item, "image", &rc.image);
      Read(c[i], item, "view", &rc.view);
      Read(c[i], item, "corner", &rc.corner);
      rc.corner_id = rc.corner;  // a document before corner ids: canonical order
      Read(c[i], item, "corner_id", &rc.corner_id);
      ReadFigure(c[i], item, "residual_px", &rc.residual_px);
      Read(c[i], item, "reason", &rc.reason);
      r.corners.push_back(std::move(rc));
    }
  }
  if (v.contains("views")) {
    const json& views = v["views"];
    RequireArray(views, "outliers.views");
    for (size_t i = 0; i < views.size(); ++i) {
      const std::string item = Index("outliers.views", i);
      RequireObject(views[i], item);
      RejectedView rv;
      Read(views[i], item, "image", &rv.image);
      Read(views[i], item, "view", &rv.view);
      ReadFigure(views[i], item, "held_out_rms_px", &rv.held_out_rms_px);
      ReadFigure(views[i], item, "median_held_out_rms_px", &rv.median_held_out_rms_px);
      ReadFigure(views[i], item, "rejected_corner_fraction", &rv.rejected_corner_fraction);
      Read(views[i], item, "reason", &rv.reason);
      r.views.push_back(std::move(rv));
    }
  }
  if (v.contains("warnings")) r.warnings = Strings(v["warnings"], "outliers.warnings");
  ReadFigure(v, path, "wall_s", wall_s);
  return r;
}

GateCheck ReadCheck(const json& v, const std::string& path) {
  GateCheck c;
  c.message = String(v["message"], path + ".message");
  Read(v, path, "figure", &c.figure);
  ReadFigure(v, path, "value", &c.value);
  ReadFigure(v, path, "limit", &c.limit);
  Read(v, path, "rule", &c.rule);
  Read(v, path, "passed", &c.passed);
  return c;
}

// A verdict's reasons: strings, or checks with a "message" string.
std::vector<VerdictReason> ReadReasons(const json& v, const std::string& path) {
  if (!v.is_array()) Fail(path, "expected an array, got " + JsonForMessage(v));
  std::vector<VerdictReason> reasons;
  for (size_t i = 0; i < v.size(); ++i) {
    const std::string item = Index(path, i);
    VerdictReason r;
    if (v[i].is_string()) {
      r.text = v[i].get<std::string>();
    } else if (v[i].is_object() && v[i].contains("message") && v[i]["message"].is_string()) {
      r.check = ReadCheck(v[i], item);
    } else {
      Fail(item,
           "must be a string or a check with a \"message\" string, got " + VerdictReasonText(v[i]));
    }
    reasons.push_back(std::move(r));
  }
  return reasons;
}

QualityVerdict ReadQualityGate(const json& v) {
  const std::string path = "quality_gate";
  RequireObject(v, path);
  QualityVerdict q;
  Read(v, path, "evaluated", &q.evaluated);
  if (v.contains("checks")) {
    const json& c = v["checks"];
    RequireArray(c, "quality_gate.checks");
    for (size_t i = 0; i < c.size(); ++i) {
      const std::string item = Index("quality_gate.checks", i);
      if (!c[i].is_object() || !c[i].contains("message") || !c[i]["message"].is_string()) {
        Fail(item, "expected a check with a \"message\" string, got " + JsonForMessage(c[i]));
      }
      q.checks.push_back(ReadCheck(c[i], item));
    }
  }
  return q;
}

json ReasonsJson(const std::vector<VerdictReason>& reasons) {
  json out = json::array();
  for (const auto& r : reasons) out.push_back(r.check ? json(*r.check) : json(r.text));
  return out;
}

}  // namespace

std::string EscapeForMessage(std::string_view bytes, size_t max_bytes) {
  static constexpr char kHex[] = "0123456789abcdef";
  std::string out;
  const size_t n = std::min(bytes.size(), max_bytes);
  out.reserve(n + 16);
  for (size_t i = 0; i < n; ++i) {
    const unsigned char c = static_cast<unsigned char>(bytes[i]);
    if (c >= 0x20 && c < 0x7f && c != '\\') {
      out.push_back(static_cast<char>(c));
    } else {
      out += "\\x";
      out.push_back(kHex[c >> 4]);
      out.push_back(kHex[c & 15]);
    }
  }
  if (bytes.size() > max_bytes) out += "... (" + std::to_string(bytes.size()) + " bytes)";
  return out;
}

std::string JsonForMessage(const json& value) {
  constexpr size_t kMaxBytes = 64;
  if (value.is_array()) return "an array of " + std::to_string(value.size());
  if (value.is_object()) return "an object of " + std::to_string(value.size()) + " keys";
  if (!value.is_string()) return value.dump();
  // Cut before dumping, so a huge string is never copied whole; a cut through a UTF-8
  // sequence is replaced, not thrown (error_handler_t::replace).
  const std::string& text = value.get_ref<const std::string&>();
  const json cut = text.size() > kMaxBytes ? json(text.substr(0, kMaxBytes)) : value;
  std::string out = cut.dump(-1, ' ', /*ensure_ascii=*/true, json::error_handler_t::replace);
  if (text.size() > kMaxBytes) out += "... (" + std::to_string(text.size()) + " bytes)";
  return out;
}

std::string JsonParseErrorForMessage(std::string_view what) {
  // nlohmann ends a syntax error with "; last read: '<the token so far>'", which is the
  // file's own bytes (a whole unterminated string, say).
  constexpr std::string_view kLastRead = "; last read: '";
  const size_t at = what.find(kLastRead);
  if (at == std::string_view::npos) return EscapeForMessage(what, 300);
  std::string_view token = what.substr(at + kLastRead.size());
  if (!token.empty() && token.back() == '\'') token.remove_suffix(1);
  return EscapeForMessage(what.substr(0, at), 300) + std::string(kLastRead) +
         EscapeForMessage(token) + "'";
}

IntrinsicsMask CalibrationDocument::FreeMask() const {
  IntrinsicsMask mask = IntrinsicsMask::None();
  for (const auto& name : free_parameters) {
    const int index = ParamIndex(name);
    if (index >= 0) mask.free[index] = true;
  }
  return mask;
}

Eigen::MatrixXd CalibrationDocument::CovarianceOrDiagonal() const {
  if (!uncertainty.ok) return Eigen::MatrixXd();
  if (uncertainty.covariance.size() > 0) return uncertainty.covariance;
  const std::vector<double>& std = uncertainty.std;
  Eigen::VectorXd var(std.size());
  for (size_t i = 0; i < std.size(); ++i) var(i) = std[i] * std[i];
  return var.asDiagonal();
}

CalibrationDocument DocumentFromResult(const CalibrationResult& r) {
  CalibrationDocument d;
  d.termination = json(r.termination).get<std::string>();
  d.usable = r.usable;
  d.error = r.error;
  d.method = CalibrationMethodName(r.method);
  d.image_size = r.image_size;
  d.board = r.board;
  d.charuco = r.charuco;
  d.intrinsics = r.intrinsics;
  d.free_parameters = r.free_parameters;
  d.requested_parameters = r.requested_parameters;
  d.fixed_parameters = r.fixed_parameters;
  d.rms_px = r.rms_px;
  d.training_rms_px = r.training_rms_px;
  d.training_views = r.training_views;
  d.sse_px2 = r.sse_px2;
  d.num_corners = r.num_points;
  for (const ViewResult& v : r.views) {
    CalibrationDocumentView view;
    static_cast<ViewResult&>(view) = v;
    d.views.push_back(std::move(view));
  }
  d.initial = {r.initial_intrinsics, r.initial_rms_px, r.initial_sse_px2};
  CalibrationDocumentOptimizer& o = d.optimizer;
  o.name = r.method == CalibrationMethod::kLm ? "lm" : "qpso";
  o.particles = r.particles;
  o.iterations = r.iterations;
  o.seed = r.seed;
  o.num_evaluations = r.num_evaluations;
  o.num_threads = r.num_threads;
  o.history = r.history;
  o.qpso_report = r.qpso_report;
  o.lm_report = r.lm_report;
  o.wall_s = r.total_wall_s;
  o.zhang_wall_s = r.zhang_wall_s;
  o.qpso_wall_s = r.qpso_wall_s;
  o.lm_wall_s = r.lm_wall_s;
  d.uncertainty = r.uncertainty;
  d.validation = r.validation;
  d.validation_wall_s = r.validation_wall_s;
  d.outliers = r.outliers;
  d.outliers_wall_s = r.outliers_wall_s;
  d.coverage = r.coverage;
  d.valid_region = r.valid_region;
  d.model_selection = r.model_selection;
  d.verdict = r.verdict.Name();
  for (GateCheck& c : r.verdict.Reasons()) d.verdict_reasons.push_back({std::move(c), ""});
  d.quality_gate = r.verdict;
  return d;
}

void to_json(json& j, const CalibrationDocument& d) {
  json views = json::array();
  for (const auto& v : d.views) {
    if (!v.fitted) {
      views.push_back({{"image", v.name}, {"used", v.used}, {"reason", v.reason}});
      continue;
    }
    views.push_back({{"image", v.name},
                     {"used", v.used},
                     {"num_corners", v.num_points},
                     {"num_corners_rejected", v.num_corners_rejected},
                     {"rms_px", v.rms_px},
                     {"rvec", {v.pose.rvec.x(), v.pose.rvec.y(), v.pose.rvec.z()}},
                     {"tvec_mm", {v.pose.tvec_mm.x(), v.pose.tvec_mm.y(), v.pose.tvec_mm.z()}}});
    json& e = views.back();
    if (!v.used || !v.reason.empty() || v.capture) e["reason"] = v.reason;
    if (!v.corners_px.empty()) {
      json corners = json::array();
      for (const auto& c : v.corners_px) corners.push_back({c.x(), c.y()});
      e["corners_px"] = std::move(corners);
      if (!v.corner_ids.empty()) e["corner_ids"] = v.corner_ids;
    }
    if (v.capture) {
      e["frame"] = v.capture->frame;
      e["timestamp_s"] = v.capture->timestamp_s;
      e["sharpness_per_px"] = v.capture->sharpness_per_px;
      e["num_frames_averaged"] = v.capture->num_frames_averaged;
    }
  }
  const CalibrationDocumentOptimizer& o = d.optimizer;
  const CameraIntrinsics& k = d.intrinsics;
  // Packed vectors are written to the model's length (opencv5: its ten, as always).
  const size_t num_packed = NumPackedParams(k.model);
  json param_names = json::array();
  for (size_t i = 0; i < num_packed; ++i) param_names.push_back(CameraIntrinsics::kParamNames[i]);
  json history = json::array();
  for (const auto& h : o.history) {
    history.push_back(
        {{"phase", h.phase},
         {"iteration", h.iteration},
         {"fitness", h.fitness_px2},
         {"params", std::vector<double>(h.params.begin(), h.params.begin() + num_packed)},
         {"evaluations", h.num_evaluations}});
  }
  j = json{{"schema", kCalibrationSchema},
           {"termination", d.termination},
           {"usable", d.usable},
           {"image_size", {d.image_size.width, d.image_size.height}},
           {"board", BoardJson(d.board, d.charuco)},
           {"camera_matrix", CameraMatrixJson(k)},
           {"distortion", k.Distortion()},
           {"intrinsics", k},
           {"free_parameters", d.free_parameters},
           {"requested_parameters", d.requested_parameters},
           {"fixed_parameters", d.fixed_parameters},
           {"rms_px", d.rms_px},
           {"training_rms_px", d.training_rms_px},
           {"training_views", d.training_views},
           {"sse_px2", d.sse_px2},
           {"num_corners", d.num_corners},
           {"method", d.method},
           {"views", views},
           {"initial",
            {{"camera_matrix", CameraMatrixJson(d.initial.intrinsics)},
             {"distortion", d.initial.intrinsics.Distortion()},
             {"rms_px", d.initial.rms_px},
             {"sse_px2", d.initial.sse_px2}}},
           {"optimizer",
            {{"name", o.name},
             {"particles", o.particles},
             {"iterations", o.iterations},
             {"seed", o.seed},
             {"evaluations", o.num_evaluations},
             {"threads", o.num_threads},
             {"param_names", param_names},
             {"history", history},
             {"qpso_report", o.qpso_report},
             {"lm_report", o.lm_report},
             {"wall_s", o.wall_s},
             {"zhang_wall_s", o.zhang_wall_s},
             {"qpso_wall_s", o.qpso_wall_s},
             {"lm_wall_s", o.lm_wall_s}}}};
  const CalibrationUncertainty& u = d.uncertainty;
  if (u.ok || !u.error.empty()) j["uncertainty"] = u;
  if (d.HasValidation()) {
    j["validation"] = d.validation;
    j["validation"]["wall_s"] = d.validation_wall_s;
  }
  if (d.outliers.run || !d.outliers.error.empty()) {
    j["outliers"] = d.outliers;
    j["outliers"]["wall_s"] = d.outliers_wall_s;
    // A chessboard's corner is its canonical index, "corner": written as it always was.
    if (!d.charuco && j["outliers"].contains("corners")) {
      for (json& c : j["outliers"]["corners"]) c.erase("corner_id");
    }
  }
  j["coverage"] = d.coverage;
  if (k.model != LensModel::kOpenCv5) {
    j["model"] = LensModelName(k.model);
    j["valid_region"] = d.valid_region;
  }
  if (d.model_selection) j["model_selection"] = *d.model_selection;
  j["verdict"] = d.verdict;
  j["verdict_reasons"] = ReasonsJson(d.verdict_reasons);
  j["quality_gate"] = {{"evaluated", d.quality_gate.evaluated}, {"checks", d.quality_gate.checks}};
  if (!d.error.empty()) j["error"] = d.error;
  if (d.verification) {
    j["verification"] = {{"verdict", d.verification->verdict},
                         {"reasons", ReasonsJson(d.verification->reasons)}};
  }
  if (d.capture) {
    const CalibrationDocumentCapture& c = *d.capture;
    const auto& n = c.next_pose;
    j["capture"] = {{"frames_seen", c.frames_seen},
                    {"kept", c.kept},
                    {"rejected", c.rejected},
                    {"coverage", c.coverage},
                    {"border_coverage", c.border_coverage},
                    {"ready", c.ready},
                    {"missing", c.missing},
                    {"next_pose",
                     {{"valid", n.valid},
                      {"center_u_px", n.center_u_px},
                      {"center_v_px", n.center_v_px},
                      {"size", n.size},
                      {"tilt_x_deg", n.tilt_x_deg},
                      {"tilt_y_deg", n.tilt_y_deg},
                      {"text", n.text}}},
                    {"fps", c.fps}};
  }
  if (!d.finished_at.empty()) j["finished_at"] = d.finished_at;
  if (!d.id.empty()) j["id"] = d.id;
  if (!d.activated_at.empty()) j["activated_at"] = d.activated_at;
  if (d.forced) j["forced"] = true;
}

// The one writer of a result (declared in core/calibration.h).
void to_json(json& j, const CalibrationResult& result) { j = DocumentFromResult(result); }

bool CalibrationDocumentFromJson(const json& j, CalibrationDocument* doc, std::string* error) {
  try {
    if (!j.is_object()) Fail("document", "expected a JSON object");
    const json& schema = Require(j, "", "schema");
    if (!schema.is_string() || schema.get<std::string>() != kCalibrationSchema) {
      Fail("schema", std::string("must be \"") + kCalibrationSchema + "\", got " +
                         JsonForMessage(schema) + " (not a calibd calibration result)");
    }
    CalibrationDocument d;
    Read(j, "", "usable", &d.usable);
    if (!d.usable) {
      Fail("usable", "false: the calibration failed" +
                         (j.contains("error") && j["error"].is_string()
                              ? " (" + EscapeForMessage(j["error"].get<std::string>(), 200) + ")"
                              : std::string()));
    }
    Read(j, "", "id", &d.id);
    Read(j, "", "verdict", &d.verdict);
    Read(j, "", "method", &d.method);
    Read(j, "", "termination", &d.termination);
    Read(j, "", "finished_at", &d.finished_at);
    Read(j, "", "activated_at", &d.activated_at);
    Read(j, "", "forced", &d.forced);
    Read(j, "", "error", &d.error);
    d.image_size = ReadImageSize(Require(j, "", "image_size"));
    d.board = ReadBoard(Require(j, "", "board"), &d.charuco);
    d.intrinsics = ReadIntrinsics(Require(j, "", "intrinsics"));
    if (j.contains("model") && ReadLensModel(j["model"], "model") != d.intrinsics.model) {
      Fail("model", JsonForMessage(j["model"]) + ": differs from intrinsics.model (" +
                        LensModelName(d.intrinsics.model) + ")");
    }
    d.free_parameters = ParamNames(Require(j, "", "free_parameters"), "free_parameters");
    for (size_t i = 0; i < d.free_parameters.size(); ++i) {
      if (!ModelHasParam(d.intrinsics.model, ParamIndex(d.free_parameters[i]))) {
        Fail(Index("free_parameters", i), "'" + d.free_parameters[i] +
                                              "' is not a parameter of the " +
                                              LensModelName(d.intrinsics.model) + " model");
      }
    }
    if (d.free_parameters.empty()) Fail("free_parameters", "empty: nothing was estimated");
    d.rms_px = RequireNumber(j, "", "rms_px");
    if (!(d.rms_px >= 0)) Fail("rms_px", "must be >= 0");
    Read(j, "", "num_corners", &d.num_corners);
    ReadNumber(j, "", "sse_px2", &d.sse_px2);
    if (j.contains("views")) d.views = ReadViews(j["views"], d.board, d.charuco.has_value());
    if (j.contains("verdict_reasons")) {
      d.verdict_reasons = ReadReasons(j["verdict_reasons"], "verdict_reasons");
    } else if (j.contains("reasons")) {
      d.verdict_reasons = ReadReasons(j["reasons"], "reasons");  // the older spelling
    }
    if (j.contains("validation"))
      d.validation = ReadValidation(j["validation"], &d.validation_wall_s);
    if (j.contains("uncertainty")) {
      d.uncertainty = ReadUncertainty(j["uncertainty"], d.free_parameters);
    }
    if (j.contains("requested_parameters")) {
      d.requested_parameters = ParamNames(j["requested_parameters"], "requested_parameters");
    }
    if (j.contains("fixed_parameters"))
      d.fixed_parameters = ReadFixedParameters(j["fixed_parameters"]);
    ReadFigure(j, "", "training_rms_px", &d.training_rms_px);
    if (j.contains("training_views")) {
      const json& t = j["training_views"];
      RequireArray(t, "training_views");
      for (size_t i = 0; i < t.size(); ++i)
        d.training_views.push_back(Integer(t[i], Index("training_views", i)));
    }
    if (j.contains("initial")) d.initial = ReadInitial(j["initial"], d.intrinsics.model);
    if (j.contains("optimizer")) d.optimizer = ReadOptimizer(j["optimizer"], d.intrinsics.model);
    if (j.contains("valid_region")) {
      try {
        d.valid_region = j["valid_region"].get<ValidRegion>();
      } catch (const json::exception& e) {
        Fail("valid_region", EscapeForMessage(e.what(), 200));
      }
    }
    if (j.contains("model_selection")) {
      try {
        d.model_selection = j["model_selection"].get<ModelSelection>();
      } catch (const json::exception& e) {
        Fail("model_selection", EscapeForMessage(e.what(), 200));
      }
      bool chosen_fitted = false;
      for (const ModelCandidate& c : d.model_selection->candidates) {
        chosen_fitted = chosen_fitted || c.model == d.model_selection->chosen;
      }
      if (!chosen_fitted) {
        Fail("model_selection.chosen", std::string(LensModelName(d.model_selection->chosen)) +
                                           " is not among the candidates");
      }
      if (d.model_selection->chosen != d.intrinsics.model) {
        Fail("model_selection.chosen", std::string(LensModelName(d.model_selection->chosen)) +
                                           " differs from the document's model " +
                                           LensModelName(d.intrinsics.model));
      }
    }
    if (j.contains("outliers")) d.outliers = ReadOutliers(j["outliers"], &d.outliers_wall_s);
    ReadFigure(j, "", "coverage", &d.coverage);
    if (j.contains("quality_gate")) d.quality_gate = ReadQualityGate(j["quality_gate"]);
    d.quality_gate.pass = d.verdict == "pass";
    if (j.contains("verification")) {
      const json& v = j["verification"];
      RequireObject(v, "verification");
      CalibrationDocumentVerification ver;
      Read(v, "verification", "verdict", &ver.verdict);
      if (v.contains("reasons")) ver.reasons = ReadReasons(v["reasons"], "verification.reasons");
      d.verification = std::move(ver);
    }
    if (j.contains("capture")) d.capture = ReadCapture(j["capture"]);
    *doc = std::move(d);
    return true;
  } catch (const FieldError& e) {
    *error = e.message;
    return false;
  } catch (const std::exception& e) {
    // Not expected (every read above checks its type first), but a document must never
    // throw out of here: e.g. a conversion nlohmann refuses, or memory for a huge matrix.
    *error = "malformed document: " + EscapeForMessage(e.what(), 200);
    return false;
  }
}

bool ParseCalibrationDocument(const std::string& text, CalibrationDocument* doc,
                              std::string* error) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {
    *error = "not JSON: " + JsonParseErrorForMessage(e.what());
    return false;
  }
  return CalibrationDocumentFromJson(j, doc, error);
}

bool ReadCalibrationDocumentFile(const std::string& path, CalibrationDocument* doc,
                                 std::string* error) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) {
    *error = "'" + path + "': no such file";
    return false;
  }
  if (!std::filesystem::is_regular_file(path, ec)) {
    *error = "'" + path + "': not a regular file";
    return false;
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    *error = "'" + path + "': cannot open (not readable)";
    return false;
  }
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) {
    *error = "'" + path + "': read error";
    return false;
  }
  if (!ParseCalibrationDocument(text.str(), doc, error)) {
    *error = "'" + path + "': " + *error;
    return false;
  }
  return true;
}

}  // namespace calibd
