#include "daemon/state_store.h"

#include <dirent.h>
#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <map>
#include <mutex>
#include <set>
#include <system_error>
#include <utility>

#include "core/calibration_document.h"
#include "core/capture_scheduler.h"
#include "runtime/atomic_file.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

constexpr mode_t kDirMode = 0750;
constexpr char kHistory[] = "history";
constexpr char kActive[] = "active";
constexpr char kActiveTmpPrefix[] = "active.tmp-";
constexpr char kJsonName[] = "calibration.json";
constexpr char kYamlName[] = "calibration.yaml";
constexpr char kMarkerName[] = "complete";
constexpr char kIndexName[] = "index.json";
constexpr char kIndexSchema[] = "calibd.history_index/1";
constexpr char kTrendSchema[] = "calibd.verification_trend/1";
constexpr char kCorruptSuffix[] = ".corrupt-";
constexpr char kDamagedSuffix[] = ".damaged-";

std::string SysError(const std::string& what, const std::string& path, int err = errno) {
  return what + " '" + path + "': " + std::strerror(err);
}

std::string Join(const std::string& a, const std::string& b) { return a + "/" + b; }

bool FsyncDir(const std::string& path, std::string* error) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) {
    *error = SysError("cannot open", path);
    return false;
  }
  const bool ok = ::fsync(fd) == 0;
  if (!ok) *error = SysError("cannot fsync", path);
  ::close(fd);
  return ok;
}

// A file's size and modification time, as the history index records them.
struct FileStamp {
  uint64_t bytes = 0;
  int64_t mtime_ns = 0;
  bool operator==(const FileStamp&) const = default;
};

FileStamp StampOf(const struct stat& st) {
  return {static_cast<uint64_t>(st.st_size),
          static_cast<int64_t>(st.st_mtim.tv_sec) * 1000000000 + st.st_mtim.tv_nsec};
}

std::optional<FileStamp> StatFile(const std::string& path) {
  struct stat st;
  if (::stat(path.c_str(), &st) != 0 || !S_ISREG(st.st_mode)) return std::nullopt;
  return StampOf(st);
}

enum class ReadStatus { kOk, kMissing, kTooLarge, kError };

// Reads at most `limit` bytes of the regular file `path`. kTooLarge sets *size to the size
// found (the file's, or more than `limit` when it grew while read). Never blocks on a FIFO
// (O_NONBLOCK), never reads a device.
ReadStatus ReadFileBounded(const std::string& path, size_t limit, std::string* content,
                           FileStamp* stamp, uint64_t* size, std::string* error) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK);
  if (fd < 0) {
    if (errno == ENOENT) return ReadStatus::kMissing;
    *error = SysError("cannot open", path);
    return ReadStatus::kError;
  }
  struct stat st;
  if (::fstat(fd, &st) != 0) {
    *error = SysError("cannot stat", path);
    ::close(fd);
    return ReadStatus::kError;
  }
  if (!S_ISREG(st.st_mode)) {
    *error = S_ISDIR(st.st_mode) ? SysError("cannot read", path, EISDIR)
                                 : "cannot read '" + path + "': not a regular file";
    ::close(fd);
    return ReadStatus::kError;
  }
  if (stamp != nullptr) *stamp = StampOf(st);
  if (static_cast<uint64_t>(st.st_size) > limit) {
    *size = static_cast<uint64_t>(st.st_size);
    ::close(fd);
    return ReadStatus::kTooLarge;
  }
  content->clear();
  content->reserve(static_cast<size_t>(st.st_size));
  char buffer[64 * 1024];
  for (;;) {
    const ssize_t n = ::read(fd, buffer, sizeof buffer);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      *error = SysError("cannot read", path);
      ::close(fd);
      return ReadStatus::kError;
    }
    if (n == 0) break;
    if (content->size() + static_cast<size_t>(n) > limit) {  // it grew while we read
      *size = content->size() + static_cast<uint64_t>(n);
      ::close(fd);
      return ReadStatus::kTooLarge;
    }
    content->append(buffer, static_cast<size_t>(n));
  }
  ::close(fd);
  return ReadStatus::kOk;
}

std::string TooLarge(const std::string& path, uint64_t size, size_t limit, const char* kind) {
  return "'" + path + "' is " + std::to_string(size) + " bytes, over the limit of " +
         std::to_string(limit) + " bytes for " + kind;
}

// nlohmann throws parse_error for bad syntax and out_of_range (406) for a number beyond a
// double's range; both mean "not our JSON". The message quotes the file's bytes: escaped.
bool ParseJson(const std::string& text, const std::string& path, json* out, std::string* error) {
  try {
    *out = json::parse(text);
    return true;
  } catch (const json::exception& e) {
    *error = "'" + path + "' is not valid JSON: " + JsonParseErrorForMessage(e.what());
    return false;
  }
}

// dump() throws type_error.316 for a string that is not UTF-8.
bool DumpJson(const json& value, int indent, const std::string& path, std::string* out,
              std::string* error) {
  try {
    *out = value.dump(indent);
    out->push_back('\n');
    return true;
  } catch (const json::exception& e) {
    *error = "cannot serialize the JSON for '" + path + "': " + e.what();
    return false;
  }
}

// "20261213T181500.123Z" (compact, for ids and file names) or "2026-12-13T18:15:00.123Z".
std::string FormatUtc(std::chrono::system_clock::time_point t, bool compact) {
  const auto ms = std::chrono::floor<std::chrono::milliseconds>(t.time_since_epoch()).count();
  const std::time_t seconds = static_cast<std::time_t>(ms >= 0 ? ms / 1000 : (ms - 999) / 1000);
  const int millis = static_cast<int>(ms - static_cast<long long>(seconds) * 1000);
  std::tm tm{};
  ::gmtime_r(&seconds, &tm);
  char text[40];
  std::strftime(text, sizeof text, compact ? "%Y%m%dT%H%M%S" : "%Y-%m-%dT%H:%M:%S", &tm);
  char out[48];
  std::snprintf(out, sizeof out, "%s.%03dZ", text, millis);
  return out;
}

// An id: "YYYYMMDDTHHMMSS.mmmZ" optionally followed by "-<n>" (n >= 1, no leading zero).
struct ParsedId {
  std::string stamp;
  long suffix = 0;  // 0 = none
};

std::optional<ParsedId> ParseId(const std::string& id) {
  constexpr size_t kStampSize = 20;  // "20261213T181500.123Z"
  if (id.size() < kStampSize) return std::nullopt;
  for (size_t i = 0; i < kStampSize; ++i) {
    const char c = id[i];
    const bool ok = i == 8    ? c == 'T'
                    : i == 15 ? c == '.'
                    : i == 19 ? c == 'Z'
                              : (c >= '0' && c <= '9');
    if (!ok) return std::nullopt;
  }
  ParsedId parsed{id.substr(0, kStampSize), 0};
  if (id.size() == kStampSize) return parsed;
  if (id[kStampSize] != '-' || id.size() == kStampSize + 1 || id[kStampSize + 1] == '0' ||
      id.size() > kStampSize + 10) {
    return std::nullopt;
  }
  for (size_t i = kStampSize + 1; i < id.size(); ++i) {
    if (id[i] < '0' || id[i] > '9') return std::nullopt;
    parsed.suffix = parsed.suffix * 10 + (id[i] - '0');
  }
  return parsed;
}

