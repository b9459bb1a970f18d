#include "daemon/config.h"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <set>
#include <sstream>

#include "daemon/state_store.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

std::string JoinPath(const std::string& path, const std::string& key) {
  return path.empty() ? key : path + "." + key;
}

std::string JoinList(const std::vector<std::string>& items) {
  std::string out;
  for (const auto& item : items) out += (out.empty() ? "" : ", ") + item;
  return out;
}

// The value as the operator wrote it (JSON text), for "key = value: rule" messages.
std::string Literal(const json& value) { return value.dump(); }

std::string Got(const json& value) {
  if (value.is_number_float()) return "number " + value.dump();
  return value.type_name();
}

// Collects errors; remembers which key paths already have one, so that a struct's Validate()
// does not repeat a complaint the config's own checks made in better words.
class Errors {
 public:
  void Add(const std::string& key_path, const std::string& message) {
    keys_.insert(key_path);
    list_.push_back(message);
  }
  bool Has(const std::string& key_path) const { return keys_.count(key_path) > 0; }
  std::vector<std::string>& list() { return list_; }

 private:
  std::set<std::string> keys_;
  std::vector<std::string> list_;
};

// The range of a rate or duration: [lo, hi] (lo excluded when `lo_open`), in `unit`, plus
// optionally the value 0 with its own meaning. Every rate and duration the daemon turns into
// a std::chrono duration (int64 nanoseconds, overflowing at 292 years) or into a 1 / rate
// interval is bounded far inside what that can represent, and to what makes sense for a
// camera: see config/README.md for each key's bound.
struct Bound {
  double lo = 0.0, hi = 0.0;
  const char* unit = "";
  bool lo_open = false;
  const char* zero_means = nullptr;  // 0 allowed too, meaning this ("no periodic verification")

  bool Contains(double v) const {
    if (zero_means != nullptr && v == 0.0) return true;
    return std::isfinite(v) && (lo_open ? v > lo : v >= lo) && v <= hi;
  }
  std::string Rule() const {
    std::string text = std::string("must be in ") + (lo_open ? "(" : "[") + Number(lo) + ", " +
                       Number(hi) + "]" + (*unit ? std::string(" ") + unit : "");
    if (zero_means != nullptr) text += ", or 0 (" + std::string(zero_means) + ")";
    return text;
  }
  // 10000000 rather than 1e+07 or 10000000.0, as an operator writes it.
  static std::string Number(double v) {
    char text[32];
    if (v == std::floor(v) && std::fabs(v) < 1e15) {
      std::snprintf(text, sizeof text, "%lld", static_cast<long long>(v));
    } else {
      std::snprintf(text, sizeof text, "%.10g", v);
    }
    return text;
  }
};

// The bounds (config/README.md lists them; the tests check both sides of each).
// Frame rates: a frame every 100 s up to 10 kHz (a GigE camera with a small ROI).
constexpr Bound kFpsBound{0.01, 10000.0, "Hz"};
// Exposure: up to 100 s; the camera's own range is checked when it is opened.
constexpr Bound kExposureBound{0.0, 1e8, "us", /*lo_open=*/true};
// How long without a frame before the camera counts as lost: 10 ms to an hour.
constexpr Bound kFrameTimeoutBound{0.01, 3600.0, "s"};
// Reconnection backoff: 1 ms to an hour.
constexpr Bound kBackoffBound{0.001, 3600.0, "s"};
// Periodic verification: at most every 0.1 s (one needs several still views anyway), at least
// every 10^7 s (116 days); 0 = only on request.
constexpr Bound kVerifyEveryBound{0.1, 1e7, "s", false, "no periodic verification"};
// The capture scheduler's time constants (core/capture_scheduler.h).
constexpr Bound kNominalFpsBound{0.01, 10000.0, "Hz"};
constexpr Bound kStillWindowBound{0.0, 60.0, "s"};
constexpr Bound kMaxGapBound{0.0, 60.0, "s", /*lo_open=*/true};

// Reads one JSON object at `path` (e.g. "camera"), checking types as it goes.
class Section {
 public:
  Section(const json& object, std::string path, Errors* errors)
      : object_(object), path_(std::move(path)), errors_(errors) {}

  const std::string& path() const { return path_; }
  std::string KeyPath(const std::string& key) const { return JoinPath(path_, key); }
  const json* Find(const std::string& key) const {
    auto it = object_.find(key);
    return it == object_.end() ? nullptr : &*it;
  }
  bool Has(const std::string& key) const { return Find(key) != nullptr; }

  // Every key not in `allowed` is an error listing the allowed ones.
  void CheckKeys(const std::vector<std::string>& allowed) const {
    for (auto it = object_.begin(); it != object_.end(); ++it) {
      bool known = false;
      for (const auto& a : allowed) known = known || a == it.key();
      if (!known) {
        errors_->Add(KeyPath(it.key()),
                     KeyPath(it.key()) + ": unknown key (allowed: " + JoinList(allowed) + ")");
      }
    }
  }

