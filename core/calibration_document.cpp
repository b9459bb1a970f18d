#include "core/calibration_document.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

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

const json& Require(const json& parent, const std::string& parent_path, const char* key) {
  const std::string field = parent_path.empty() ? key : parent_path + "." + key;
  if (!parent.contains(key)) Fail(field, "missing");
  return parent[key];
}

std::string Join(const std::string& parent_path, const std::string& key) {
  return parent_path.empty() ? key : parent_path + "." + key;
}

double Number(const json& v, const std::string& field) {
  if (!v.is_number()) Fail(field, "expected a number, got " + JsonForMessage(v));
  const double d = v.get<double>();
  if (!std::isfinite(d)) Fail(field, "must be finite");
  return d;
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

std::string String(const json& v, const std::string& field) {
  if (!v.is_string()) Fail(field, "expected a string, got " + JsonForMessage(v));
  return v.get<std::string>();
}

std::string OptionalString(const json& parent, const char* key) {
  if (!parent.contains(key)) return "";
  return String(parent[key], key);
}

double RequireNumber(const json& parent, const std::string& path, const char* key) {
  return Number(Require(parent, path, key), Join(path, key));
}

double OptionalNumber(const json& parent, const std::string& path, const char* key,
                      double fallback) {
  if (!parent.contains(key)) return fallback;
  return Number(parent[key], Join(path, key));
}

void RequireObject(const json& v, const std::string& field) {
  if (!v.is_object()) Fail(field, "expected an object, got " + JsonForMessage(v));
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
    const std::string item = field + "[" + std::to_string(i) + "]";
    const std::string name = String(v[i], item);
    const int index = ParamIndex(name);
    if (index < 0) {
      Fail(item,
           "'" + EscapeForMessage(name) + "' is not a parameter (fx fy skew cx cy k1 k2 p1 p2 k3)");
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

BoardSpec ReadBoard(const json& v) {
  RequireObject(v, "board");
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

CameraIntrinsics ReadIntrinsics(const json& v) {
  RequireObject(v, "intrinsics");
  CameraIntrinsics k;
  k.fx_px = RequireNumber(v, "intrinsics", "fx");
  k.fy_px = RequireNumber(v, "intrinsics", "fy");
  k.cx_px = RequireNumber(v, "intrinsics", "cx");
  k.cy_px = RequireNumber(v, "intrinsics", "cy");
  k.skew_px = OptionalNumber(v, "intrinsics", "skew", 0.0);
  k.k1 = OptionalNumber(v, "intrinsics", "k1", 0.0);
  k.k2 = OptionalNumber(v, "intrinsics", "k2", 0.0);
  k.p1 = OptionalNumber(v, "intrinsics", "p1", 0.0);
  k.p2 = OptionalNumber(v, "intrinsics", "p2", 0.0);
  k.k3 = OptionalNumber(v, "intrinsics", "k3", 0.0);
  if (!(k.fx_px > 0)) Fail("intrinsics.fx", std::to_string(k.fx_px) + ": must be > 0");
  if (!(k.fy_px > 0)) Fail("intrinsics.fy", std::to_string(k.fy_px) + ": must be > 0");
  return k;
}

std::vector<CalibrationDocumentView> ReadViews(const json& v) {
  if (!v.is_array()) Fail("views", "expected an array");
  std::vector<CalibrationDocumentView> views;
  for (size_t i = 0; i < v.size(); ++i) {
    const std::string path = "views[" + std::to_string(i) + "]";
    const json& e = v[i];
    RequireObject(e, path);
    CalibrationDocumentView view;
    view.image = String(Require(e, path, "image"), path + ".image");
    const json& used = Require(e, path, "used");
    if (!used.is_boolean()) Fail(path + ".used", "expected true or false");
    view.used = used.get<bool>();
    if (e.contains("reason")) view.reason = String(e["reason"], path + ".reason");
    if (view.used) {
      view.num_corners = Integer(Require(e, path, "num_corners"), path + ".num_corners");
      view.rms_px = RequireNumber(e, path, "rms_px");
      view.pose.rvec = Vector3(Require(e, path, "rvec"), path + ".rvec");
      view.pose.tvec_mm = Vector3(Require(e, path, "tvec_mm"), path + ".tvec_mm");
    }
    views.push_back(std::move(view));
  }
  return views;
}

CalibrationDocumentUncertainty ReadUncertainty(const json& v,
                                               const std::vector<std::string>& free_parameters) {
  const std::string path = "uncertainty";
  RequireObject(v, path);
  CalibrationDocumentUncertainty u;
  const json& ok = Require(v, path, "ok");
  if (!ok.is_boolean()) Fail("uncertainty.ok", "expected true or false");
  if (!ok.get<bool>()) return u;  // not estimated (the file says why in "error")
  u.present = true;
  u.names = ParamNames(Require(v, path, "estimated"), "uncertainty.estimated");
  if (u.names != free_parameters) Fail("uncertainty.estimated", "does not match free_parameters");
  const json& std_by_name = Require(v, path, "std");
  RequireObject(std_by_name, "uncertainty.std");
  for (const auto& name : u.names) {
    const double s = RequireNumber(std_by_name, "uncertainty.std", name.c_str());
    if (!(s >= 0)) Fail("uncertainty.std." + name, "must be >= 0");
    u.std.push_back(s);
  }
  u.residual_sigma_px = RequireNumber(v, path, "residual_sigma_px");
  if (!(u.residual_sigma_px >= 0)) Fail("uncertainty.residual_sigma_px", "must be >= 0");
  u.degrees_of_freedom =
      Integer(Require(v, path, "degrees_of_freedom"), "uncertainty.degrees_of_freedom");
  if (v.contains("covariance")) {
    const json& c = v["covariance"];
    const size_t n = u.names.size();
    if (!c.is_array() || c.size() != n) {
      Fail("uncertainty.covariance",
           "expected " + std::to_string(n) + " rows (one per estimated parameter)");
    }
    u.covariance.resize(n, n);
    for (size_t r = 0; r < n; ++r) {
      const std::string row = "uncertainty.covariance[" + std::to_string(r) + "]";
      if (!c[r].is_array() || c[r].size() != n) {
        Fail(row, "expected " + std::to_string(n) + " numbers");
      }
      for (size_t k = 0; k < n; ++k) {
        u.covariance(r, k) = Number(c[r][k], row + "[" + std::to_string(k) + "]");
      }
    }
    if (!u.covariance.isApprox(u.covariance.transpose(), 1e-9)) {
      Fail("uncertainty.covariance", "not symmetric");
    }
    for (size_t r = 0; r < n; ++r) {
      if (!(u.covariance(r, r) >= 0)) {
        Fail("uncertainty.covariance[" + std::to_string(r) + "][" + std::to_string(r) + "]",
             "a variance must be >= 0");
      }
    }
    u.has_covariance = true;
  }
  if (v.contains("projection")) {
    const json& p = v["projection"];
    const std::string pp = "uncertainty.projection";
    RequireObject(p, pp);
    u.projection_std_mean_px = OptionalNumber(p, pp, "std_mean_px", 0.0);
    u.projection_std_max_px = OptionalNumber(p, pp, "std_max_px", 0.0);
    u.projection_std_center_px = OptionalNumber(p, pp, "std_center_px", 0.0);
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
      for (size_t i = 0; i < g.size(); ++i) {
        u.grid_std_px.push_back(Number(g[i], pp + ".grid_std_px[" + std::to_string(i) + "]"));
      }
    }
  }
  return u;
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

Eigen::MatrixXd CalibrationDocumentUncertainty::CovarianceOrDiagonal() const {
  if (!present) return Eigen::MatrixXd();
  if (has_covariance) return covariance;
  Eigen::VectorXd var(std.size());
  for (size_t i = 0; i < std.size(); ++i) var(i) = std[i] * std[i];
  return var.asDiagonal();
}

IntrinsicsMask CalibrationDocument::FreeMask() const {
  IntrinsicsMask mask = IntrinsicsMask::None();
  for (const auto& name : free_parameters) {
    const int index = ParamIndex(name);
    if (index >= 0) mask.free[index] = true;
  }
  return mask;
}

bool CalibrationDocumentFromJson(const json& j, CalibrationDocument* doc, std::string* error) {
  try {
    if (!j.is_object()) Fail("document", "expected a JSON object");
    const json& schema = Require(j, "", "schema");
    if (!schema.is_string() || schema.get<std::string>() != kCalibrationSchema) {
      Fail("schema", std::string("must be \"") + kCalibrationSchema + "\", got " +
                         JsonForMessage(schema) + " (not a calibd calibration result)");
    }
    CalibrationDocument d;
    if (j.contains("usable")) {
      if (!j["usable"].is_boolean()) Fail("usable", "expected true or false");
      if (!j["usable"].get<bool>()) {
        Fail("usable", "false: the calibration failed" +
                           (j.contains("error") && j["error"].is_string()
                                ? " (" + EscapeForMessage(j["error"].get<std::string>(), 200) + ")"
                                : std::string()));
      }
    }
    d.id = OptionalString(j, "id");
    d.verdict = OptionalString(j, "verdict");
    d.method = OptionalString(j, "method");
    d.termination = OptionalString(j, "termination");
    d.finished_at = OptionalString(j, "finished_at");
    d.activated_at = OptionalString(j, "activated_at");
    d.image_size = ReadImageSize(Require(j, "", "image_size"));
    d.board = ReadBoard(Require(j, "", "board"));
    d.intrinsics = ReadIntrinsics(Require(j, "", "intrinsics"));
    d.free_parameters = ParamNames(Require(j, "", "free_parameters"), "free_parameters");
    if (d.free_parameters.empty()) Fail("free_parameters", "empty: nothing was estimated");
    d.rms_px = RequireNumber(j, "", "rms_px");
    if (!(d.rms_px >= 0)) Fail("rms_px", "must be >= 0");
    if (j.contains("num_corners")) d.num_corners = Integer(j["num_corners"], "num_corners");
    d.sse_px2 = OptionalNumber(j, "", "sse_px2", 0.0);
    if (j.contains("views")) d.views = ReadViews(j["views"]);
    // Not parsed here, but read by the daemon's status as an array and an object.
    if (j.contains("verdict_reasons") && !j["verdict_reasons"].is_array()) {
      Fail("verdict_reasons", "expected an array, got " + JsonForMessage(j["verdict_reasons"]));
    }
    if (j.contains("validation")) RequireObject(j["validation"], "validation");
    if (j.contains("uncertainty")) {
      d.uncertainty = ReadUncertainty(j["uncertainty"], d.free_parameters);
    }
    d.raw = j;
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
