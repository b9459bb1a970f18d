#include "daemon/systemd_integration.h"

#include <fcntl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <systemd/sd-daemon.h>

#include <cerrno>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <string>

namespace calibd {
namespace {

// sd_notify() reads its argument as newline-separated VARIABLE=value assignments, so a
// newline inside free text would start a new assignment; a NUL would cut the message short.
std::string OneLine(const std::string& text) {
  std::string line = text;
  for (char& c : line) {
    if (c == '\n' || c == '\r' || c == '\0') c = ' ';
  }
  return line;
}

void Notify(const std::string& message) {
  // 0: keep $NOTIFY_SOCKET, the daemon notifies for its whole life. The result is ignored on
  // purpose: < 0 (no manager listening) and 0 (not under systemd) both mean "nobody to tell".
  (void)sd_notify(0, message.c_str());
}

std::string Normalized(const std::string& path) {
  return std::filesystem::path(path).lexically_normal().string();
}

// What an inherited descriptor is, for matching and for the error text.
struct InheritedSocket {
  bool unix_stream_listening = false;
  std::string path;         // bound path of an AF_UNIX socket ("@name" if abstract)
  std::string description;  // e.g. "bound to /run/calibd/cam0.sock", "not a socket"
};

InheritedSocket Inspect(int fd) {
  InheritedSocket s;
  struct stat st {};
  if (::fstat(fd, &st) != 0) {
    s.description = std::string("not open (") + std::strerror(errno) + ")";
    return s;
  }
  if (!S_ISSOCK(st.st_mode)) {
    s.description = "not a socket";
    return s;
  }
  sockaddr_storage address{};
  socklen_t address_length = sizeof(address);
  if (::getsockname(fd, reinterpret_cast<sockaddr*>(&address), &address_length) != 0) {
    s.description = std::string("a socket getsockname() fails on (") + std::strerror(errno) + ")";
    return s;
  }
  if (address.ss_family != AF_UNIX) {
    s.description = "a socket of address family " + std::to_string(address.ss_family) +
                    ", not AF_UNIX (" + std::to_string(AF_UNIX) + ")";
    return s;
  }
  const auto* un = reinterpret_cast<const sockaddr_un*>(&address);
  const size_t path_bytes = address_length > offsetof(sockaddr_un, sun_path)
                                ? address_length - offsetof(sockaddr_un, sun_path)
                                : 0;
  if (path_bytes == 0) {
    s.path.clear();
  } else if (un->sun_path[0] == '\0') {
    s.path = "@" + std::string(un->sun_path + 1, path_bytes - 1);  // abstract namespace
  } else {
    s.path = std::string(un->sun_path, strnlen(un->sun_path, path_bytes));
  }
  const std::string where = s.path.empty() ? "unbound" : "bound to " + s.path;

  int type = 0;
  socklen_t length = sizeof(type);
  if (::getsockopt(fd, SOL_SOCKET, SO_TYPE, &type, &length) != 0 || type != SOCK_STREAM) {
    s.description = "an AF_UNIX socket " + where + " that is not a stream socket";
    return s;
  }
  int accepting = 0;
  length = sizeof(accepting);
  if (::getsockopt(fd, SOL_SOCKET, SO_ACCEPTCONN, &accepting, &length) != 0 || !accepting) {
    s.description = "an AF_UNIX stream socket " + where + " that is not listening";
    return s;
  }
  s.unix_stream_listening = true;
  s.description = where;
  return s;
}

}  // namespace

void NotifyReady(const std::string& status) {
  Notify(status.empty() ? std::string("READY=1") : "READY=1\nSTATUS=" + OneLine(status));
}

void NotifyStatus(const std::string& status) { Notify("STATUS=" + OneLine(status)); }

void NotifyReloading() {
  timespec now{};
  ::clock_gettime(CLOCK_MONOTONIC, &now);
  const uint64_t usec =
      static_cast<uint64_t>(now.tv_sec) * 1000000u + static_cast<uint64_t>(now.tv_nsec) / 1000u;
  Notify("RELOADING=1\nMONOTONIC_USEC=" + std::to_string(usec));
}

void NotifyStopping() { Notify("STOPPING=1"); }

void NotifyWatchdog() { Notify("WATCHDOG=1"); }

std::optional<std::chrono::microseconds> WatchdogInterval() {
  uint64_t usec = 0;
  // > 0: enabled for this process; 0: off or meant for another PID; < 0: malformed variables.
  if (sd_watchdog_enabled(0, &usec) <= 0 || usec == 0) return std::nullopt;
  return std::chrono::microseconds(static_cast<std::chrono::microseconds::rep>(usec));
}

int TakeListenSocket(const std::string& socket_path, std::string* error) {
  error->clear();
  // 1: unset $LISTEN_PID/$LISTEN_FDS/$LISTEN_FDNAMES, so the descriptors are taken once and
  // no child believes it was socket-activated. sd_listen_fds() also sets FD_CLOEXEC on them.
  const int count = sd_listen_fds(1);
  if (count < 0) {
    *error = std::string("socket activation: cannot parse $LISTEN_FDS/$LISTEN_PID: ") +
             std::strerror(-count);
    return -1;
  }
  if (count == 0) return -1;  // not socket-activated (or the variables are for another PID)

  const std::string wanted = Normalized(socket_path);
  std::string seen;
  for (int fd = SD_LISTEN_FDS_START; fd < SD_LISTEN_FDS_START + count; ++fd) {
    const InheritedSocket s = Inspect(fd);
    if (s.unix_stream_listening && !s.path.empty() && Normalized(s.path) == wanted) {
      const int flags = ::fcntl(fd, F_GETFD);
      if (flags < 0 || ::fcntl(fd, F_SETFD, flags | FD_CLOEXEC) != 0) {
        *error = "socket activation: cannot set FD_CLOEXEC on inherited descriptor " +
                 std::to_string(fd) + ": " + std::strerror(errno);
        return -1;
      }
      return fd;
    }
    if (!seen.empty()) seen += "; ";
    seen += "descriptor " + std::to_string(fd) + " is " + s.description;
  }
  *error = "socket activation: control.socket = " + socket_path + ", but systemd passed " +
           std::to_string(count) + " descriptor" + (count == 1 ? "" : "s") + " and none is a " +
           "listening AF_UNIX stream socket bound to that path (" + seen +
           "). Make the config's control.socket equal the socket unit's ListenStream=";
  return -1;
}

}  // namespace calibd