  void Required(const std::string& key) const {
    if (!Has(key)) errors_->Add(KeyPath(key), KeyPath(key) + ": required key missing");
  }

  // Each getter leaves *out unchanged when the key is absent or has the wrong type (an error
  // then), and returns true only when it stored a value.
  bool Int(const std::string& key, int* out) const {
    int64_t v;
    if (!Int64(key, &v)) return false;
    if (v < std::numeric_limits<int>::min() || v > std::numeric_limits<int>::max()) {
      TypeError(key, "an integer in the 32-bit range", *Find(key));
      return false;
    }
    *out = static_cast<int>(v);
    return true;
  }
  bool Int64(const std::string& key, int64_t* out) const {
    const json* v = Find(key);
    if (!v) return false;
    if (v->is_number_integer() && !v->is_number_unsigned()) {
      *out = v->get<int64_t>();
      return true;
    }
    if (v->is_number_unsigned() &&
        v->get<uint64_t>() <= static_cast<uint64_t>(std::numeric_limits<int64_t>::max())) {
      *out = static_cast<int64_t>(v->get<uint64_t>());
      return true;
    }
    TypeError(key, v->is_number_unsigned() ? "an integer in the 64-bit range" : "an integer", *v);
    return false;
  }
  bool Uint64(const std::string& key, uint64_t* out) const {
    const json* v = Find(key);
    if (!v) return false;
    if (v->is_number_unsigned()) {
      *out = v->get<uint64_t>();
      return true;
    }
    if (v->is_number_integer()) {
      errors_->Add(KeyPath(key), KeyPath(key) + " = " + Literal(*v) + ": must be >= 0");
      return false;
    }
    TypeError(key, "an integer", *v);
    return false;
  }
  bool Double(const std::string& key, double* out) const {
    const json* v = Find(key);
    if (!v) return false;
    if (!v->is_number()) {
      TypeError(key, "a number", *v);
      return false;
    }
    *out = v->get<double>();
    return true;
  }
  bool Bool(const std::string& key, bool* out) const {
    const json* v = Find(key);
    if (!v) return false;
    if (!v->is_boolean()) {
      TypeError(key, "a boolean", *v);
      return false;
    }
    *out = v->get<bool>();
    return true;
  }
  bool String(const std::string& key, std::string* out) const {
    const json* v = Find(key);
    if (!v) return false;
    if (!v->is_string()) {
      TypeError(key, "a string", *v);
      return false;
    }
    *out = v->get<std::string>();
    return true;
  }
  // A string that must be one of `names`; `parse` turns it into the value.
  template <typename T, typename Parse>
  bool Enum(const std::string& key, const std::vector<std::string>& names, Parse parse,
            T* out) const {
    std::string text;
    if (!String(key, &text)) return false;
    if (!parse(text, out)) {
      errors_->Add(KeyPath(key), KeyPath(key) + " = " + Literal(*Find(key)) + ": must be one of " +
                                     JoinList(names));
      return false;
    }
    return true;
  }
  // An array of integers in [lo, hi].
  bool IntList(const std::string& key, int64_t lo, int64_t hi, std::vector<int64_t>* out) const {
    const json* v = Find(key);
    if (!v) return false;
    if (!v->is_array()) {
      TypeError(key, "an array of integers", *v);
      return false;
    }
    std::vector<int64_t> values;
    bool ok = true;
    for (size_t i = 0; i < v->size(); ++i) {
      const json& item = (*v)[i];
      const std::string item_path = KeyPath(key) + "[" + std::to_string(i) + "]";
      if (!item.is_number_integer()) {
        errors_->Add(item_path, item_path + ": expected an integer, got " + Got(item));
        ok = false;
      } else if ((item.is_number_unsigned() && item.get<uint64_t>() > static_cast<uint64_t>(hi)) ||
                 (!item.is_number_unsigned() &&
                  (item.get<int64_t>() < lo || item.get<int64_t>() > hi))) {
        errors_->Add(item_path, item_path + " = " + Literal(item) + ": must be in [" +
                                    std::to_string(lo) + ", " + std::to_string(hi) + "]");
        ok = false;
      } else {
        values.push_back(item.get<int64_t>());
      }
    }
    if (ok) *out = std::move(values);
    return ok;
  }
  // A nested object; nullptr (with an error if present but not an object) otherwise.
  const json* Object(const std::string& key) const {
    const json* v = Find(key);
    if (!v) return nullptr;
    if (!v->is_object()) {
      TypeError(key, "an object", *v);
      return nullptr;
    }
    return v;
  }

