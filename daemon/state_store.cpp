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
#include <system_error>
#include <utility>

#include "daemon/atomic_file.h"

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

enum class ReadStatus { kOk, kMissing, kError };

ReadStatus ReadFile(const std::string& path, std::string* content, std::string* error) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    if (errno == ENOENT) return ReadStatus::kMissing;
    *error = SysError("cannot open", path);
    return ReadStatus::kError;
  }
  content->clear();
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
    content->append(buffer, static_cast<size_t>(n));
  }
  ::close(fd);
  return ReadStatus::kOk;
}

// nlohmann throws parse_error for bad syntax and out_of_range (406) for a number beyond a
// double's range; both mean "not our JSON".
bool ParseJson(const std::string& text, const std::string& path, json* out, std::string* error) {
  try {
    *out = json::parse(text);
    return true;
  } catch (const json::exception& e) {
    *error = "'" + path + "' is not valid JSON: " + e.what();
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

}  // namespace

std::optional<StateStore> StateStore::Open(const std::string& dir, std::string* error) {
  return Open(dir, StateStoreOptions{}, error);
}

std::optional<StateStore> StateStore::Open(const std::string& dir_in,
                                           const StateStoreOptions& options, std::string* error) {
  error->clear();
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
               (holder.empty() ? std::string("unknown") : holder) + ", lock '" + lock_path +
               "'); two daemons must not share a state directory";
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
    : dir_(std::move(dir)), options_(std::move(options)), lock_fd_(lock_fd) {}

StateStore::StateStore(StateStore&& other) noexcept
    : dir_(std::move(other.dir_)),
      options_(std::move(other.options_)),
      lock_fd_(std::exchange(other.lock_fd_, -1)),
      recovery_(std::move(other.recovery_)) {}

StateStore& StateStore::operator=(StateStore&& other) noexcept {
  if (this != &other) {
    if (lock_fd_ >= 0) ::close(lock_fd_);
    dir_ = std::move(other.dir_);
    options_ = std::move(other.options_);
    lock_fd_ = std::exchange(other.lock_fd_, -1);
    recovery_ = std::move(other.recovery_);
  }
  return *this;
}

StateStore::~StateStore() {
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

std::string StateStore::SessionPath() const { return Join(dir_, "session.json"); }
std::string StateStore::CandidatePath() const { return Join(dir_, "candidate.json"); }
std::string StateStore::HistoryPath() const { return Join(dir_, kHistory); }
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
    const bool leftover = IsAtomicFileTemporary(name) ||
                          (active_links && name.rfind(kActiveTmpPrefix, 0) == 0);
    if (!leftover) continue;
    const std::string path = Join(folder, name);
    if (::unlink(path.c_str()) != 0) {
      *error = SysError("cannot remove the leftover", path);
      return false;
    }
    recovery_.removed.push_back(path);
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

  std::vector<std::string> names;
  const std::string history = HistoryPath();
  if (!ListDir(history, &names, error)) return false;
  std::optional<ParsedId> newest_complete;
  bool removed_in_history = false;
  for (const auto& name : names) {
    const std::optional<ParsedId> id = ParseId(name);
    const std::string folder = Join(history, name);
    struct stat st;
    if (!id || ::lstat(folder.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) continue;
    if (!Exists(Join(folder, kMarkerName))) {
      if (active && *active == name) continue;  // never remove what `active` names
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
    if (!newest_complete || IdBefore(*newest_complete, *id)) newest_complete = id;
  }
  if (removed_in_history && !FsyncDir(history, error)) return false;
  if (removed_in_dir && !FsyncDir(dir_, error)) return false;

  // A complete folder newer than the active one: killed between marker and switch.
  if (newest_complete) {
    const std::optional<ParsedId> active_id = active ? ParseId(*active) : std::nullopt;
    if (!active_id || IdBefore(*active_id, *newest_complete)) {
      const std::string id = MakeId(*newest_complete);
      bool switched = false;
      if (!SwitchActive(id, &switched, error)) return false;
      recovery_.rolled_forward = id;
    }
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

bool StateStore::SaveJson(const std::string& path, const json& value, int indent,
                          std::string* error) {
  error->clear();
  std::string text;
  return DumpJson(value, indent, path, &text, error) && WriteFileAtomically(path, text, error);
}

std::optional<json> StateStore::LoadJsonOrSetAside(const std::string& path, std::string* error) {
  error->clear();
  std::string text;
  switch (ReadFile(path, &text, error)) {
    case ReadStatus::kMissing:
      return std::nullopt;
    case ReadStatus::kError:
      return std::nullopt;
    case ReadStatus::kOk:
      break;
  }
  json value;
  if (ParseJson(text, path, &value, error)) return value;

  // Keep the bytes for a post-mortem; rename() would replace an older corrupt copy, so find a
  // free name (we hold the lock: nobody else creates one meanwhile).
  const std::string stamp = FormatUtc(Now(), /*compact=*/true);
  std::string aside = path + ".corrupt-" + stamp;
  for (int n = 1; Exists(aside); ++n) aside = path + ".corrupt-" + stamp + "-" + std::to_string(n);
  if (::rename(path.c_str(), aside.c_str()) != 0) {
    *error += "; " + SysError("could not move it aside to", aside);
    return std::nullopt;
  }
  std::string fsync_error;
  if (!FsyncDir(dir_, &fsync_error)) {
    *error += "; moved aside to '" + aside + "', but " + fsync_error;
    return std::nullopt;
  }
  *error += "; moved aside to '" + aside + "'";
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
  return SaveJson(SessionPath(), session, -1, error);
}
std::optional<json> StateStore::LoadSession(std::string* error) {
  return LoadJsonOrSetAside(SessionPath(), error);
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

std::string StateStore::SessionImagesPath() const { return Join(dir_, kSessionImagesFolder); }

bool StateStore::SaveSessionImage(const std::string& name, const std::string& bytes,
                                  std::string* error) {
  error->clear();
  if (!IsPlainFileName(name)) {
    *error = "session image name '" + name + "': must be a plain file name ([A-Za-z0-9._-])";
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
  return SaveJson(CandidatePath(), candidate, 2, error);
}
std::optional<json> StateStore::LoadCandidate(std::string* error) {
  return LoadJsonOrSetAside(CandidatePath(), error);
}
bool StateStore::ClearCandidate(std::string* error) { return RemoveFile(CandidatePath(), error); }

std::string StateStore::CalibrationFolder(const std::string& id) const {
  return Join(HistoryPath(), id);
}

std::optional<std::string> StateStore::Activate(const json& calibration,
                                                const std::string& opencv_yaml, std::string* error,
                                                const std::vector<std::string>& session_images) {
  error->clear();
  for (const auto& name : session_images) {
    if (!IsPlainFileName(name) || !fs::is_regular_file(Join(SessionImagesPath(), name))) {
      *error = "Activate: session image '" + name + "': no such file in " + SessionImagesPath();
      return std::nullopt;
    }
  }
  if (!calibration.is_object()) {
    *error = std::string("Activate: the calibration must be a JSON object, got ") +
             calibration.type_name();
    return std::nullopt;
  }
  if (opencv_yaml.empty()) {
    *error = "Activate: the OpenCV YAML text is empty";
    return std::nullopt;
  }

  const auto now = Now();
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

  json stored = calibration;
  stored["id"] = id;
  stored["activated_at"] = FormatUtc(now, /*compact=*/false);
  std::string json_text;
  const std::string json_path = Join(folder, kJsonName);
  if (!DumpJson(stored, 2, json_path, &json_text, error)) return fail();
  std::string yaml_text = opencv_yaml;
  if (yaml_text.back() != '\n') yaml_text.push_back('\n');
  yaml_text += "# calibd calibration id: " + id + "\n";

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
  if (!WriteFileAtomically(json_path, json_text, error) ||
      !WriteFileAtomically(Join(folder, kYamlName), yaml_text, error) ||
      !WriteFileAtomically(Join(folder, kMarkerName), id + "\n", error) ||
      !FsyncDir(history, error)) {
    return fail();
  }
  bool switched = false;
  if (!SwitchActive(id, &switched, error)) {
    if (!switched) return fail();
    *error = "activated " + id + ", but it may not survive a power loss: " + *error;
    return std::nullopt;
  }
  return id;
}

std::optional<std::string> StateStore::ActiveId(std::string* error) const {
  return ReadActiveLink(ActiveLinkPath(), error);
}

std::optional<json> StateStore::LoadCalibration(const std::string& id, std::string* error) const {
  error->clear();
  if (!ParseId(id)) {
    *error = "'" + id + "' is not a calibration id (expected e.g. 20261213T181500.123Z)";
    return std::nullopt;
  }
  const std::string folder = Join(HistoryPath(), id);
  if (!Exists(Join(folder, kMarkerName))) {
    *error = "no complete calibration '" + folder + "' (no '" + kMarkerName + "' marker)";
    return std::nullopt;
  }
  const std::string path = CalibrationJsonPath(id);
  std::string text;
  switch (ReadFile(path, &text, error)) {
    case ReadStatus::kMissing:
      *error = SysError("cannot open", path, ENOENT);
      return std::nullopt;
    case ReadStatus::kError:
      return std::nullopt;
    case ReadStatus::kOk:
      break;
  }
  json value;
  if (!ParseJson(text, path, &value, error)) return std::nullopt;
  if (!value.is_object() || !value.contains("id") || value["id"] != id) {
    *error = "'" + path + "' does not carry \"id\": \"" + id + "\"";
    return std::nullopt;
  }
  return value;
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
  switch (ReadFile(path, &text, error)) {
    case ReadStatus::kMissing:
      *error = SysError("cannot open", path, ENOENT);
      return std::nullopt;
    case ReadStatus::kError:
      return std::nullopt;
    case ReadStatus::kOk:
      break;
  }
  return text;
}

size_t StateStore::HistorySize(std::string* error) const {
  error->clear();
  std::vector<std::string> names;
  if (!ListDir(HistoryPath(), &names, error)) return 0;
  return static_cast<size_t>(std::count_if(names.begin(), names.end(), [&](const std::string& n) {
    return ParseId(n) && Exists(Join(Join(HistoryPath(), n), kMarkerName));
  }));
}

std::vector<ActivationRecord> StateStore::History(std::string* error) const {
  std::vector<ActivationRecord> entries;
  std::string active_error;
  const std::optional<std::string> active = ActiveId(&active_error);
  std::vector<std::string> names;
  if (!ListDir(HistoryPath(), &names, error)) return entries;
  std::vector<std::pair<ParsedId, std::string>> ids;
  for (const auto& name : names) {
    if (const std::optional<ParsedId> id = ParseId(name);
        id && Exists(Join(Join(HistoryPath(), name), kMarkerName))) {
      ids.emplace_back(*id, name);
    }
  }
  std::sort(ids.begin(), ids.end(),
            [](const auto& a, const auto& b) { return IdBefore(b.first, a.first); });
  std::string errors = active_error;
  for (const auto& [parsed, id] : ids) {
    std::string load_error;
    const std::optional<json> j = LoadCalibration(id, &load_error);
    if (!j) {
      errors += (errors.empty() ? "" : "; ") + load_error;
      continue;
    }
    ActivationRecord e;
    e.id = id;
    if (auto it = j->find("activated_at"); it != j->end() && it->is_string()) {
      e.activated_at = it->get<std::string>();
    }
    if (auto it = j->find("rms_px"); it != j->end() && it->is_number()) {
      e.rms_px = it->get<double>();
    }
    if (auto it = j->find("verdict"); it != j->end()) e.verdict = *it;
    e.active = active && *active == id;
    entries.push_back(std::move(e));
  }
  *error = errors;
  return entries;
}

}  // namespace calibd