// Activation order: by stamp, then by suffix (numerically: "-10" after "-9").
bool IdBefore(const ParsedId& a, const ParsedId& b) {
  return a.stamp != b.stamp ? a.stamp < b.stamp : a.suffix < b.suffix;
}

std::string MakeId(const ParsedId& p) {
  return p.suffix == 0 ? p.stamp : p.stamp + "-" + std::to_string(p.suffix);
}

bool IsAtomicFileTemporary(const std::string& name) {
  return name.size() > 1 && name[0] == '.' && name.find(".tmp-") != std::string::npos;
}

// [A-Za-z0-9._-]+, not starting with '.': names a file inside a folder, never outside it.
bool IsPlainFileName(const std::string& name) {
  return !name.empty() && name[0] != '.' && std::all_of(name.begin(), name.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-';
  });
}

bool Exists(const std::string& path) {
  struct stat st;
  return ::lstat(path.c_str(), &st) == 0;
}

// Names in a folder, without "." and "..".
bool ListDir(const std::string& path, std::vector<std::string>* names, std::string* error) {
  names->clear();
  DIR* d = ::opendir(path.c_str());
  if (d == nullptr) {
    *error = SysError("cannot list", path);
    return false;
  }
  errno = 0;
  while (const dirent* e = ::readdir(d)) {
    const std::string name = e->d_name;
    if (name != "." && name != "..") names->push_back(name);
    errno = 0;
  }
  const int err = errno;
  ::closedir(d);
  if (err != 0) {
    *error = SysError("cannot list", path, err);
    return false;
  }
  return true;
}

// mkdir -p with mode 0750 for the folders it creates.
bool MakeDirs(const std::string& dir, std::string* error) {
  std::string prefix;
  size_t pos = 0;
  while (pos <= dir.size()) {
    size_t next = dir.find('/', pos);
    if (next == std::string::npos) next = dir.size();
    prefix = dir.substr(0, next);
    pos = next + 1;
    if (prefix.empty() || prefix == "." || prefix == "..") continue;
    if (::mkdir(prefix.c_str(), kDirMode) == 0 || errno == EEXIST) continue;
    *error = SysError("cannot create the state directory", prefix);
    return false;
  }
  return true;
}

// The id `active` names, read from its link target "history/<id>". nullopt + empty error: no
// link.
std::optional<std::string> ReadActiveLink(const std::string& link, std::string* error) {
  error->clear();
  struct stat st;
  if (::lstat(link.c_str(), &st) != 0) {
    if (errno != ENOENT) *error = SysError("cannot stat", link);
    return std::nullopt;
  }
  if (!S_ISLNK(st.st_mode)) {
    *error = "'" + link + "' is not a symlink (it must link to history/<id>)";
    return std::nullopt;
  }
  char target[4096];
  const ssize_t n = ::readlink(link.c_str(), target, sizeof target - 1);
  if (n < 0) {
    *error = SysError("cannot read the symlink", link);
    return std::nullopt;
  }
  const std::string t(target, static_cast<size_t>(n));
  const std::string prefix = std::string(kHistory) + "/";
  if (t.rfind(prefix, 0) != 0 || !ParseId(t.substr(prefix.size()))) {
    *error = "'" + link + "' links to '" + t + "', not to history/<id>";
    return std::nullopt;
  }
  return t.substr(prefix.size());
}

std::string YamlIdLine(const std::string& id) { return "# calibd calibration id: " + id + "\n"; }

bool CheckCalibrationDocument(const json& j, std::string* error) {
  CalibrationDocument doc;
  return CalibrationDocumentFromJson(j, &doc, error);
}

bool CheckSessionDocument(const json& j, std::string* error) {
  std::string why;
  if (CaptureScheduler::FromSessionJson(j, &why)) return true;
  constexpr std::string_view kPrefix = "capture session: ";
  *error = why.rfind(kPrefix, 0) == 0 ? why.substr(kPrefix.size()) : why;
  return false;
}

std::string Found(const json& parent, const char* key) {
  const auto it = parent.find(key);
  return it == parent.end() ? std::string("nothing") : JsonForMessage(*it);
}

// parent[key], when present, satisfies `is`; else false with *error naming path.key.
bool OptionalIs(const json& parent, const char* key, bool (json::*is)() const noexcept,
                const char* expected, const std::string& path, std::string* error) {
  const auto it = parent.find(key);
  if (it == parent.end() || ((*it).*is)()) return true;
  *error = path + "." + key + ": expected " + expected + ", got " + JsonForMessage(*it);
  return false;
}

// The body of a versioned list file: j must be an object whose "schema" is `schema` and whose
// `list_key` is an array; that array, or nullptr with *error naming what was wrong.
const json* SchemaList(const json& j, const char* schema, const char* list_key,
                       std::string* error) {
  if (!j.is_object()) {
    *error = "expected a JSON object, got " + JsonForMessage(j);
    return nullptr;
  }
  if (!j.contains("schema") || j["schema"] != schema) {
    *error = std::string("schema: must be \"") + schema + "\", got " + Found(j, "schema");
    return nullptr;
  }
  const auto list = j.find(list_key);
  if (list == j.end() || !list->is_array()) {
    *error = std::string(list_key) + ": expected an array, got " + Found(j, list_key);
    return nullptr;
  }
  return &*list;
}

// The trend's summaries, with their known fields only (see LoadVerificationTrend).
bool ParseVerificationTrend(const json& j, std::vector<json>* out, std::string* error) {
  out->clear();
  const json* list = SchemaList(j, kTrendSchema, "verifications", error);
  if (list == nullptr) return false;
  for (size_t i = 0; i < list->size(); ++i) {
    const json& v = (*list)[i];
    const std::string path = "verifications[" + std::to_string(i) + "]";
    if (!v.is_object()) {
      *error = path + ": expected an object, got " + JsonForMessage(v);
      return false;
    }
    json entry = json::object();
    if (const auto verdict = v.find("verdict"); verdict != v.end()) {
      if (!verdict->is_string() && !verdict->is_null()) {
        *error = path + ".verdict: expected a string or null, got " + JsonForMessage(*verdict);
        return false;
      }
      entry["verdict"] = *verdict;
    }
    for (const char* key : {"verified_at", "calibration_id", "error", "trigger"}) {
      if (!OptionalIs(v, key, &json::is_string, "a string", path, error)) return false;
      if (v.contains(key)) entry[key] = v[key];
    }
    if (!OptionalIs(v, "reasons", &json::is_array, "an array", path, error)) return false;
    if (v.contains("reasons")) entry["reasons"] = v["reasons"];
    if (!OptionalIs(v, "views", &json::is_number_integer, "an integer", path, error)) {
      return false;
    }
    if (v.contains("views")) entry["views"] = v["views"];
    for (const char* key :
         {"residual_rms_px", "residual_ratio", "significance_sigma", "projection_rms_px"}) {
      if (!OptionalIs(v, key, &json::is_number, "a number", path, error)) return false;
      if (v.contains(key)) entry[key] = v[key];
    }
    out->push_back(std::move(entry));
  }
  return true;
}