  // "key = value: rule" unless `ok`.
  void Check(bool ok, const std::string& key, const std::string& rule) const {
    if (!ok) errors_->Add(KeyPath(key), KeyPath(key) + " = " + Literal(*Find(key)) + ": " + rule);
  }
  // A number that must lie in `bound`, stored in *out only when it does (so a refused value
  // never feeds another rule, e.g. reconnect_max_backoff_s >= reconnect_initial_backoff_s).
  bool Bounded(const std::string& key, const Bound& bound, double* out) const {
    double value = 0.0;
    if (!Double(key, &value)) return false;
    Check(bound.Contains(value), key, bound.Rule());
    if (bound.Contains(value)) *out = value;
    return bound.Contains(value);
  }

 private:
  void TypeError(const std::string& key, const std::string& expected, const json& v) const {
    errors_->Add(KeyPath(key), KeyPath(key) + ": expected " + expected + ", got " + Got(v));
  }

  const json& object_;
  std::string path_;
  Errors* errors_;
};

// Re-words a Validate() message under the config's key path: strips `strip` ("replay."),
// renames the field (AravisSourceOptions::camera is the config's "id"), prefixes `prefix`
// ("camera."), shows the value as written in the file, and drops it when that key already has
// an error.
void AddValidateErrors(const std::vector<std::string>& messages, const std::string& strip,
                       const std::string& prefix,
                       const std::vector<std::pair<std::string, std::string>>& renames,
                       const json& root, Errors* errors) {
  for (std::string m : messages) {
    if (!strip.empty() && m.rfind(strip, 0) == 0) m = m.substr(strip.size());
    const size_t end = m.find_first_of(" :");
    std::string field = m.substr(0, end);
    std::string rest = end == std::string::npos ? "" : m.substr(end);
    for (const auto& [from, to] : renames) {
      if (field == from) field = to;
    }
    const std::string key_path = prefix + field;
    if (errors->Has(key_path)) continue;
    // " = <value as the struct printed it>: rule" -> " = <value as written>: rule".
    if (rest.rfind(" = ", 0) == 0) {
      std::string pointer = "/" + key_path;
      for (char& c : pointer) c = c == '.' ? '/' : c;
      const size_t colon = rest.find(": ");
      const json::json_pointer ptr(pointer);
      if (colon != std::string::npos && root.contains(ptr)) {
        rest = " = " + root.at(ptr).dump() + rest.substr(colon);
      }
    }
    errors->Add(key_path, key_path + rest);
  }
}

std::string Resolve(const std::string& path, const std::string& base_dir) {
  if (path.empty() || base_dir.empty() || fs::path(path).is_absolute()) return path;
  return (fs::path(base_dir) / path).lexically_normal().string();
}

bool ParseSource(const std::string& text, CameraConfig::Source* source) {
  for (auto s : {CameraConfig::Source::kAravis, CameraConfig::Source::kReplay}) {
    if (text == CameraSourceName(s)) {
      *source = s;
      return true;
    }
  }
  return false;
}

const char* PacingName(ReplaySourceOptions::Pacing pacing) {
  switch (pacing) {
    case ReplaySourceOptions::Pacing::kAsFastAsPossible:
      return "fast";
    case ReplaySourceOptions::Pacing::kFixedRate:
      return "fixed";
    case ReplaySourceOptions::Pacing::kRecordedTimestamps:
      return "recorded";
  }
  return "?";
}

bool ParsePacing(const std::string& text, ReplaySourceOptions::Pacing* pacing) {
  using P = ReplaySourceOptions::Pacing;
  for (P p : {P::kAsFastAsPossible, P::kFixedRate, P::kRecordedTimestamps}) {
    if (text == PacingName(p)) {
      *pacing = p;
      return true;
    }
  }
  return false;
}

const std::vector<std::string> kLogLevels = {"trace", "debug",    "info", "warn",
                                             "error", "critical", "off"};

void ReadAravis(const Section& s, AravisSourceOptions* o) {
  s.CheckKeys({"source",
               "id",
               "width",
               "height",
               "offset_x",
               "offset_y",
               "pixel_format",
               "exposure_us",
               "gain_db",
               "fps",
               "trigger",
               "bayer_output",
               "packet_size_bytes",
               "num_buffers",
               "queue_depth",
               "socket_buffer_bytes",
               "use_packet_socket",
               "request_resend",
               "frame_timeout_s",
               "reconnect_initial_backoff_s",
               "reconnect_max_backoff_s"});
  s.Required("id");
  s.String("id", &o->camera);
  s.Int("width", &o->width);
  s.Int("height", &o->height);
  s.Int("offset_x", &o->offset_x);
  s.Int("offset_y", &o->offset_y);
  s.String("pixel_format", &o->pixel_format);
  // The drivers read <= 0 (< 0 for gain) as "keep the camera's value"; in a config that is
  // written by leaving the key out, so a given value must be a real one.
  s.Bounded("exposure_us", kExposureBound, &o->exposure_us);
  if (s.Double("gain_db", &o->gain_db)) s.Check(o->gain_db >= 0, "gain_db", "must be >= 0");
  s.Bounded("fps", kFpsBound, &o->fps);
  s.Enum("trigger", {"free-run", "software"}, ParseTrigger, &o->trigger);
  s.Enum("bayer_output", {"raw", "gray", "bgr"}, ParseBayerOutput, &o->bayer_output);
  s.Int("packet_size_bytes", &o->packet_size_bytes);
  s.Int("num_buffers", &o->num_buffers);
  s.Int("queue_depth", &o->queue_depth);
  s.Int("socket_buffer_bytes", &o->socket_buffer_bytes);
  s.Bool("use_packet_socket", &o->use_packet_socket);
  s.Bool("request_resend", &o->request_resend);
  s.Bounded("frame_timeout_s", kFrameTimeoutBound, &o->frame_timeout_s);
  s.Bounded("reconnect_initial_backoff_s", kBackoffBound, &o->reconnect_initial_backoff_s);
  s.Bounded("reconnect_max_backoff_s", kBackoffBound, &o->reconnect_max_backoff_s);
}

