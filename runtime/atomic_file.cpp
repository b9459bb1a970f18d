#include "runtime/atomic_file.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>

namespace calibd {
namespace {

std::string SysError(const std::string& what, const std::string& path) {
  return what + " '" + path + "': " + std::strerror(errno);
}

bool FsyncPath(const std::string& path, int flags, std::string* error) {
  const int fd = ::open(path.c_str(), flags | O_CLOEXEC);
  if (fd < 0) {
    *error = SysError("cannot open", path);
    return false;
  }
  const bool ok = ::fsync(fd) == 0;
  if (!ok) *error = SysError("cannot fsync", path);
  ::close(fd);
  return ok;
}

std::string TemporaryPath(const std::string& path) {
  const std::filesystem::path p(path);
  // ".result.json.tmp-<pid>.json": hidden, unique per process, same extension.
  return (p.parent_path() / ("." + p.filename().string() + ".tmp-" + std::to_string(::getpid()) +
                             p.extension().string()))
      .string();
}

}  // namespace

bool WriteFileAtomicallyWith(const std::string& path,
                             const std::function<bool(const std::string&, std::string*)>& write,
                             std::string* error) {
  const std::string tmp = TemporaryPath(path);
  if (!write(tmp, error) || !FsyncPath(tmp, O_RDONLY, error)) {
    ::unlink(tmp.c_str());
    return false;
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    *error = SysError("cannot rename into", path);
    ::unlink(tmp.c_str());
    return false;
  }
  std::string dir = std::filesystem::path(path).parent_path().string();
  if (dir.empty()) dir = ".";
  return FsyncPath(dir, O_RDONLY | O_DIRECTORY, error);
}

namespace {

// `exact`: the file gets exactly `mode` (fchmod); else `mode` narrowed by the umask.
bool WriteContentAtomically(const std::string& path, const std::string& content, mode_t mode,
                            bool exact, std::string* error) {
  return WriteFileAtomicallyWith(
      path,
      [&](const std::string& tmp, std::string* err) {
        const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, mode);
        if (fd < 0) {
          *err = SysError("cannot create", tmp);
          return false;
        }
        // Exactly `mode` before a byte is written, whatever a left-over temporary had.
        if (exact && ::fchmod(fd, mode) != 0) {
          *err = SysError("cannot chmod", tmp);
          ::close(fd);
          return false;
        }
        size_t done = 0;
        while (done < content.size()) {
          const ssize_t n = ::write(fd, content.data() + done, content.size() - done);
          if (n < 0 && errno == EINTR) continue;
          if (n <= 0) {
            *err = SysError("cannot write", tmp);
            ::close(fd);
            return false;
          }
          done += static_cast<size_t>(n);
        }
        if (::close(fd) != 0) {
          *err = SysError("cannot close", tmp);
          return false;
        }
        return true;
      },
      error);
}

}  // namespace

bool WriteFileAtomically(const std::string& path, const std::string& content, std::string* error) {
  return WriteContentAtomically(path, content, 0644, /*exact=*/false, error);
}

bool WriteFileAtomically(const std::string& path, const std::string& content, mode_t mode,
                         std::string* error) {
  return WriteContentAtomically(path, content, mode, /*exact=*/true, error);
}

}  // namespace calibd
