#include "daemon/config.h"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <sstream>
#include <type_traits>

#include "core/internal/charuco_names.h"
#include "daemon/http_server.h"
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

// A struct with VisitFields() (core/internal/fields.h): a nested section.
template <typename T>
concept HasFields = requires(T& t) {
  VisitFields(t, [](const char*, auto&) {});
};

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
  // Check() that `value` lies in `bound`; returns whether it does.
  bool InBound(const std::string& key, const Bound& bound, double value) const {
    Check(bound.Contains(value), key, bound.Rule());
    return bound.Contains(value);
  }

  // Reads `key` by the type of *out: the getters above, an enum by its name table, a nested
  // struct by its own fields. Leaves *out unchanged and returns false when the key is absent
  // or refused (with an error then).
  bool Read(const std::string& key, bool* out) const { return Bool(key, out); }
  bool Read(const std::string& key, int* out) const { return Int(key, out); }
  bool Read(const std::string& key, uint64_t* out) const { return Uint64(key, out); }
  bool Read(const std::string& key, double* out) const { return Double(key, out); }
  bool Read(const std::string& key, std::string* out) const { return String(key, out); }
  bool Read(const std::string& key, std::vector<int>* out) const {
    std::vector<int64_t> values;
    if (!IntList(key, 0, std::numeric_limits<int>::max(), &values)) return false;
    out->assign(values.begin(), values.end());
    return true;
  }
  // User and group ids: 0xFFFFFFFF is (uid_t)-1, "no user", never a peer.
  bool Read(const std::string& key, std::vector<uint32_t>* out) const {
    std::vector<int64_t> values;
    if (!IntList(key, 0, 4294967294LL, &values)) return false;
    out->assign(values.begin(), values.end());
    return true;
  }
  template <typename E>
  requires std::is_enum_v<E>
  bool Read(const std::string& key, E* out) const {
    std::string text;
    if (!String(key, &text)) return false;
    const auto& names = EnumNamesOf(E{});
    const std::optional<E> parsed = internal::ParseName(names, text);
    if (!parsed) {
      errors_->Add(KeyPath(key), KeyPath(key) + " = " + Literal(*Find(key)) + ": must be one of " +
                                     internal::NameList(names));
      return false;
    }
    *out = *parsed;
    return true;
  }
  template <typename T>
  requires HasFields<T>
  bool Read(const std::string& key, T* out) const {
    const json* object = Object(key);
    if (!object) return false;
    Section(*object, KeyPath(key), errors_).ReadFields(out);
    return true;
  }

  // Rules run on a key right after its value was read (in key order, so every error comes in
  // the order of the keys); a rule returning false restores the value it had before (a
  // refused value never feeds another rule, e.g. reconnect_max_backoff_s >=
  // reconnect_initial_backoff_s in AravisSourceOptions::Validate()).
  using Rules = std::map<std::string, std::function<bool()>>;

  // Reads every field of *out that the object holds, through VisitFields(): keys that are
  // not fields (nor in `extra_keys`, read by the caller) are errors listing the allowed ones,
  // then `required` keys missing, then each field by its type, then its rule.
  template <typename T>
  void ReadFields(T* out, const std::vector<std::string>& extra_keys = {},
                  const std::vector<std::string>& required = {}, const Rules& rules = {}) const {
    std::vector<std::string> allowed = extra_keys;
    VisitFields(*out, [&](const char* key, auto&) { allowed.push_back(key); });
    CheckKeys(allowed);
    for (const std::string& key : required) Required(key);
    VisitFields(*out, [&](const char* key, auto& field) {
      const auto before = field;
      if (!Read(key, &field)) return;
      const auto rule = rules.find(key);
      if (rule != rules.end() && !rule->second()) field = before;
    });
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

const std::vector<std::string> kLogLevels = {"trace", "debug",    "info", "warn",
                                             "error", "critical", "off"};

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

// A struct as JSON through its VisitFields(): the configuration file's form of it.
template <typename T>
json WriteFields(const T& object);

template <typename T>
json WriteValue(const T& value) {
  if constexpr (std::is_enum_v<T>) {
    return internal::NameOf(EnumNamesOf(T{}), value);
  } else if constexpr (HasFields<T>) {
    return WriteFields(value);
  } else {
    return value;
  }
}

template <typename T>
json WriteFields(const T& object) {
  json j = json::object();
  VisitFields(object, [&](const char* key, const auto& field) { j[key] = WriteValue(field); });
  return j;
}

// The `board` object: a chessboard (type absent or "chessboard") or a ChArUco board (type
// "charuco"; every key but layout required). An unknown type is one error: which keys belong
// to the board is then unknown, so nothing else of it is read.
constexpr const char* kBoardTypes[] = {"chessboard", "charuco"};

void ReadBoard(const json& board, Errors* errors, Config* c) {
  const Section s(board, "board", errors);
  std::string type = "chessboard";
  if (s.Has("type")) {
    if (!s.String("type", &type)) return;
    if (type != kBoardTypes[0] && type != kBoardTypes[1]) {
      s.Check(false, "type", "must be one of chessboard, charuco");
      return;
    }
  }
  if (type == "chessboard") {
    s.ReadFields(&c->board, {"type"});
    return;
  }
  CharucoBoardSpec charuco;
  s.ReadFields(&charuco, {"type"},
               {"squares_x", "squares_y", "square_mm", "marker_mm", "dictionary"});
  // The names first, with core's check of a file's names (quoted escaped), then every rule of
  // CharucoBoardSpec::Validate() (its messages name "board.<key>" already) on a key that has
  // no error yet.
  std::string field, message;
  if (s.Has("dictionary") && !errors->Has("board.dictionary") &&
      !internal::CharucoNamesAreKnown(charuco, &field, &message) && field == "dictionary") {
    std::string names;
    for (const ArucoDictionaryInfo& d : ArucoDictionaries()) {
      names += (names.empty() ? "" : ", ") + std::string(d.name);
    }
    errors->Add("board.dictionary", "board.dictionary = " + message + "; one of " + names);
  }
  CharucoBoardSpec names_checked = charuco;
  names_checked.dictionary = "DICT_5X5_1000";  // the layout's check does not hide behind it
  if (s.Has("layout") && !errors->Has("board.layout") &&
      !internal::CharucoNamesAreKnown(names_checked, &field, &message) && field == "layout") {
    errors->Add("board.layout", "board.layout = " + message);
  }
  bool valid = true;
  for (const std::string& e : charuco.Validate()) {
    valid = false;
    std::string key = e.substr(0, e.find_first_of(" :"));
    if (errors->Has(key)) continue;
    errors->Add(key, e);
  }
  for (const char* key : {"squares_x", "squares_y", "square_mm", "marker_mm", "dictionary"}) {
    if (errors->Has(std::string("board.") + key)) valid = false;
  }
  if (!valid) return;
  c->charuco = charuco;
  c->board = charuco.ChessboardEquivalent();
}

}  // namespace