void ReadReplay(const Section& s, ReplaySourceOptions* o) {
  s.CheckKeys({"source", "path", "fps", "loop", "pacing", "bayer_output"});
  s.Required("path");
  s.String("path", &o->path);
  if (s.Has("path"))
    s.Check(!o->path.empty(), "path", "must name a folder of images or a manifest");
  s.Bounded("fps", kFpsBound, &o->fps);
  s.Bool("loop", &o->loop);
  s.Enum("pacing", {"fast", "fixed", "recorded"}, ParsePacing, &o->pacing);
  s.Enum("bayer_output", {"raw", "gray", "bgr"}, ParseBayerOutput, &o->bayer_output);
}

void ReadCalibration(const Section& s, CalibrationOptions* o, Errors* errors) {
  s.CheckKeys({"method", "particles", "iterations", "seed", "alpha_start", "alpha_end",
               "estimate_skew", "estimate_k3", "history_every", "relinearize_every",
               "box_gn_multiple", "box_floor_sigma", "paper_box", "paper_views", "lm",
               "outliers", "gate"});
  s.Enum("method", {"paper", "qpso", "lm", "hybrid"}, ParseCalibrationMethod, &o->method);
  s.Int("particles", &o->particles);
  s.Int("iterations", &o->iterations);
  s.Uint64("seed", &o->seed);
  s.Double("alpha_start", &o->alpha_start);
  s.Double("alpha_end", &o->alpha_end);
  s.Bool("estimate_skew", &o->estimate_skew);
  s.Bool("estimate_k3", &o->estimate_k3);
  s.Int("history_every", &o->history_every);
  s.Int("relinearize_every", &o->relinearize_every);
  s.Double("box_gn_multiple", &o->box_gn_multiple);
  s.Double("box_floor_sigma", &o->box_floor_sigma);
  if (const json* box = s.Object("paper_box")) {
    Section b(*box, s.KeyPath("paper_box"), errors);
    b.CheckKeys({"focal_fraction", "skew_px", "principal_px", "radial", "tangential"});
    b.Double("focal_fraction", &o->paper_box.focal_fraction);
    b.Double("skew_px", &o->paper_box.skew_px);
    b.Double("principal_px", &o->paper_box.principal_px);
    b.Double("radial", &o->paper_box.radial);
    b.Double("tangential", &o->paper_box.tangential);
  }
  std::vector<int64_t> views;
  if (s.IntList("paper_views", 0, std::numeric_limits<int>::max(), &views)) {
    o->paper_views.assign(views.begin(), views.end());
  }
  if (const json* lm = s.Object("lm")) {
    Section l(*lm, s.KeyPath("lm"), errors);
    l.CheckKeys({"max_iterations", "function_tolerance", "parameter_tolerance", "initial_lambda"});
    l.Int("max_iterations", &o->lm.max_iterations);
    l.Double("function_tolerance", &o->lm.function_tolerance);
    l.Double("parameter_tolerance", &o->lm.parameter_tolerance);
    l.Double("initial_lambda", &o->lm.initial_lambda);
  }
  if (const json* outliers = s.Object("outliers")) {
    Section r(*outliers, s.KeyPath("outliers"), errors);
    OutlierOptions& x = o->outliers;
    r.CheckKeys({"enabled", "reject_corners", "corner_k_sigma", "corner_min_threshold_px",
                 "reject_views", "view_k_mad", "view_min_excess_px", "view_min_ratio",
                 "view_max_rejected_corner_fraction", "max_rejected_view_fraction",
                 "max_rounds"});
    r.Bool("enabled", &x.enabled);
    r.Bool("reject_corners", &x.reject_corners);
    r.Double("corner_k_sigma", &x.corner_k_sigma);
    r.Double("corner_min_threshold_px", &x.corner_min_threshold_px);
    r.Bool("reject_views", &x.reject_views);
    r.Double("view_k_mad", &x.view_k_mad);
    r.Double("view_min_excess_px", &x.view_min_excess_px);
    r.Double("view_min_ratio", &x.view_min_ratio);
    r.Double("view_max_rejected_corner_fraction", &x.view_max_rejected_corner_fraction);
    r.Double("max_rejected_view_fraction", &x.max_rejected_view_fraction);
    r.Int("max_rounds", &x.max_rounds);
  }
  if (const json* gate = s.Object("gate")) {
    Section g(*gate, s.KeyPath("gate"), errors);
    QualityGateOptions& x = o->gate;
    g.CheckKeys({"min_views", "min_coverage", "coverage_cols", "coverage_rows",
                 "max_held_out_rms_px", "max_held_out_over_training",
                 "max_corner_projection_std_px", "max_outlier_corner_fraction",
                 "max_rejected_view_fraction"});
    g.Int("min_views", &x.min_views);
    g.Double("min_coverage", &x.min_coverage);
    g.Int("coverage_cols", &x.coverage_cols);
    g.Int("coverage_rows", &x.coverage_rows);
    g.Double("max_held_out_rms_px", &x.max_held_out_rms_px);
    g.Double("max_held_out_over_training", &x.max_held_out_over_training);
    g.Double("max_corner_projection_std_px", &x.max_corner_projection_std_px);
    g.Double("max_outlier_corner_fraction", &x.max_outlier_corner_fraction);
    g.Double("max_rejected_view_fraction", &x.max_rejected_view_fraction);
  }
}