// One intact calibration as the index holds it.
struct IndexEntry {
  ActivationRecord record;  // record.active is not kept here (see Shared::active_id)
  FileStamp json_stamp;
  FileStamp yaml_stamp;
};

json IndexToJson(const std::vector<IndexEntry>& entries) {
  json list = json::array();
  for (const auto& e : entries) {
    const ActivationRecord& r = e.record;
    list.push_back({{"id", r.id},
                    {"activated_at", r.activated_at},
                    {"rms_px", r.rms_px ? json(*r.rms_px) : json(nullptr)},
                    {"verdict", r.verdict},
                    {"json_bytes", e.json_stamp.bytes},
                    {"json_mtime_ns", e.json_stamp.mtime_ns},
                    {"yaml_bytes", e.yaml_stamp.bytes},
                    {"yaml_mtime_ns", e.yaml_stamp.mtime_ns}});
  }
  return {{"schema", kIndexSchema}, {"entries", list}};
}

bool ReadStamp(const json& e, const std::string& path, const char* bytes_key, const char* mtime_key,
               FileStamp* stamp, std::string* error) {
  const auto b = e.find(bytes_key);
  if (b == e.end() || !b->is_number_unsigned()) {
    *error = path + "." + bytes_key + ": expected an integer >= 0, got " + Found(e, bytes_key);
    return false;
  }
  const auto m = e.find(mtime_key);
  if (m == e.end() || !m->is_number_integer() ||
      (m->is_number_unsigned() && m->get<uint64_t>() > uint64_t{INT64_MAX})) {
    *error = path + "." + mtime_key + ": expected an integer, got " + Found(e, mtime_key);
    return false;
  }
  stamp->bytes = b->get<uint64_t>();
  stamp->mtime_ns = m->get<int64_t>();
  return true;
}

// The index file's entries; false with *error naming the field. Every id is an id, once.
bool ParseHistoryIndex(const json& j, std::vector<IndexEntry>* out, std::string* error) {
  out->clear();
  const json* list = SchemaList(j, kIndexSchema, "entries", error);
  if (list == nullptr) return false;
  std::set<std::string> seen;
  for (size_t i = 0; i < list->size(); ++i) {
    const json& e = (*list)[i];
    const std::string path = "entries[" + std::to_string(i) + "]";
    if (!e.is_object()) {
      *error = path + ": expected an object, got " + JsonForMessage(e);
      return false;
    }
    IndexEntry entry;
    const auto id = e.find("id");
    if (id == e.end() || !id->is_string() || !ParseId(id->get<std::string>())) {
      *error = path + ".id: expected a calibration id, got " + Found(e, "id");
      return false;
    }
    entry.record.id = id->get<std::string>();
    if (!seen.insert(entry.record.id).second) {
      *error = path + ".id: \"" + entry.record.id + "\" is listed twice";
      return false;
    }
    const auto at = e.find("activated_at");
    if (at == e.end() || !at->is_string()) {
      *error = path + ".activated_at: expected a string, got " + Found(e, "activated_at");
      return false;
    }
    entry.record.activated_at = at->get<std::string>();
    const auto rms = e.find("rms_px");
    if (rms == e.end() || !(rms->is_number() || rms->is_null())) {
      *error = path + ".rms_px: expected a number or null, got " + Found(e, "rms_px");
      return false;
    }
    if (rms->is_number()) entry.record.rms_px = rms->get<double>();
    const auto verdict = e.find("verdict");
    if (verdict == e.end() || !(verdict->is_string() || verdict->is_null())) {
      *error = path + ".verdict: expected a string or null, got " + Found(e, "verdict");
      return false;
    }
    entry.record.verdict = *verdict;
    if (!ReadStamp(e, path, "json_bytes", "json_mtime_ns", &entry.json_stamp, error) ||
        !ReadStamp(e, path, "yaml_bytes", "yaml_mtime_ns", &entry.yaml_stamp, error)) {
      return false;
    }
    out->push_back(std::move(entry));
  }
  return true;
}

// A full check of history/<id>: its marker, calibration.json (within its limit, through the
// codec, carrying the id) and calibration.yaml (within its limit, ending with its id line).
// Its index entry, or nullopt with *error naming the file and what is wrong. *document gets
// the JSON and *typed the codec's reading of it, each when not null.
std::optional<IndexEntry> CheckFolder(const std::string& history, const std::string& id,
                                      json* document, std::string* error,
                                      CalibrationDocument* typed = nullptr) {
  const std::string folder = Join(history, id);
  if (!Exists(Join(folder, kMarkerName))) {
    *error = "'" + folder + "' has no '" + kMarkerName + "' marker";
    return std::nullopt;
  }
  IndexEntry entry;
  const std::string json_path = Join(folder, kJsonName);
  std::string text;
  uint64_t size = 0;
  switch (ReadFileBounded(json_path, kMaxCalibrationJsonBytes, &text, &entry.json_stamp, &size,
                          error)) {
    case ReadStatus::kMissing:
      *error = "'" + json_path + "' is missing";
      return std::nullopt;
    case ReadStatus::kTooLarge:
      *error = TooLarge(json_path, size, kMaxCalibrationJsonBytes, "a calibration");
      return std::nullopt;
    case ReadStatus::kError:
      return std::nullopt;
    case ReadStatus::kOk:
      break;
  }
  json value;
  if (!ParseJson(text, json_path, &value, error)) return std::nullopt;
  std::string why;
  CalibrationDocument checked;
  if (!CalibrationDocumentFromJson(value, typed != nullptr ? typed : &checked, &why)) {
    *error = "'" + json_path + "' is not a calibration: " + why;
    return std::nullopt;
  }
  if (value["id"] != id) {  // the codec checked: an object, "id" a string when present
    *error = "'" + json_path + "' does not carry \"id\": \"" + id + "\"";
    return std::nullopt;
  }
  const std::string yaml_path = Join(folder, kYamlName);
  switch (ReadFileBounded(yaml_path, kMaxCalibrationYamlBytes, &text, &entry.yaml_stamp, &size,
                          error)) {
    case ReadStatus::kMissing:
      *error = "'" + yaml_path + "' is missing";
      return std::nullopt;
    case ReadStatus::kTooLarge:
      *error = TooLarge(yaml_path, size, kMaxCalibrationYamlBytes, "a calibration YAML");
      return std::nullopt;
    case ReadStatus::kError:
      return std::nullopt;
    case ReadStatus::kOk:
      break;
  }
  const std::string line = YamlIdLine(id);
  if (text.size() < line.size() || text.compare(text.size() - line.size(), line.size(), line)) {
    *error = "'" + yaml_path + "' does not end with its id line '# calibd calibration id: " + id +
             "' (truncated or replaced)";
    return std::nullopt;
  }
  entry.record.id = id;
  if (const auto at = value.find("activated_at"); at != value.end()) {
    entry.record.activated_at = at->get<std::string>();  // the codec checked: a string
  }
  entry.record.rms_px = value["rms_px"].get<double>();  // the codec checked: a number
  if (const auto verdict = value.find("verdict"); verdict != value.end()) {
    entry.record.verdict = *verdict;
  }
  if (document != nullptr) *document = std::move(value);
  return entry;
}