const char* BoardTypeName(const Config& config) {
  return config.charuco ? kBoardTypes[1] : kBoardTypes[0];
}

const char* CameraSourceName(CameraConfig::Source source) {
  return internal::NameOf(kCameraSourceNames, source, "replay");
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
    const bool type_ok = d.is_boolean()          ? value.is_boolean()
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

// The configuration file's name without its extension, as a topic level: MQTT's wildcards
// and separators, control characters and spaces become '_' ("/etc/calibd/cam0.json": "cam0").
static std::string InstanceName(const std::string& path) {
  std::string stem = fs::path(path).stem().string();
  if (stem.empty()) return "calibd";
  for (char& ch : stem) {
    if (ch == '+' || ch == '#' || ch == '/' || static_cast<unsigned char>(ch) <= 32) ch = '_';
  }
  return stem;
}

std::string MqttTopicPrefixProblem(const std::string& prefix) {
  if (prefix.empty()) return "must not be empty";
  if (prefix.size() > 200) return "must be at most 200 bytes";
  if (prefix.front() == '/' || prefix.back() == '/') return "must not begin or end with '/'";
  if (prefix.find("//") != std::string::npos) return "must not have an empty level ('//')";
  for (const char ch : prefix) {
    if (ch == '+' || ch == '#') return "must not hold the wildcards '+' or '#'";
    if (static_cast<unsigned char>(ch) < 32 || ch == 127) return "must not hold control characters";
  }
  if (prefix.front() == '$') return "must not begin with '$' (the broker's own topics)";
  return "";
}

ConfigLoadResult ParseConfig(const std::string& text, const std::string& name,
                             const std::string& base_dir) {
  ConfigLoadResult result;
  Config& c = result.config;
  c.camera.replay.pacing = ReplaySourceOptions::Pacing::kFixedRate;
  c.instance = InstanceName(name);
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
                 "log", "verify", "http", "mqtt"});

  top.Required("camera");
  if (const json* camera = top.Object("camera")) {
    const Section s(*camera, "camera", &errors);
    s.Required("source");
    if (s.Read("source", &c.camera.source)) {
      if (c.camera.source == CameraConfig::Source::kAravis) {
        AravisSourceOptions& o = c.camera.aravis;
        // The drivers read <= 0 (< 0 for gain) as "keep the camera's value"; in a config that
        // is written by leaving the key out, so a given value must be a real one.
        s.ReadFields(
            &o, {"source"}, {"id"},
            {{"exposure_us",
              [&] { return s.InBound("exposure_us", kExposureBound, o.exposure_us); }},
             {"gain_db",
              [&] {
                s.Check(o.gain_db >= 0, "gain_db", "must be >= 0");
                return true;
              }},
             {"fps", [&] { return s.InBound("fps", kFpsBound, o.fps); }},
             {"frame_timeout_s",
              [&] { return s.InBound("frame_timeout_s", kFrameTimeoutBound, o.frame_timeout_s); }},
             {"reconnect_initial_backoff_s",
              [&] {
                return s.InBound("reconnect_initial_backoff_s", kBackoffBound,
                                 o.reconnect_initial_backoff_s);
              }},
             {"reconnect_max_backoff_s", [&] {
                return s.InBound("reconnect_max_backoff_s", kBackoffBound,
                                 o.reconnect_max_backoff_s);
              }}});
        AddValidateErrors(o.Validate(), "", "camera.", {{"camera", "id"}}, root, &errors);
      } else {
        ReplaySourceOptions& o = c.camera.replay;
        s.ReadFields(&o, {"source"}, {"path"},
                     {{"path",
                       [&] {
                         s.Check(!o.path.empty(), "path",
                                 "must name a folder of images or a manifest");
                         return true;
                       }},
                      {"fps", [&] { return s.InBound("fps", kFpsBound, o.fps); }}});
        o.path = Resolve(o.path, base_dir);
        AddValidateErrors(o.Validate(), "replay.", "camera.", {}, root, &errors);
      }
    }
  }

  if (const json* board = top.Object("board")) ReadBoard(*board, &errors, &c);
  if (!c.charuco) AddValidateErrors(c.board.Validate(), "board.", "board.", {}, root, &errors);

  if (const json* capture = top.Object("capture")) {
    c.capture = *capture;
    for (const std::string& e : ParseCaptureOptions(*capture, &c.capture_options)) {
      errors.Add("capture", e);
    }
  }

  if (const json* calibration = top.Object("calibration")) {
    // "model": "auto" (the default) chooses the lens model by evidence (core/model_selection.h);
    // a model's name fits that model (CalibrationOptions::model). The paper method fits the
    // seed's opencv5 only, so without a model it fits that, and "auto" with it is refused.
    json fields = *calibration;
    const auto model = fields.find("model");
    const bool paper = fields.contains("method") && fields["method"] == "paper";
    if (model == fields.end()) {
      c.select_model = !paper;
    } else if (*model == "auto") {
      c.select_model = true;
      if (paper) {
        errors.Add("calibration.model",
                   "calibration.model = \"auto\": the paper method fits the seed's opencv5 "
                   "only; choose lm, qpso or hybrid to select a model");
      }
      fields.erase(model);
    } else if (!model->is_string() || !ParseLensModel(model->get<std::string>())) {
      errors.Add("calibration.model", "calibration.model = " + Literal(*model) +
                                          ": must be one of auto, " +
                                          internal::NameList(kLensModelNames));
      fields.erase(model);
    } else {
      c.select_model = false;
    }
    Section(fields, "calibration", &errors).ReadFields(&c.calibration);
  }
  AddValidateErrors(c.calibration.Validate(), "calibration.", "calibration.", {}, root, &errors);

  top.Required("control");
  if (const json* control = top.Object("control")) {
    const Section s(*control, "control", &errors);
    ControlConfig& o = c.control;
    // Each connection costs a descriptor and up to 1 MiB of queued output: 4096 is far more
    // than a camera's operators need and still bounded.
    constexpr int kMaxClients = 4096;
    const std::string clients_range = "must be in [1, " + std::to_string(kMaxClients) + "]";
    // Absent (the default) or a valid value: the reserve is checked against it.
    bool max_clients_ok = !s.Has("max_clients");
    s.ReadFields(
        &o, {}, {"socket"},
        {{"socket",
          [&] {
            o.socket = Resolve(o.socket, base_dir);
            if (o.socket.empty()) {
              s.Check(false, "socket", "must name a socket path");
            } else if (o.socket.size() >= 108) {
              errors.Add("control.socket", "control.socket = \"" + o.socket +
                                               "\": " + std::to_string(o.socket.size()) +
                                               " bytes (resolved), must be at most 107 "
                                               "(sockaddr_un.sun_path)");
            }
            return true;
          }},
         {"max_clients",
          [&] {
            max_clients_ok = o.max_clients >= 1 && o.max_clients <= kMaxClients;
            s.Check(max_clients_ok, "max_clients", clients_range);
            return true;
          }},
         {"max_clients_per_uid",
          [&] {
            s.Check(o.max_clients_per_uid >= 1 && o.max_clients_per_uid <= kMaxClients,
                    "max_clients_per_uid", clients_range);
            return true;
          }},
         {"reserved_privileged",
          [&] {
            if (o.reserved_privileged < 0 || o.reserved_privileged >= kMaxClients) {
              s.Check(false, "reserved_privileged",
                      "must be in [0, " + std::to_string(kMaxClients - 1) + "]");
            } else if (max_clients_ok && o.reserved_privileged >= o.max_clients) {
              s.Check(
                  false, "reserved_privileged",
                  "must be in [0, control.max_clients - 1 = " + std::to_string(o.max_clients - 1) +
                      "]: at least one connection must stay open to unprivileged peers");
            }
            return true;
          }},
         {"idle_timeout_s", [&] {
            s.Check(o.idle_timeout_s >= 0.0 && o.idle_timeout_s <= 86400.0, "idle_timeout_s",
                    "must be in [0, 86400] (0 = never)");
            return true;
          }}});
    if (max_clients_ok && !s.Has("reserved_privileged") && o.reserved_privileged >= o.max_clients) {
      s.Check(false, "max_clients",
              "the default control.reserved_privileged (" + std::to_string(o.reserved_privileged) +
                  ") must be smaller: set control.reserved_privileged too");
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
    s.ReadFields(&c.state, {}, {}, {{"history_keep", [&] {
                                       s.Check(c.state.history_keep >= kMinHistoryKeep &&
                                                   c.state.history_keep <= kMaxHistoryKeep,
                                               "history_keep",
                                               "must be in [" + std::to_string(kMinHistoryKeep) +
                                                   ", " + std::to_string(kMaxHistoryKeep) +
                                                   "] (calibrations kept in history)");
                                       return true;
                                     }}});
  }

  if (const json* log = top.Object("log")) {
    const Section s(*log, "log", &errors);
    s.ReadFields(&c.log, {}, {},
                 {{"level", [&] {
                     const bool known = std::find(kLogLevels.begin(), kLogLevels.end(),
                                                  c.log.level) != kLogLevels.end();
                     s.Check(known, "level", "must be one of " + JoinList(kLogLevels));
                     return known;
                   }}});
  }

  if (const json* verify = top.Object("verify")) {
    const Section s(*verify, "verify", &errors);
    s.ReadFields(
        &c.verify, {}, {},
        {{"every_s", [&] { return s.InBound("every_s", kVerifyEveryBound, c.verify.every_s); }},
         {"views", [&] {
            s.Check(c.verify.views >= 1 && c.verify.views <= 50, "views", "must be in [1, 50]");
            return true;
          }}});
  }

  if (const json* http = top.Object("http")) {
    const Section s(*http, "http", &errors);
    HttpConfig& h = c.http;
    s.ReadFields(&h, {}, {"listen"},
                 {{"listen",
                   [&] {
                     HttpListenAddress address;
                     std::string why;
                     if (!ParseHttpListenAddress(h.listen, &address, &why)) {
                       errors.Add("http.listen", "http.listen = " + why);
                       return false;
                     }
                     return true;
                   }},
                  {"max_connections",
                   [&] {
                     const bool ok = h.max_connections >= 1 && h.max_connections <= 1024;
                     s.Check(ok, "max_connections", "must be in [1, 1024]");
                     return ok;
                   }},
                  {"max_connections_per_address",
                   [&] {
                     const bool ok = h.max_connections_per_address >= 1 &&
                                     h.max_connections_per_address <= h.max_connections;
                     s.Check(ok, "max_connections_per_address",
                             "must be in [1, http.max_connections = " +
                                 std::to_string(h.max_connections) + "]");
                     return ok;
                   }},
                  {"max_subscribers",
                   [&] {
                     s.Check(h.max_subscribers >= 1 && h.max_subscribers <= 256, "max_subscribers",
                             "must be in [1, 256]");
                     return true;
                   }},
                  {"connection_timeout_s", [&] {
                     s.Check(h.connection_timeout_s >= 1 && h.connection_timeout_s <= 3600,
                             "connection_timeout_s", "must be in [1, 3600]");
                     return true;
                   }}});
  }

  if (const json* mqtt = top.Object("mqtt")) {
    const Section s(*mqtt, "mqtt", &errors);
    MqttConfig& m = c.mqtt;
    s.ReadFields(
        &m, {}, {"host"},
        {{"host",
          [&] {
            // A name or an address, no scheme or port ("tcp://" and ":1883" belong elsewhere).
            const bool ok = !m.host.empty() && m.host.size() <= 253 &&
                            m.host.find_first_of(" /:@\t\r\n") == std::string::npos;
            s.Check(ok, "host", "must be a host name or an IPv4 address, without a scheme or port");
            return ok;
          }},
         {"port",
          [&] {
            s.Check(m.port >= 1 && m.port <= 65535, "port", "must be in [1, 65535]");
            return true;
          }},
         {"client_id",
          [&] {
            // MQTT 3.1.1 allows 23 bytes at least; brokers take longer ones, but not control
            // characters.
            const bool ok = !m.client_id.empty() && m.client_id.size() <= 128 &&
                            std::none_of(m.client_id.begin(), m.client_id.end(), [](char ch) {
                              return static_cast<unsigned char>(ch) < 32;
                            });
            s.Check(ok, "client_id", "must be 1 to 128 printable characters");
            return ok;
          }},
         {"topic_prefix",
          [&] {
            const std::string why = MqttTopicPrefixProblem(m.topic_prefix);
            s.Check(why.empty(), "topic_prefix", why);
            return why.empty();
          }},
         {"password_file",
          [&] {
            m.password_file = Resolve(m.password_file, base_dir);
            return true;
          }},
         {"tls",
          [&] {
            m.tls.ca_file = m.tls.ca_file.empty() ? "" : Resolve(m.tls.ca_file, base_dir);
            m.tls.cert_file = m.tls.cert_file.empty() ? "" : Resolve(m.tls.cert_file, base_dir);
            m.tls.key_file = m.tls.key_file.empty() ? "" : Resolve(m.tls.key_file, base_dir);
            bool ok = true;
            if (m.tls.ca_file.empty()) {
              errors.Add("mqtt.tls.ca_file",
                         "mqtt.tls.ca_file: required key missing (TLS needs "
                         "the broker's certificate authority)");
              ok = false;
            }
            if (m.tls.cert_file.empty() != m.tls.key_file.empty()) {
              const char* missing = m.tls.cert_file.empty() ? "cert_file" : "key_file";
              errors.Add(std::string("mqtt.tls.") + missing,
                         std::string("mqtt.tls.") + missing + ": required with mqtt.tls." +
                             (m.tls.cert_file.empty() ? "key_file" : "cert_file") +
                             " (a client certificate and its key go together)");
              ok = false;
            }
            return ok;
          }},
         {"keepalive_s",
          [&] {
            s.Check(m.keepalive_s >= 5 && m.keepalive_s <= 3600, "keepalive_s",
                    "must be in [5, 3600]");
            return true;
          }},
         {"qos",
          [&] {
            s.Check(m.qos >= 0 && m.qos <= 2, "qos", "must be 0, 1 or 2");
            return true;
          }},
         {"status_every_s", [&] {
            s.Check(m.status_every_s >= 1.0 && m.status_every_s <= 3600.0, "status_every_s",
                    "must be in [1, 3600]");
            return true;
          }}});
    if (s.Has("username") != s.Has("password_file")) {
      const char* given = s.Has("username") ? "username" : "password_file";
      const char* missing = s.Has("username") ? "password_file" : "username";
      errors.Add(std::string("mqtt.") + missing,
                 std::string("mqtt.") + missing + ": required with mqtt." + given);
    }
    // The defaults name the instance, so that four daemons on one broker do not collide.
    if (m.client_id.empty()) m.client_id = "calibd-" + c.instance;
    if (m.topic_prefix.empty()) m.topic_prefix = "calibd/" + c.instance;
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
      result.errors.push_back(path + ": cannot read the configuration: " + std::to_string(size) +
                              " bytes, at most " + std::to_string(kMaxConfigBytes) + " allowed");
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

// The config's form of a ChArUco board: its type and every key.
static json CharucoBoardJson(const CharucoBoardSpec& charuco) {
  json j = WriteFields(charuco);
  j["type"] = "charuco";
  return j;
}

// The `calibration` object as the file writes it: "model" is "auto" when the model is chosen.
json CalibrationJson(const Config& c) {
  json j = WriteFields(c.calibration);
  if (c.select_model) j["model"] = "auto";
  return j;
}

json ConfigToJson(const Config& c) {
  json camera;
  if (c.camera.source == CameraConfig::Source::kAravis) {
    const AravisSourceOptions& a = c.camera.aravis;
    camera = WriteFields(a);
    // The "keep the camera's value" sentinels are written by leaving the key out.
    if (!(a.exposure_us > 0)) camera.erase("exposure_us");
    if (!(a.gain_db >= 0)) camera.erase("gain_db");
    if (!(a.fps > 0)) camera.erase("fps");
  } else {
    camera = WriteFields(c.camera.replay);
  }
  camera["source"] = CameraSourceName(c.camera.source);
  json out = {{"camera", camera},
              {"board", c.charuco ? CharucoBoardJson(*c.charuco) : WriteFields(c.board)},
              {"capture", c.capture},
              {"calibration", CalibrationJson(c)},
              {"control", WriteFields(c.control)},
              {"state_dir", c.state_dir},
              {"state", WriteFields(c.state)},
              {"log", WriteFields(c.log)},
              {"verify", WriteFields(c.verify)}};
  if (!c.http.listen.empty()) out["http"] = WriteFields(c.http);  // absent: off
  if (!c.mqtt.host.empty()) {
    out["mqtt"] = WriteFields(c.mqtt);
    if (c.mqtt.tls.ca_file.empty()) out["mqtt"].erase("tls");
  }
  return out;
}

}  // namespace calibd