// Parses JSON, reporting duplicate keys (nlohmann keeps the last one silently).
json ParseJson(const std::string& text, const std::string& name, Errors* errors) {
  struct Level {
    std::string path;
    bool is_object;
    std::set<std::string> keys;
    std::string pending_key;
  };
  std::vector<Level> stack;
  std::vector<std::string> duplicates;
  auto callback = [&](int, json::parse_event_t event, json& parsed) {
    switch (event) {
      case json::parse_event_t::object_start:
      case json::parse_event_t::array_start: {
        std::string path;
        if (!stack.empty()) {
          const Level& top = stack.back();
          path = top.is_object ? JoinPath(top.path, top.pending_key) : top.path + "[]";
        }
        stack.push_back({path, event == json::parse_event_t::object_start, {}, {}});
        break;
      }
      case json::parse_event_t::object_end:
      case json::parse_event_t::array_end:
        if (!stack.empty()) stack.pop_back();
        break;
      case json::parse_event_t::key:
        if (!stack.empty() && parsed.is_string()) {
          Level& top = stack.back();
          top.pending_key = parsed.get<std::string>();
          if (!top.keys.insert(top.pending_key).second) {
            duplicates.push_back(JoinPath(top.path, top.pending_key));
          }
        }
        break;
      case json::parse_event_t::value:
        break;
    }
    return true;
  };
  json root;
  try {
    root = json::parse(text, callback);
  } catch (const json::parse_error& e) {
    // Line and column of the byte where parsing failed (e.byte is 1-based).
    const size_t byte = e.byte == 0 ? 0 : std::min<size_t>(e.byte - 1, text.size());
    int line = 1, column = 1;
    for (size_t i = 0; i < byte; ++i) {
      if (text[i] == '\n') {
        ++line;
        column = 1;
      } else {
        ++column;
      }
    }
    std::string what = e.what();
    // nlohmann's text is "[json.exception.parse_error.101] parse error at line L, column C:
    // syntax error while parsing ..."; keep the part after the position.
    const size_t at = what.find(": ", what.find("parse error"));
    if (at != std::string::npos) what = what.substr(at + 2);
    errors->Add("", name + ":" + std::to_string(line) + ":" + std::to_string(column) +
                        ": invalid JSON: " + what);
    return json();
  } catch (const json::exception& e) {
    // out_of_range.406: a number too large for a double, e.g. 1e400 (no position given).
    std::string what = e.what();
    if (const size_t bracket = what.find("] "); bracket != std::string::npos) {
      what = what.substr(bracket + 2);
    }
    errors->Add("", name + ": invalid JSON: " + what);
    return json();
  }
  for (const auto& d : duplicates) {
    errors->Add(d, d + ": duplicate key (each key may appear once)");
  }
  return root;
}

}  // namespace

const char* CameraSourceName(CameraConfig::Source source) {
  return source == CameraConfig::Source::kAravis ? "aravis" : "replay";
}