// The folder's files still have the size and mtime the index recorded (a complete folder is
// never modified, so a difference means damage or a hand edit: check it again).
bool StampsMatch(const std::string& history, const IndexEntry& e) {
  const std::string folder = Join(history, e.record.id);
  return Exists(Join(folder, kMarkerName)) &&
         StatFile(Join(folder, kJsonName)) == std::optional(e.json_stamp) &&
         StatFile(Join(folder, kYamlName)) == std::optional(e.yaml_stamp);
}

}  // namespace

struct StateStore::Shared {
  mutable std::mutex mu;
  std::vector<IndexEntry> entries;                    // intact calibrations, newest first
  std::string active_id;                              // "" when nothing is active
  std::shared_ptr<const CalibrationDocument> active;  // null when nothing is active
};

std::vector<std::string> StateStoreOptions::Validate() const {
  std::vector<std::string> errors;
  if (history_keep < kMinHistoryKeep || history_keep > kMaxHistoryKeep) {
    errors.push_back("history_keep = " + std::to_string(history_keep) + ": must be in [" +
                     std::to_string(kMinHistoryKeep) + ", " + std::to_string(kMaxHistoryKeep) +
                     "]");
  }
  return errors;
}

std::optional<StateStore> StateStore::Open(const std::string& dir, std::string* error) {
  return Open(dir, StateStoreOptions{}, error);
}

std::optional<StateStore> StateStore::Open(const std::string& dir_in,
                                           const StateStoreOptions& options, std::string* error) {
  error->clear();
  if (const auto errors = options.Validate(); !errors.empty()) {
    *error = "state store options: " + errors.front();
    return std::nullopt;
  }
  if (dir_in.empty()) {
    *error = "state directory: empty path";
    return std::nullopt;
  }
  std::string dir = dir_in;
  while (dir.size() > 1 && dir.back() == '/') dir.pop_back();
  if (!MakeDirs(dir, error)) return std::nullopt;
  struct stat st;
  if (::stat(dir.c_str(), &st) != 0) {
    *error = SysError("cannot stat the state directory", dir);
    return std::nullopt;
  }
  if (!S_ISDIR(st.st_mode)) {
    *error = "state directory '" + dir + "' exists but is not a directory";
    return std::nullopt;
  }
  if (::access(dir.c_str(), W_OK | X_OK) != 0) {
    *error = "state directory '" + dir + "' is not writable: " + std::strerror(errno);
    return std::nullopt;
  }

  const std::string lock_path = Join(dir, "lock");
  const int fd = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0640);
  if (fd < 0) {
    *error = SysError("cannot open the lock file", lock_path);
    return std::nullopt;
  }
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    std::string holder;
    char text[32] = {};
    const ssize_t n = ::pread(fd, text, sizeof text - 1, 0);
    if (n > 0) holder = std::string(text, static_cast<size_t>(n));
    while (!holder.empty() && (holder.back() == '\n' || holder.back() == ' ')) holder.pop_back();
    ::close(fd);
    if (err == EWOULDBLOCK) {
      *error = "state directory '" + dir + "' is in use by another calibd (pid " +
               (holder.empty() ? std::string("unknown") : EscapeForMessage(holder)) + ", lock '" +
               lock_path + "'); two daemons must not share a state directory";
    } else {
      *error = SysError("cannot lock", lock_path, err);
    }
    return std::nullopt;
  }
  // The pid is for the error message above only; the flock is what excludes.
  const std::string pid = std::to_string(::getpid()) + "\n";
  if (::ftruncate(fd, 0) != 0 || ::pwrite(fd, pid.data(), pid.size(), 0) < 0) {
    *error = SysError("cannot write the lock file", lock_path);
    ::close(fd);
    return std::nullopt;
  }

  StateStore store(dir, options, fd);  // owns fd from here on
  const std::string history = store.HistoryPath();
  if (::mkdir(history.c_str(), kDirMode) == 0) {
    // First run: make the new folder's entry durable before anything is written into it.
    if (!FsyncDir(dir, error)) return std::nullopt;
  } else if (errno != EEXIST) {
    *error = SysError("cannot create", history);
    return std::nullopt;
  }
  if (::stat(history.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) {
    *error = "'" + history + "' exists but is not a directory";
    return std::nullopt;
  }
  if (!store.Recover(error)) return std::nullopt;
  return store;
}

StateStore::StateStore(std::string dir, StateStoreOptions options, int lock_fd)
    : dir_(std::move(dir)),
      options_(std::move(options)),
      lock_fd_(lock_fd),
      shared_(std::make_unique<Shared>()) {}

StateStore::StateStore(StateStore&& other) noexcept
    : dir_(std::move(other.dir_)),
      options_(std::move(other.options_)),
      lock_fd_(std::exchange(other.lock_fd_, -1)),
      recovery_(std::move(other.recovery_)),
      shared_(std::move(other.shared_)) {}

StateStore& StateStore::operator=(StateStore&& other) noexcept {
  if (this != &other) {
    if (lock_fd_ >= 0) ::close(lock_fd_);
    dir_ = std::move(other.dir_);
    options_ = std::move(other.options_);
    lock_fd_ = std::exchange(other.lock_fd_, -1);
    recovery_ = std::move(other.recovery_);
    shared_ = std::move(other.shared_);
  }
  return *this;
}