std::vector<std::string> ParseCaptureOptions(const json& capture,
                                             CaptureSchedulerOptions* options) {
  std::vector<std::string> errors;
  if (!capture.is_object()) {
    errors.push_back("capture: expected an object, got " + std::string(capture.type_name()));
    return errors;
  }
  // Every known key with its default, from the options' own serialisation.
  const json defaults = CaptureSchedulerOptions();
  json merged = defaults;
  for (const auto& [key, value] : capture.items()) {
    if (!defaults.contains(key)) {
      errors.push_back("capture." + key + ": unknown key (allowed: " + [&] {
        std::string names;
        for (const auto& [k, v] : defaults.items()) names += (names.empty() ? "" : ", ") + k;
        return names;
      }() + ")");
      continue;
    }
    const json& d = defaults[key];
    const bool type_ok = d.is_boolean()  ? value.is_boolean()
                         : d.is_number_integer() ? value.is_number_integer()
                         : d.is_number()         ? value.is_number()
                                                 : value.type() == d.type();
    if (!type_ok) {
      errors.push_back("capture." + key + ": expected " +
                       (d.is_number_integer() ? std::string("an integer")
                        : d.is_number()       ? std::string("a number")
                                              : std::string("a ") + d.type_name()) +
                       ", got " + value.dump());
      continue;
    }
    merged[key] = value;
  }
  if (!errors.empty()) return errors;
  try {
    *options = merged.get<CaptureSchedulerOptions>();
  } catch (const json::exception& e) {
    errors.push_back(std::string("capture: ") + e.what());
    return errors;
  }
  for (std::string e : options->Validate()) {
    // Validate() already names its fields "capture.<key>".
    errors.push_back(std::move(e));
  }
  // The time constants, bounded to what makes sense (the scheduler's own rules only ask for
  // finite positive values), unless Validate() already refused the key.
  const std::pair<const char*, const Bound*> bounded[] = {{"nominal_fps", &kNominalFpsBound},
                                                          {"still_window_s", &kStillWindowBound},
                                                          {"max_gap_s", &kMaxGapBound}};
  for (const auto& [key, bound] : bounded) {
    const std::string path = std::string("capture.") + key;
    const bool refused = std::any_of(errors.begin(), errors.end(), [&](const std::string& e) {
      return e.rfind(path + " ", 0) == 0 || e.rfind(path + ":", 0) == 0;
    });
    if (refused || !capture.contains(key) || bound->Contains(merged[key].get<double>())) continue;
    errors.push_back(path + " = " + capture[key].dump() + ": " + bound->Rule());
  }
  return errors;
}

ConfigLoadResult ParseConfig(const std::string& text, const std::string& name,
                             const std::string& base_dir) {
  ConfigLoadResult result;
  Config& c = result.config;
  c.camera.replay.pacing = ReplaySourceOptions::Pacing::kFixedRate;
  Errors errors;
  const json root = ParseJson(text, name, &errors);
  if (!errors.list().empty() && root.is_null()) {
    result.errors = std::move(errors.list());
    return result;
  }
  if (!root.is_object()) {
    result.errors.push_back(name + ": expected a JSON object at the top level, got " + Got(root));
    return result;
  }
  const Section top(root, "", &errors);
  top.CheckKeys({"camera", "board", "capture", "calibration", "control", "state_dir", "state",
                 "log", "verify"});

  top.Required("camera");
  if (const json* camera = top.Object("camera")) {
    const Section s(*camera, "camera", &errors);
    s.Required("source");
    if (s.Enum("source", {"aravis", "replay"}, ParseSource, &c.camera.source)) {
      if (c.camera.source == CameraConfig::Source::kAravis) {
        ReadAravis(s, &c.camera.aravis);
        AddValidateErrors(c.camera.aravis.Validate(), "", "camera.", {{"camera", "id"}}, root,
                          &errors);
      } else {
        ReadReplay(s, &c.camera.replay);
        c.camera.replay.path = Resolve(c.camera.replay.path, base_dir);
        AddValidateErrors(c.camera.replay.Validate(), "replay.", "camera.", {}, root, &errors);
      }
    }
  }

  if (const json* board = top.Object("board")) {
    const Section s(*board, "board", &errors);
    s.CheckKeys({"cols", "rows", "square_mm"});
    s.Int("cols", &c.board.cols);
    s.Int("rows", &c.board.rows);
    s.Double("square_mm", &c.board.square_mm);
  }
  AddValidateErrors(c.board.Validate(), "board.", "board.", {}, root, &errors);

  if (const json* capture = top.Object("capture")) {
    c.capture = *capture;
    for (const std::string& e : ParseCaptureOptions(*capture, &c.capture_options)) {
      errors.Add("capture", e);
    }
  }

  if (const json* calibration = top.Object("calibration")) {
    ReadCalibration(Section(*calibration, "calibration", &errors), &c.calibration, &errors);
  }
  AddValidateErrors(c.calibration.Validate(), "calibration.", "calibration.", {}, root, &errors);

  top.Required("control");
  if (const json* control = top.Object("control")) {
    const Section s(*control, "control", &errors);
    s.CheckKeys({"socket", "allow_uids", "allow_gids", "max_clients", "max_clients_per_uid",
                 "reserved_privileged", "idle_timeout_s"});
    s.Required("socket");
    if (s.String("socket", &c.control.socket)) {
      c.control.socket = Resolve(c.control.socket, base_dir);
      if (c.control.socket.empty()) {
        s.Check(false, "socket", "must name a socket path");
      } else if (c.control.socket.size() >= 108) {
        errors.Add("control.socket",
                   "control.socket = \"" + c.control.socket +
                       "\": " + std::to_string(c.control.socket.size()) +
                       " bytes (resolved), must be at most 107 (sockaddr_un.sun_path)");
      }
    }
    // 0xFFFFFFFF is (uid_t)-1, "no user", never a peer.
    std::vector<int64_t> ids;
    if (s.IntList("allow_uids", 0, 4294967294LL, &ids))
      c.control.allow_uids.assign(ids.begin(), ids.end());
    ids.clear();
    if (s.IntList("allow_gids", 0, 4294967294LL, &ids))
      c.control.allow_gids.assign(ids.begin(), ids.end());
    // Each connection costs a descriptor and up to 1 MiB of queued output: 4096 is far more
    // than a camera's operators need and still bounded.
    constexpr int kMaxClients = 4096;
    const std::string clients_range = "must be in [1, " + std::to_string(kMaxClients) + "]";
    // Absent (the default) or a valid value: the reserve is checked against it.
    bool max_clients_ok = !s.Has("max_clients");
    if (s.Int("max_clients", &c.control.max_clients)) {
      max_clients_ok = c.control.max_clients >= 1 && c.control.max_clients <= kMaxClients;
      s.Check(max_clients_ok, "max_clients", clients_range);
    }
    if (s.Int("max_clients_per_uid", &c.control.max_clients_per_uid)) {
      s.Check(c.control.max_clients_per_uid >= 1 && c.control.max_clients_per_uid <= kMaxClients,
              "max_clients_per_uid", clients_range);
    }
    if (s.Int("reserved_privileged", &c.control.reserved_privileged)) {
      if (c.control.reserved_privileged < 0 || c.control.reserved_privileged >= kMaxClients) {
        s.Check(false, "reserved_privileged",
                "must be in [0, " + std::to_string(kMaxClients - 1) + "]");
      } else if (max_clients_ok && c.control.reserved_privileged >= c.control.max_clients) {
        s.Check(false, "reserved_privileged",
                "must be in [0, control.max_clients - 1 = " +
                    std::to_string(c.control.max_clients - 1) +
                    "]: at least one connection must stay open to unprivileged peers");
      }
    } else if (max_clients_ok && !s.Has("reserved_privileged") &&
               c.control.reserved_privileged >= c.control.max_clients) {
      s.Check(false, "max_clients",
              "the default control.reserved_privileged (" +
                  std::to_string(c.control.reserved_privileged) +
                  ") must be smaller: set control.reserved_privileged too");
    }
    if (s.Double("idle_timeout_s", &c.control.idle_timeout_s)) {
      s.Check(c.control.idle_timeout_s >= 0.0 && c.control.idle_timeout_s <= 86400.0,
              "idle_timeout_s", "must be in [0, 86400] (0 = never)");
    }
  }

  top.Required("state_dir");
  if (top.String("state_dir", &c.state_dir)) {
    if (c.state_dir.empty()) top.Check(false, "state_dir", "must name a folder");
    c.state_dir = Resolve(c.state_dir, base_dir);
  }

  static_assert(StateConfig{}.history_keep == kDefaultHistoryKeep);
  if (const json* state = top.Object("state")) {
    const Section s(*state, "state", &errors);
    s.CheckKeys({"history_keep"});
    if (s.Int("history_keep", &c.state.history_keep)) {
      s.Check(c.state.history_keep >= kMinHistoryKeep && c.state.history_keep <= kMaxHistoryKeep,
              "history_keep",
              "must be in [" + std::to_string(kMinHistoryKeep) + ", " +
                  std::to_string(kMaxHistoryKeep) + "] (calibrations kept in history)");
    }
  }

  if (const json* log = top.Object("log")) {
    const Section s(*log, "log", &errors);
    s.CheckKeys({"level"});
    s.Enum(
        "level", kLogLevels,
        [](const std::string& text, std::string* out) {
          for (const auto& l : kLogLevels) {
            if (text == l) {
              *out = text;
              return true;
            }
          }
          return false;
        },
        &c.log.level);
  }

  if (const json* verify = top.Object("verify")) {
    const Section s(*verify, "verify", &errors);
    s.CheckKeys({"every_s", "views"});
    s.Bounded("every_s", kVerifyEveryBound, &c.verify.every_s);
    if (s.Int("views", &c.verify.views)) {
      s.Check(c.verify.views >= 1 && c.verify.views <= 50, "views", "must be in [1, 50]");
    }
  }

  result.errors = std::move(errors.list());
  return result;
}