StateStore::~StateStore() {
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

std::string StateStore::SessionPath() const { return Join(dir_, "session.json"); }
std::string StateStore::CandidatePath() const { return Join(dir_, "candidate.json"); }
std::string StateStore::VerificationTrendPath() const {
  return Join(dir_, "verification_trend.json");
}
std::string StateStore::HistoryPath() const { return Join(dir_, kHistory); }
std::string StateStore::HistoryIndexPath() const { return Join(HistoryPath(), kIndexName); }
std::string StateStore::ActiveLinkPath() const { return Join(dir_, kActive); }
std::string StateStore::ActiveJsonPath() const { return Join(ActiveLinkPath(), kJsonName); }
std::string StateStore::ActiveYamlPath() const { return Join(ActiveLinkPath(), kYamlName); }
std::string StateStore::CalibrationJsonPath(const std::string& id) const {
  return Join(Join(HistoryPath(), id), kJsonName);
}
std::string StateStore::CalibrationYamlPath(const std::string& id) const {
  return Join(Join(HistoryPath(), id), kYamlName);
}

std::chrono::system_clock::time_point StateStore::Now() const {
  return options_.now ? options_.now() : std::chrono::system_clock::now();
}

bool StateStore::RemoveLeftovers(const std::string& folder, bool active_links, bool* removed,
                                 std::string* error) {
  std::vector<std::string> names;
  if (!ListDir(folder, &names, error)) return false;
  for (const auto& name : names) {
    const bool leftover =
        IsAtomicFileTemporary(name) || (active_links && name.rfind(kActiveTmpPrefix, 0) == 0);
    if (!leftover) continue;
    const std::string path = Join(folder, name);
    if (::unlink(path.c_str()) != 0) {
      *error = SysError("cannot remove the leftover", path);
      return false;
    }
    recovery_.removed.push_back(EscapeForMessage(path, 4096));
    *removed = true;
  }
  return true;
}

bool StateStore::Recover(std::string* error) {
  recovery_ = Recovery{};
  std::optional<std::string> active = ReadActiveLink(ActiveLinkPath(), error);
  if (!error->empty()) return false;

  // We hold the lock, so no other writer exists: every temporary is a crash leftover.
  bool removed_in_dir = false;
  if (!RemoveLeftovers(dir_, /*active_links=*/true, &removed_in_dir, error)) return false;
  // Temporaries of session images (a write killed before its rename).
  const std::string images = SessionImagesPath();
  if (Exists(images)) {
    bool removed = false;
    if (!RemoveLeftovers(images, /*active_links=*/false, &removed, error)) return false;
    if (removed && !FsyncDir(images, error)) return false;
  }
  const std::string history = HistoryPath();
  bool removed_in_history = false;
  // The index's temporaries.
  if (!RemoveLeftovers(history, /*active_links=*/false, &removed_in_history, error)) return false;

  std::vector<std::string> names;
  if (!ListDir(history, &names, error)) return false;
  std::vector<std::pair<ParsedId, std::string>> complete;
  std::vector<std::pair<std::string, std::string>> damaged;  // id, what is wrong
  for (const auto& name : names) {
    const std::optional<ParsedId> id = ParseId(name);
    const std::string folder = Join(history, name);
    struct stat st;
    if (!id || ::lstat(folder.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) continue;
    if (!Exists(Join(folder, kMarkerName))) {
      // The active one lost its marker: damage (Activate writes the marker before the
      // switch), set aside below. Any other is an activation killed before its marker.
      if (active && *active == name) {
        damaged.emplace_back(name, "'" + folder + "' has no '" + kMarkerName + "' marker");
        continue;
      }
      std::error_code ec;
      fs::remove_all(folder, ec);
      if (ec) {
        *error = "cannot remove the unfinished '" + folder + "': " + ec.message();
        return false;
      }
      recovery_.removed.push_back(folder);
      removed_in_history = true;
      continue;
    }
    // A complete folder has none, but a hand-copied one might.
    bool removed_in_folder = false;
    if (!RemoveLeftovers(folder, /*active_links=*/false, &removed_in_folder, error)) return false;
    if (removed_in_folder && !FsyncDir(folder, error)) return false;
    complete.emplace_back(*id, name);
  }
  std::sort(complete.begin(), complete.end(),
            [](const auto& a, const auto& b) { return IdBefore(b.first, a.first); });

  // The index as stored; what it describes is trusted when the files' stamps still match.
  std::vector<IndexEntry> indexed;
  std::string index_problem;
  {
    std::vector<IndexEntry> parsed;
    std::string load_error;
    const std::optional<json> j = LoadFileOrSetAside(
        HistoryIndexPath(), kMaxHistoryIndexBytes, "a history index",
        [&](const json& value, std::string* why) { return ParseHistoryIndex(value, &parsed, why); },
        &load_error);
    if (j) {
      indexed = std::move(parsed);
    } else if (!load_error.empty()) {
      index_problem = load_error;
    } else if (!complete.empty()) {
      index_problem = "'" + HistoryIndexPath() + "' is missing";
    }
  }
  bool index_changed = !index_problem.empty() || !Exists(HistoryIndexPath());
  std::vector<IndexEntry> intact;
  std::map<std::string, const IndexEntry*> by_id;
  for (const IndexEntry& e : indexed) by_id[e.record.id] = &e;
  for (const auto& [parsed, id] : complete) {
    const auto it = by_id.find(id);
    if (it != by_id.end() && StampsMatch(history, *it->second)) {
      intact.push_back(*it->second);
      continue;
    }
    index_changed = true;
    std::string why;
    if (std::optional<IndexEntry> entry = CheckFolder(history, id, nullptr, &why)) {
      intact.push_back(std::move(*entry));
    } else {
      damaged.emplace_back(id, why);
    }
  }
  if (indexed.size() != intact.size()) index_changed = true;  // folders gone or damaged

  // The active calibration: the newest intact one, read whole (its JSON is kept in memory).
  // Checked again even when the index vouches for it, since it is what the daemon will use.
  auto active_typed = std::make_shared<CalibrationDocument>();
  while (!intact.empty()) {
    std::string why;
    std::optional<IndexEntry> entry =
        CheckFolder(history, intact.front().record.id, nullptr, &why, active_typed.get());
    if (entry) {
      if (!(entry->json_stamp == intact.front().json_stamp &&
            entry->yaml_stamp == intact.front().yaml_stamp)) {
        index_changed = true;
      }
      intact.front() = std::move(*entry);
      break;
    }
    damaged.emplace_back(intact.front().record.id, why);
    intact.erase(intact.begin());
    index_changed = true;
  }

  // Damaged folders are set aside, never deleted: their evidence stays for a post-mortem.
  for (const auto& [id, why] : damaged) {
    std::string aside_error;
    const std::string aside = SetAside(Join(history, id), kDamagedSuffix, &aside_error);
    recovery_.set_aside.push_back(
        why + (aside.empty() ? "; " + aside_error : "; set aside to '" + aside + "'"));
  }
  if (removed_in_history && !FsyncDir(history, error)) return false;
  if (removed_in_dir && !FsyncDir(dir_, error)) return false;

  const std::optional<std::string> target =
      intact.empty() ? std::nullopt : std::optional(intact.front().record.id);
  if (target != active) {
    const bool active_intact =
        active && std::any_of(intact.begin(), intact.end(),
                              [&](const IndexEntry& e) { return e.record.id == *active; });
    if (!active || active_intact) {
      // Killed between a marker and its switch: finish that activation.
      recovery_.rolled_forward = *target;
    } else {
      recovery_.damaged_active = *active;
      recovery_.active_now = target.value_or("");
    }
    if (target) {
      bool switched = false;
      if (!SwitchActive(*target, &switched, error)) return false;
    } else {
      const std::string link = ActiveLinkPath();
      if (::unlink(link.c_str()) != 0) {
        *error = SysError("cannot remove the link to the damaged calibration", link);
        return false;
      }
      if (!FsyncDir(dir_, error)) return false;
    }
  }

  {
    std::lock_guard lock(shared_->mu);
    shared_->entries = std::move(intact);
    shared_->active_id = target.value_or("");
    if (target) {
      shared_->active = std::move(active_typed);
    } else {
      shared_->active = nullptr;
    }
  }
  // The retention and the index are redone at every Open: a failure of either leaves a usable
  // state and is reported, not fatal.
  if (!ApplyRetention(&recovery_.pruned, &recovery_.problem)) index_changed = true;
  if (!recovery_.pruned.empty()) index_changed = true;
  recovery_.index_rebuilt = index_problem;
  std::string index_error;
  if (index_changed && !WriteIndex(&index_error)) {
    recovery_.problem += (recovery_.problem.empty() ? "" : "; ") + index_error;
  }
  return true;
}

bool StateStore::SwitchActive(const std::string& id, bool* switched, std::string* error) {
  *switched = false;
  const std::string tmp = Join(dir_, kActiveTmpPrefix + std::to_string(::getpid()));
  const std::string link = ActiveLinkPath();
  ::unlink(tmp.c_str());  // a leftover of an earlier process with this pid (pids are reused)
  if (::symlink((std::string(kHistory) + "/" + id).c_str(), tmp.c_str()) != 0) {
    *error = SysError("cannot create the symlink", tmp);
    return false;
  }
  if (::rename(tmp.c_str(), link.c_str()) != 0) {
    *error = SysError("cannot rename the new symlink over", link);
    ::unlink(tmp.c_str());
    return false;
  }
  *switched = true;
  return FsyncDir(dir_, error);
}

bool StateStore::SaveJson(const std::string& path, const json& value, int indent, size_t limit,
                          std::string* error) {
  error->clear();
  std::string text;
  if (!DumpJson(value, indent, path, &text, error)) return false;
  // Never write what the next Load would set aside.
  if (text.size() > limit) {
    *error = "cannot save '" + path + "': " + std::to_string(text.size()) +
             " bytes, over the limit of " + std::to_string(limit) + " bytes";
    return false;
  }
  return WriteFileAtomically(path, text, error);
}

std::string StateStore::SetAside(const std::string& path, const std::string& suffix,
                                 std::string* error) {
  // rename() would replace an older copy, so find a free name (we hold the lock: nobody else
  // creates one meanwhile).
  const std::string stamp = FormatUtc(Now(), /*compact=*/true);
  std::string aside = path + suffix + stamp;
  for (int n = 1; Exists(aside); ++n) aside = path + suffix + stamp + "-" + std::to_string(n);
  if (::rename(path.c_str(), aside.c_str()) != 0) {
    *error = SysError("could not move it aside to", aside);
    return "";
  }
  std::string parent = fs::path(path).parent_path().string();
  if (parent.empty()) parent = ".";
  if (!FsyncDir(parent, error)) {
    *error = "moved aside to '" + aside + "', but " + *error;
    return aside;
  }
  return aside;
}

std::optional<json> StateStore::LoadFileOrSetAside(
    const std::string& path, size_t limit, const char* kind,
    const std::function<bool(const json&, std::string*)>& check, std::string* error) {
  error->clear();
  std::string text;
  uint64_t size = 0;
  switch (ReadFileBounded(path, limit, &text, nullptr, &size, error)) {
    case ReadStatus::kMissing:
      return std::nullopt;
    case ReadStatus::kError:
      return std::nullopt;
    case ReadStatus::kTooLarge:
      *error = TooLarge(path, size, limit, kind);
      break;
    case ReadStatus::kOk: {
      json value;
      if (!ParseJson(text, path, &value, error)) break;
      std::string why;
      if (check(value, &why)) return value;
      *error = "'" + path + "' is not " + kind + ": " + why;
      break;
    }
  }
  // Keep the bytes for a post-mortem.
  std::string aside_error;
  const std::string aside = SetAside(path, kCorruptSuffix, &aside_error);
  *error += aside.empty() ? "; " + aside_error : "; moved aside to '" + aside + "'";
  if (!aside.empty() && !aside_error.empty()) *error += " (" + aside_error + ")";
  return std::nullopt;
}

bool StateStore::RemoveFile(const std::string& path, std::string* error) {
  error->clear();
  if (::unlink(path.c_str()) != 0) {
    if (errno == ENOENT) return true;
    *error = SysError("cannot remove", path);
    return false;
  }
  return FsyncDir(dir_, error);
}

bool StateStore::SaveSession(const json& session, std::string* error) {
  return SaveJson(SessionPath(), session, -1, kMaxSessionBytes, error);
}
std::optional<json> StateStore::LoadSession(std::string* error) {
  return LoadFileOrSetAside(SessionPath(), kMaxSessionBytes, "a capture session",
                            CheckSessionDocument, error);
}
bool StateStore::ClearSession(std::string* error) {
  // The session first: a crash in between leaves images no session names (removed next time).
  if (!RemoveFile(SessionPath(), error)) return false;
  std::error_code ec;
  fs::remove_all(SessionImagesPath(), ec);
  if (ec) {
    *error = "cannot remove '" + SessionImagesPath() + "': " + ec.message();
    return false;
  }
  return FsyncDir(dir_, error);
}

bool StateStore::SetSessionAside(const std::string& suffix, std::vector<std::string>* moved,
                                 std::string* error) {
  moved->clear();
  error->clear();
  for (const std::string& path : {SessionImagesPath(), SessionPath()}) {
    struct stat st;
    if (::lstat(path.c_str(), &st) != 0) {
      if (errno == ENOENT) continue;
      *error = SysError("cannot inspect", path);
      return false;
    }
    const std::string aside = SetAside(path, suffix, error);
    if (aside.empty()) return false;
    moved->push_back(aside);
    if (!error->empty()) return false;  // moved, but its folder's fsync failed
  }
  return true;
}

std::string StateStore::SessionImagesPath() const { return Join(dir_, kSessionImagesFolder); }

bool StateStore::SaveSessionImage(const std::string& name, const std::string& bytes,
                                  std::string* error) {
  error->clear();
  if (!IsPlainFileName(name)) {
    *error = "session image name '" + EscapeForMessage(name) +
             "': must be a plain file name ([A-Za-z0-9._-])";
    return false;
  }
  const std::string folder = SessionImagesPath();
  if (::mkdir(folder.c_str(), 0750) != 0) {
    if (errno != EEXIST) {
      *error = SysError("cannot create", folder);
      return false;
    }
  } else if (!FsyncDir(dir_, error)) {
    return false;
  }
  return WriteFileAtomically(Join(folder, name), bytes, error);
}

bool StateStore::SaveCandidate(const json& candidate, std::string* error) {
  error->clear();
  std::string why;
  if (!CheckCalibrationDocument(candidate, &why)) {
    *error = "cannot save '" + CandidatePath() + "': not a calibration: " + why;
    return false;
  }
  return SaveJson(CandidatePath(), candidate, 2, kMaxCandidateBytes, error);
}
std::optional<json> StateStore::LoadCandidate(std::string* error) {
  return LoadFileOrSetAside(CandidatePath(), kMaxCandidateBytes, "a calibration",
                            CheckCalibrationDocument, error);
}
bool StateStore::ClearCandidate(std::string* error) { return RemoveFile(CandidatePath(), error); }

bool StateStore::SaveCandidateDocument(const CalibrationDocument& candidate, std::string* error) {
  return SaveCandidate(json(candidate), error);
}

std::optional<CalibrationDocument> StateStore::LoadCandidateDocument(std::string* error) {
  CalibrationDocument document;  // read by the check itself: the file is parsed once
  const std::optional<json> j = LoadFileOrSetAside(
      CandidatePath(), kMaxCandidateBytes, "a calibration",
      [&](const json& value, std::string* why) {
        return CalibrationDocumentFromJson(value, &document, why);
      },
      error);
  if (!j) return std::nullopt;
  return document;
}

std::optional<std::vector<json>> StateStore::LoadVerificationTrend(std::string* error) {
  std::vector<json> entries;
  const std::optional<json> j = LoadFileOrSetAside(
      VerificationTrendPath(), kMaxVerificationTrendBytes, "a verification trend",
      [&](const json& value, std::string* why) {
        return ParseVerificationTrend(value, &entries, why);
      },
      error);
  if (!j) return std::nullopt;
  return entries;
}

bool StateStore::SaveVerificationTrend(const std::vector<json>& summaries, std::string* error) {
  error->clear();
  const size_t first = summaries.size() > kMaxVerificationTrendEntries
                           ? summaries.size() - kMaxVerificationTrendEntries
                           : 0;
  const json doc = {
      {"schema", kTrendSchema},
      {"verifications",
       std::vector<json>(summaries.begin() + static_cast<long>(first), summaries.end())}};
  std::vector<json> checked;
  std::string why;
  if (!ParseVerificationTrend(doc, &checked, &why)) {
    *error = "cannot save '" + VerificationTrendPath() + "': " + why;
    return false;
  }
  return SaveJson(VerificationTrendPath(), doc, 1, kMaxVerificationTrendBytes, error);
}

std::string StateStore::CalibrationFolder(const std::string& id) const {
  return Join(HistoryPath(), id);
}

std::optional<std::string> StateStore::Activate(const json& calibration,
                                                const std::string& opencv_yaml, std::string* error,
                                                const std::vector<std::string>& session_images) {
  error->clear();
  if (!calibration.is_object()) {
    *error = std::string("Activate: the calibration must be a JSON object, got ") +
             calibration.type_name();
    return std::nullopt;
  }
  return Commit(calibration, nullptr, opencv_yaml, error, session_images);
}

std::optional<std::string> StateStore::Activate(const CalibrationDocument& calibration,
                                                const std::string& opencv_yaml, std::string* error,
                                                const std::vector<std::string>& session_images) {
  error->clear();
  return Commit(json(), &calibration, opencv_yaml, error, session_images);
}

std::optional<std::string> StateStore::Commit(const json& calibration,
                                              const CalibrationDocument* typed,
                                              const std::string& opencv_yaml, std::string* error,
                                              const std::vector<std::string>& session_images) {
  for (const auto& name : session_images) {
    if (!IsPlainFileName(name) || !fs::is_regular_file(Join(SessionImagesPath(), name))) {
      *error = "Activate: session image '" + EscapeForMessage(name) + "': no such file in " +
               SessionImagesPath();
      return std::nullopt;
    }
  }
  if (opencv_yaml.empty()) {
    *error = "Activate: the OpenCV YAML text is empty";
    return std::nullopt;
  }

  const auto now = Now();
  // The active calibration: the daemon's document, or the given JSON's, typed below.
  auto active = std::make_shared<CalibrationDocument>();
  json stored;  // the file: the codec's JSON of the typed document, or the JSON as given
  if (typed != nullptr) {
    *active = *typed;
    active->activated_at = FormatUtc(now, /*compact=*/false);
    stored = *active;
  } else {
    stored = calibration;
    stored["activated_at"] = FormatUtc(now, /*compact=*/false);
  }
  stored["id"] = "20000101T000000.000Z";  // a placeholder of the right type for the check
  // Never store what the next Open would set aside as damaged: the file is checked as Open
  // checks it (for the daemon's document this catches what its codec writes but refuses, such
  // as a non-finite figure; the document kept is the typed one, not this reading of it).
  // A document given as JSON is typed by this same reading.
  CalibrationDocument checked;
  if (std::string why;
      !CalibrationDocumentFromJson(stored, typed == nullptr ? active.get() : &checked, &why)) {
    *error = "Activate: not a calibration: " + why;
    return std::nullopt;
  }

  const std::string history = HistoryPath();
  std::vector<std::string> names;
  if (!ListDir(history, &names, error)) return std::nullopt;
  ParsedId next{FormatUtc(now, /*compact=*/true), 0};
  for (const auto& name : names) {
    const std::optional<ParsedId> existing = ParseId(name);
    if (existing && !IdBefore(*existing, next)) next = {existing->stamp, existing->suffix + 1};
  }
  // mkdir is the uniqueness check; EEXIST only if a folder appeared since the listing.
  std::string id = MakeId(next);
  std::string folder = Join(history, id);
  while (::mkdir(folder.c_str(), kDirMode) != 0) {
    if (errno != EEXIST) {
      *error = SysError("cannot create", folder);
      return std::nullopt;
    }
    ++next.suffix;
    id = MakeId(next);
    folder = Join(history, id);
  }

  // From here a failure removes the folder, marker first, so that even if removing the rest
  // fails the next Open sees an unfinished folder and never rolls it forward.
  const auto fail = [&]() -> std::optional<std::string> {
    ::unlink(Join(folder, kMarkerName).c_str());
    std::error_code ec;
    fs::remove_all(folder, ec);
    return std::nullopt;
  };

  stored["id"] = id;
  active->id = id;
  std::string json_text;
  const std::string json_path = Join(folder, kJsonName);
  if (!DumpJson(stored, 2, json_path, &json_text, error)) return fail();
  std::string yaml_text = opencv_yaml;
  if (yaml_text.back() != '\n') yaml_text.push_back('\n');
  yaml_text += YamlIdLine(id);
  if (json_text.size() > kMaxCalibrationJsonBytes || yaml_text.size() > kMaxCalibrationYamlBytes) {
    const bool json_over = json_text.size() > kMaxCalibrationJsonBytes;
    *error = std::string("Activate: the calibration ") + (json_over ? "JSON" : "YAML") + " is " +
             std::to_string(json_over ? json_text.size() : yaml_text.size()) +
             " bytes, over the limit of " +
             std::to_string(json_over ? kMaxCalibrationJsonBytes : kMaxCalibrationYamlBytes) +
             " bytes";
    return fail();
  }

  if (!session_images.empty()) {
    const std::string images = Join(folder, kSessionImagesFolder);
    if (::mkdir(images.c_str(), kDirMode) != 0) {
      *error = SysError("cannot create", images);
      return fail();
    }
    for (const auto& name : session_images) {
      const std::string from = Join(SessionImagesPath(), name), to = Join(images, name);
      if (::link(from.c_str(), to.c_str()) == 0) continue;
      // No hard links here (another file system, or not allowed): a copy.
      std::error_code ec;
      if (!fs::copy_file(from, to, ec)) {
        *error = "cannot copy '" + from + "' to '" + to + "': " + ec.message();
        return fail();
      }
      const int fd = ::open(to.c_str(), O_RDONLY | O_CLOEXEC);
      const bool synced = fd >= 0 && ::fsync(fd) == 0;
      if (fd >= 0) ::close(fd);
      if (!synced) {
        *error = SysError("cannot fsync", to);
        return fail();
      }
    }
    if (!FsyncDir(images, error)) return fail();
  }
  const std::string yaml_path = Join(folder, kYamlName);
  if (!WriteFileAtomically(json_path, json_text, error) ||
      !WriteFileAtomically(yaml_path, yaml_text, error) ||
      !WriteFileAtomically(Join(folder, kMarkerName), id + "\n", error) ||
      !FsyncDir(history, error)) {
    return fail();
  }
  IndexEntry entry;
  entry.record.id = id;
  entry.record.activated_at = active->activated_at;
  entry.record.rms_px = active->rms_px;
  if (!active->verdict.empty()) entry.record.verdict = active->verdict;
  // Not expected to fail just after the writes; a zero stamp only makes the next Open check
  // the folder again.
  entry.json_stamp = StatFile(json_path).value_or(FileStamp{});
  entry.yaml_stamp = StatFile(yaml_path).value_or(FileStamp{});

  bool switched = false;
  const bool switch_ok = SwitchActive(id, &switched, error);
  if (!switched) return fail();
  {
    std::lock_guard lock(shared_->mu);
    shared_->entries.insert(shared_->entries.begin(), std::move(entry));  // the newest id
    shared_->active_id = id;
    shared_->active = std::move(active);
  }
  if (!switch_ok) {
    *error = "activated " + id + ", but it may not survive a power loss: " + *error;
    return std::nullopt;
  }
  // The activation stands whatever happens below; a failure is a warning for the caller.
  std::vector<std::string> pruned;
  std::string warning;
  if (!ApplyRetention(&pruned, &warning) || !WriteIndex(&warning)) {
    *error = "activated " + id + ", but " + warning + " (the next start redoes it)";
  }
  return id;
}

bool StateStore::ApplyRetention(std::vector<std::string>* pruned, std::string* error) {
  std::vector<std::string> doomed;
  {
    std::lock_guard lock(shared_->mu);
    int kept = 0;
    for (const IndexEntry& e : shared_->entries) {  // newest first
      if (e.record.id == shared_->active_id || kept < options_.history_keep) {
        ++kept;
      } else {
        doomed.push_back(e.record.id);
      }
    }
  }
  if (doomed.empty()) return true;
  const std::string history = HistoryPath();
  bool ok = true;
  std::set<std::string> gone;
  for (const std::string& id : doomed) {
    const std::string folder = Join(history, id);
    // The marker first: a removal cut short leaves an unfinished folder, never a complete one
    // with files missing.
    if (::unlink(Join(folder, kMarkerName).c_str()) != 0 && errno != ENOENT) {
      *error = SysError("retention: cannot remove the marker of", folder);
      ok = false;
      break;
    }
    gone.insert(id);
    pruned->push_back(id);
    std::error_code ec;
    fs::remove_all(folder, ec);
    if (ec) {
      *error = "retention: cannot remove '" + folder + "': " + ec.message();
      ok = false;
      break;
    }
  }
  {
    std::lock_guard lock(shared_->mu);
    std::erase_if(shared_->entries, [&](const IndexEntry& e) { return gone.count(e.record.id); });
  }
  std::string fsync_error;
  if (!FsyncDir(history, &fsync_error) && ok) {
    *error = fsync_error;
    ok = false;
  }
  return ok;
}

bool StateStore::WriteIndex(std::string* error) {
  json index;
  {
    std::lock_guard lock(shared_->mu);
    index = IndexToJson(shared_->entries);
  }
  std::string write_error;
  if (!SaveJson(HistoryIndexPath(), index, 1, kMaxHistoryIndexBytes, &write_error)) {
    *error = "the history index was not written: " + write_error;
    return false;
  }
  return true;
}

std::shared_ptr<const CalibrationDocument> StateStore::Active() const {
  std::lock_guard lock(shared_->mu);
  return shared_->active;
}

std::optional<std::string> StateStore::ActiveId(std::string* error) const {
  return ReadActiveLink(ActiveLinkPath(), error);
}

std::optional<json> StateStore::LoadCalibration(const std::string& id, std::string* error) const {
  error->clear();
  if (!ParseId(id)) {
    *error = "'" + EscapeForMessage(id) +
             "' is not a calibration id (expected e.g. 20261213T181500.123Z)";
    return std::nullopt;
  }
  json document;
  if (!CheckFolder(HistoryPath(), id, &document, error)) {
    if (error->empty()) *error = "cannot read '" + CalibrationFolder(id) + "'";
    return std::nullopt;
  }
  return document;
}

std::optional<json> StateStore::LoadActive(std::string* error) const {
  const std::optional<std::string> id = ActiveId(error);
  if (!id) return std::nullopt;
  return LoadCalibration(*id, error);
}

std::optional<std::string> StateStore::LoadActiveYaml(std::string* error) const {
  const std::optional<std::string> id = ActiveId(error);
  if (!id) return std::nullopt;
  const std::string path = CalibrationYamlPath(*id);
  std::string text;
  uint64_t size = 0;
  switch (ReadFileBounded(path, kMaxCalibrationYamlBytes, &text, nullptr, &size, error)) {
    case ReadStatus::kMissing:
      *error = SysError("cannot open", path, ENOENT);
      return std::nullopt;
    case ReadStatus::kTooLarge:
      *error = TooLarge(path, size, kMaxCalibrationYamlBytes, "a calibration YAML");
      return std::nullopt;
    case ReadStatus::kError:
      return std::nullopt;
    case ReadStatus::kOk:
      break;
  }
  return text;
}

size_t StateStore::HistorySize() const {
  std::lock_guard lock(shared_->mu);
  return shared_->entries.size();
}

std::vector<ActivationRecord> StateStore::History() const {
  std::lock_guard lock(shared_->mu);
  std::vector<ActivationRecord> records;
  records.reserve(shared_->entries.size());
  for (const IndexEntry& e : shared_->entries) {
    records.push_back(e.record);
    records.back().active = e.record.id == shared_->active_id;
  }
  return records;
}

}  // namespace calibd