ConfigLoadResult LoadConfig(const std::string& path) {
  // Only a regular file of a sane size: opening a FIFO would block until something writes to
  // it (at start, or on SIGHUP, in the daemon's main thread), and a huge file is a mistake.
  std::error_code ec;
  const fs::file_status status = fs::status(path, ec);
  if (!ec && fs::exists(status) && !fs::is_regular_file(status)) {
    ConfigLoadResult result;
    result.errors.push_back(path + ": cannot read the configuration: not a regular file");
    return result;
  }
  if (!ec && fs::is_regular_file(status)) {
    const uintmax_t size = fs::file_size(path, ec);
    if (!ec && size > kMaxConfigBytes) {
      ConfigLoadResult result;
      result.errors.push_back(path + ": cannot read the configuration: " +
                              std::to_string(size) + " bytes, at most " +
                              std::to_string(kMaxConfigBytes) + " allowed");
      return result;
    }
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    ConfigLoadResult result;
    result.errors.push_back(path + ": cannot read the configuration: " + std::strerror(errno));
    return result;
  }
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) {
    ConfigLoadResult result;
    result.errors.push_back(path + ": cannot read the configuration: " + std::strerror(errno));
    return result;
  }
  ec.clear();
  fs::path absolute = fs::absolute(path, ec);
  const std::string base_dir = ec ? "" : absolute.parent_path().string();
  return ParseConfig(text.str(), path, base_dir);
}

int ConfigExitStatus(const std::vector<std::string>& errors) {
  return errors.empty() ? 0 : kExitConfigError;
}

json ConfigToJson(const Config& c) {
  json camera;
  camera["source"] = CameraSourceName(c.camera.source);
  if (c.camera.source == CameraConfig::Source::kAravis) {
    const AravisSourceOptions& a = c.camera.aravis;
    camera["id"] = a.camera;
    camera["width"] = a.width;
    camera["height"] = a.height;
    camera["offset_x"] = a.offset_x;
    camera["offset_y"] = a.offset_y;
    camera["pixel_format"] = a.pixel_format;
    // The "keep the camera's value" sentinels are written by leaving the key out.
    if (a.exposure_us > 0) camera["exposure_us"] = a.exposure_us;
    if (a.gain_db >= 0) camera["gain_db"] = a.gain_db;
    if (a.fps > 0) camera["fps"] = a.fps;
    camera["trigger"] = TriggerName(a.trigger);
    camera["bayer_output"] = BayerOutputName(a.bayer_output);
    camera["packet_size_bytes"] = a.packet_size_bytes;
    camera["num_buffers"] = a.num_buffers;
    camera["queue_depth"] = a.queue_depth;
    camera["socket_buffer_bytes"] = a.socket_buffer_bytes;
    camera["use_packet_socket"] = a.use_packet_socket;
    camera["request_resend"] = a.request_resend;
    camera["frame_timeout_s"] = a.frame_timeout_s;
    camera["reconnect_initial_backoff_s"] = a.reconnect_initial_backoff_s;
    camera["reconnect_max_backoff_s"] = a.reconnect_max_backoff_s;
  } else {
    const ReplaySourceOptions& r = c.camera.replay;
    camera["path"] = r.path;
    camera["fps"] = r.fps;
    camera["loop"] = r.loop;
    camera["pacing"] = PacingName(r.pacing);
    camera["bayer_output"] = BayerOutputName(r.bayer_output);
  }
  const CalibrationOptions& o = c.calibration;
  json calibration = {{"method", CalibrationMethodName(o.method)},
                      {"particles", o.particles},
                      {"iterations", o.iterations},
                      {"seed", o.seed},
                      {"alpha_start", o.alpha_start},
                      {"alpha_end", o.alpha_end},
                      {"estimate_skew", o.estimate_skew},
                      {"estimate_k3", o.estimate_k3},
                      {"history_every", o.history_every},
                      {"relinearize_every", o.relinearize_every},
                      {"box_gn_multiple", o.box_gn_multiple},
                      {"box_floor_sigma", o.box_floor_sigma},
                      {"paper_box", o.paper_box},
                      {"paper_views", o.paper_views},
                      {"lm",
                       {{"max_iterations", o.lm.max_iterations},
                        {"function_tolerance", o.lm.function_tolerance},
                        {"parameter_tolerance", o.lm.parameter_tolerance},
                        {"initial_lambda", o.lm.initial_lambda}}},
                      {"outliers", o.outliers},
                      {"gate", o.gate}};
  return {{"camera", camera},
          {"board", c.board},
          {"capture", c.capture},
          {"calibration", calibration},
          {"control",
           {{"socket", c.control.socket},
            {"allow_uids", c.control.allow_uids},
            {"allow_gids", c.control.allow_gids},
            {"max_clients", c.control.max_clients},
            {"max_clients_per_uid", c.control.max_clients_per_uid},
            {"reserved_privileged", c.control.reserved_privileged},
            {"idle_timeout_s", c.control.idle_timeout_s}}},
          {"state_dir", c.state_dir},
          {"state", {{"history_keep", c.state.history_keep}}},
          {"log", {{"level", c.log.level}}},
          {"verify", {{"every_s", c.verify.every_s}, {"views", c.verify.views}}}};
}

}  // namespace calibd
