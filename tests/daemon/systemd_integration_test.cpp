// daemon/systemd_integration.h against the real protocol, without systemd: the test plays the
// service manager. It binds the datagram socket sd_notify() writes to and points
// $NOTIFY_SOCKET at it; sets $WATCHDOG_USEC/$WATCHDOG_PID; and places real listening sockets
// at file descriptor 3 (SD_LISTEN_FDS_START) and up with $LISTEN_FDS/$LISTEN_PID, saving and
// restoring whatever the test process had there.
#include "daemon/systemd_integration.h"

#include <fcntl.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstdint>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

namespace calibd {
namespace {

using ::testing::HasSubstr;
using ::testing::IsEmpty;
using ::testing::Not;

// Sets or unsets environment variables for one test and restores the previous values.
class ScopedEnv {
 public:
  ~ScopedEnv() {
    for (auto it = saved_.rbegin(); it != saved_.rend(); ++it) {
      if (it->second) {
        setenv(it->first.c_str(), it->second->c_str(), 1);
      } else {
        unsetenv(it->first.c_str());
      }
    }
  }
  void Set(const std::string& name, const std::string& value) {
    Save(name);
    setenv(name.c_str(), value.c_str(), 1);
  }
  void Unset(const std::string& name) {
    Save(name);
    unsetenv(name.c_str());
  }

 private:
  void Save(const std::string& name) {
    const char* old = getenv(name.c_str());
    saved_.emplace_back(name, old ? std::optional<std::string>(old) : std::nullopt);
  }
  std::vector<std::pair<std::string, std::optional<std::string>>> saved_;
};

// A fresh folder under /tmp (short: socket paths must fit sun_path's 108 bytes).
class TempDir {
 public:
  TempDir() {
    char pattern[] = "/tmp/calibd-sd-XXXXXX";
    const char* dir = mkdtemp(pattern);
    EXPECT_NE(dir, nullptr) << std::strerror(errno);
    path_ = dir ? dir : "";
  }
  ~TempDir() {
    std::error_code ec;
    if (!path_.empty()) std::filesystem::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

sockaddr_un UnixAddress(const std::string& path) {
  sockaddr_un address{};
  address.sun_family = AF_UNIX;
  EXPECT_LT(path.size(), sizeof(address.sun_path)) << path;
  std::strncpy(address.sun_path, path.c_str(), sizeof(address.sun_path) - 1);
  return address;
}

// An AF_UNIX socket of `type` bound to `path`; listening if `listen_too`.
int BoundUnixSocket(int type, const std::string& path, bool listen_too) {
  const int fd = ::socket(AF_UNIX, type | SOCK_CLOEXEC, 0);
  EXPECT_GE(fd, 0) << std::strerror(errno);
  const sockaddr_un address = UnixAddress(path);
  EXPECT_EQ(::bind(fd, reinterpret_cast<const sockaddr*>(&address), sizeof(address)), 0)
      << path << ": " << std::strerror(errno);
  if (listen_too) {
    EXPECT_EQ(::listen(fd, 4), 0) << std::strerror(errno);
  }
  return fd;
}

// ---------------------------------------------------------------------------------------------
// Notification

// The manager's end of $NOTIFY_SOCKET. sd_notify() sends synchronously, so a notification is
// queued here by the time the Notify*() call returns: reads never wait.
class NotifyReceiver {
 public:
  explicit NotifyReceiver(ScopedEnv* env) {
    path_ = dir_.path() + "/notify";
    fd_ = BoundUnixSocket(SOCK_DGRAM, path_, /*listen_too=*/false);
    env->Set("NOTIFY_SOCKET", path_);
  }
  ~NotifyReceiver() { ::close(fd_); }

  // The next queued datagram, or nullopt when none is queued.
  std::optional<std::string> Next() {
    char buffer[4096];
    const ssize_t n = ::recv(fd_, buffer, sizeof(buffer), MSG_DONTWAIT);
    if (n < 0) {
      EXPECT_TRUE(errno == EAGAIN || errno == EWOULDBLOCK) << std::strerror(errno);
      return std::nullopt;
    }
    return std::string(buffer, static_cast<size_t>(n));
  }
  const std::string& path() const { return path_; }

 private:
  TempDir dir_;
  std::string path_;
  int fd_ = -1;
};

TEST(SystemdNotifyTest, ReadySendsReadyAndStatusInOneDatagram) {
  ScopedEnv env;
  NotifyReceiver manager(&env);
  NotifyReady("listening on /run/calibd/cam0.sock");
  EXPECT_EQ(manager.Next(), "READY=1\nSTATUS=listening on /run/calibd/cam0.sock");
  EXPECT_EQ(manager.Next(), std::nullopt);
}

TEST(SystemdNotifyTest, ReadyWithoutStatusSendsReadyAlone) {
  ScopedEnv env;
  NotifyReceiver manager(&env);
  NotifyReady("");
  EXPECT_EQ(manager.Next(), "READY=1");
  EXPECT_EQ(manager.Next(), std::nullopt);
}

TEST(SystemdNotifyTest, EachCallSendsExactlyItsAssignmentInOrder) {
  ScopedEnv env;
  NotifyReceiver manager(&env);
  NotifyReady("up");
  NotifyStatus("capturing: 3/20 views kept");
  NotifyWatchdog();
  NotifyStopping();
  EXPECT_EQ(manager.Next(), "READY=1\nSTATUS=up");
  EXPECT_EQ(manager.Next(), "STATUS=capturing: 3/20 views kept");
  EXPECT_EQ(manager.Next(), "WATCHDOG=1");
  EXPECT_EQ(manager.Next(), "STOPPING=1");
  EXPECT_EQ(manager.Next(), std::nullopt);
}

// What `systemctl reload` (ExecReload=/bin/kill -HUP) waits for: RELOADING=1 with the
// monotonic time of the reload in the same datagram, then READY=1 once it is done.
TEST(SystemdNotifyTest, ReloadingSendsReloadingWithTheMonotonicTime) {
  ScopedEnv env;
  NotifyReceiver manager(&env);
  timespec before{}, after{};
  ::clock_gettime(CLOCK_MONOTONIC, &before);
  NotifyReloading();
  ::clock_gettime(CLOCK_MONOTONIC, &after);
  const std::optional<std::string> message = manager.Next();
  ASSERT_TRUE(message.has_value());
  const std::string prefix = "RELOADING=1\nMONOTONIC_USEC=";
  ASSERT_EQ(message->substr(0, prefix.size()), prefix) << *message;
  const std::string digits = message->substr(prefix.size());
  ASSERT_FALSE(digits.empty());
  EXPECT_EQ(digits.find_first_not_of("0123456789"), std::string::npos) << digits;
  const uint64_t usec = std::stoull(digits);
  const auto micros = [](const timespec& t) {
    return static_cast<uint64_t>(t.tv_sec) * 1000000u + static_cast<uint64_t>(t.tv_nsec) / 1000u;
  };
  EXPECT_GE(usec, micros(before));
  EXPECT_LE(usec, micros(after));
  EXPECT_EQ(manager.Next(), std::nullopt);
}

TEST(SystemdNotifyTest, StatusTextCannotInjectAnotherAssignment) {
  ScopedEnv env;
  NotifyReceiver manager(&env);
  NotifyStatus("camera lost\nREADY=1\r\nWATCHDOG=1");
  EXPECT_EQ(manager.Next(), "STATUS=camera lost READY=1  WATCHDOG=1");
  NotifyReady("a\nSTOPPING=1");
  EXPECT_EQ(manager.Next(), "READY=1\nSTATUS=a STOPPING=1");
  EXPECT_EQ(manager.Next(), std::nullopt);
}

TEST(SystemdNotifyTest, WithoutNotifySocketNothingIsSentAndNothingFails) {
  ScopedEnv env;
  NotifyReceiver manager(&env);
  env.Unset("NOTIFY_SOCKET");
  NotifyReady("up");
  NotifyStatus("idle");
  NotifyWatchdog();
  NotifyStopping();
  EXPECT_EQ(manager.Next(), std::nullopt);
}

TEST(SystemdNotifyTest, AManagerThatIsGoneIsIgnoredQuietly) {
  ScopedEnv env;
  TempDir dir;
  env.Set("NOTIFY_SOCKET", dir.path() + "/nobody-listens-here");
  NotifyReady("up");  // sendto() fails with ENOENT inside sd_notify(): no crash, no throw
  NotifyWatchdog();
  NotifyStopping();
  SUCCEED();
}

TEST(SystemdNotifyTest, NotifySocketIsKeptForLaterNotifications) {
  ScopedEnv env;
  NotifyReceiver manager(&env);
  NotifyReady("up");
  ASSERT_NE(getenv("NOTIFY_SOCKET"), nullptr);
  EXPECT_EQ(std::string(getenv("NOTIFY_SOCKET")), manager.path());
}

// ---------------------------------------------------------------------------------------------
// Watchdog

TEST(SystemdWatchdogTest, OffWhenNotConfigured) {
  ScopedEnv env;
  env.Unset("WATCHDOG_USEC");
  env.Unset("WATCHDOG_PID");
  EXPECT_EQ(WatchdogInterval(), std::nullopt);
}

TEST(SystemdWatchdogTest, ReturnsWatchdogUsec) {
  ScopedEnv env;
  env.Set("WATCHDOG_USEC", "30000000");  // WatchdogSec=30s
  env.Unset("WATCHDOG_PID");
  EXPECT_EQ(WatchdogInterval(), std::chrono::microseconds(30'000'000));
  env.Set("WATCHDOG_PID", std::to_string(getpid()));
  EXPECT_EQ(WatchdogInterval(), std::chrono::seconds(30));
  // Not consumed: the daemon may ask again (e.g. on every loop).
  EXPECT_EQ(WatchdogInterval(), std::chrono::seconds(30));
}

TEST(SystemdWatchdogTest, OffWhenMeantForAnotherProcess) {
  ScopedEnv env;
  env.Set("WATCHDOG_USEC", "30000000");
  env.Set("WATCHDOG_PID", std::to_string(getpid() + 1));
  EXPECT_EQ(WatchdogInterval(), std::nullopt);
}

TEST(SystemdWatchdogTest, OffWhenMalformedOrZero) {
  ScopedEnv env;
  env.Unset("WATCHDOG_PID");
  for (const char* bad : {"", "abc", "30s", "-5", "0"}) {
    env.Set("WATCHDOG_USEC", bad);
    EXPECT_EQ(WatchdogInterval(), std::nullopt) << "WATCHDOG_USEC=" << bad;
  }
  env.Set("WATCHDOG_USEC", "30000000");
  env.Set("WATCHDOG_PID", "not-a-pid");
  EXPECT_EQ(WatchdogInterval(), std::nullopt);
}

// ---------------------------------------------------------------------------------------------
// Socket activation

// Frees descriptors 3 and 4 (SD_LISTEN_FDS_START and the next) for a test and gives back what
// the test process had there afterwards, with its close-on-exec flag.
class InheritedFdSlots {
 public:
  InheritedFdSlots() {
    for (int fd : {3, 4}) {
      Slot slot{fd, -1, 0};
      const int flags = ::fcntl(fd, F_GETFD);
      if (flags >= 0) {
        slot.saved = ::fcntl(fd, F_DUPFD_CLOEXEC, 100);
        EXPECT_GE(slot.saved, 0) << std::strerror(errno);
        slot.flags = flags;
        ::close(fd);
      }
      slots_.push_back(slot);
    }
  }
  ~InheritedFdSlots() {
    for (const Slot& slot : slots_) {
      ::close(slot.fd);
      if (slot.saved >= 0) {
        ::dup2(slot.saved, slot.fd);
        ::fcntl(slot.fd, F_SETFD, slot.flags);
        ::close(slot.saved);
      }
    }
  }
  // Moves `fd` to `target` (3 or 4) without close-on-exec, as systemd passes it.
  // (A new descriptor may already be `target`: the slots are free, so open() hands them out.)
  static void Place(int fd, int target) {
    if (fd != target) {
      ASSERT_EQ(::dup2(fd, target), target) << std::strerror(errno);
      ::close(fd);
    }
    ASSERT_EQ(::fcntl(target, F_SETFD, 0), 0);
  }

 private:
  struct Slot {
    int fd;
    int saved;
    int flags;
  };
  std::vector<Slot> slots_;
};

class SystemdListenTest : public ::testing::Test {
 protected:
  void SetUp() override { env_.Unset("LISTEN_FDNAMES"); }
  // What systemd sets for a service given `count` descriptors.
  void Activate(int count) {
    env_.Set("LISTEN_FDS", std::to_string(count));
    env_.Set("LISTEN_PID", std::to_string(getpid()));
  }
  std::string Path(const std::string& name) const { return dir_.path() + "/" + name; }

  ScopedEnv env_;
  TempDir dir_;
  InheritedFdSlots slots_;
};

TEST_F(SystemdListenTest, NotActivatedReturnsMinusOneWithoutError) {
  env_.Unset("LISTEN_FDS");
  env_.Unset("LISTEN_PID");
  std::string error = "stale";
  EXPECT_EQ(TakeListenSocket(Path("cam0.sock"), &error), -1);
  EXPECT_THAT(error, IsEmpty());
}

TEST_F(SystemdListenTest, DescriptorsMeantForAnotherProcessAreNotTaken) {
  InheritedFdSlots::Place(BoundUnixSocket(SOCK_STREAM, Path("cam0.sock"), true), 3);
  env_.Set("LISTEN_FDS", "1");
  env_.Set("LISTEN_PID", std::to_string(getpid() + 1));
  std::string error;
  EXPECT_EQ(TakeListenSocket(Path("cam0.sock"), &error), -1);
  EXPECT_THAT(error, IsEmpty());
}

TEST_F(SystemdListenTest, ReturnsTheListeningSocketBoundToThePath) {
  const std::string path = Path("cam0.sock");
  InheritedFdSlots::Place(BoundUnixSocket(SOCK_STREAM, path, true), 3);
  Activate(1);
  std::string error = "stale";
  const int fd = TakeListenSocket(path, &error);
  ASSERT_EQ(fd, 3) << error;
  EXPECT_THAT(error, IsEmpty());
  EXPECT_EQ(::fcntl(fd, F_GETFD) & FD_CLOEXEC, FD_CLOEXEC);

  // It is the real listener: a client connecting to the path is accepted on it.
  const int client = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  const sockaddr_un address = UnixAddress(path);
  ASSERT_EQ(::connect(client, reinterpret_cast<const sockaddr*>(&address), sizeof(address)), 0)
      << std::strerror(errno);
  const int accepted = ::accept4(fd, nullptr, nullptr, SOCK_CLOEXEC);
  EXPECT_GE(accepted, 0) << std::strerror(errno);
  ::close(accepted);
  ::close(client);

  // Taken once: the variables are gone, a second call (or a child) sees no activation.
  EXPECT_EQ(getenv("LISTEN_FDS"), nullptr);
  EXPECT_EQ(getenv("LISTEN_PID"), nullptr);
  EXPECT_EQ(TakeListenSocket(path, &error), -1);
  EXPECT_THAT(error, IsEmpty());
}

TEST_F(SystemdListenTest, PathsAreComparedAfterLexicalNormalization) {
  InheritedFdSlots::Place(BoundUnixSocket(SOCK_STREAM, Path("cam0.sock"), true), 3);
  Activate(1);
  std::string error;
  EXPECT_EQ(TakeListenSocket(dir_.path() + "//./sub/../cam0.sock", &error), 3) << error;
}

TEST_F(SystemdListenTest, SocketForAnotherPathIsAnErrorNamingBothPaths) {
  const std::string unit_path = Path("cam1.sock");    // the socket unit's ListenStream=
  const std::string config_path = Path("cam0.sock");  // the config's control.socket
  InheritedFdSlots::Place(BoundUnixSocket(SOCK_STREAM, unit_path, true), 3);
  Activate(1);
  std::string error;
  EXPECT_EQ(TakeListenSocket(config_path, &error), -1);
  EXPECT_THAT(error, HasSubstr("control.socket = " + config_path));
  EXPECT_THAT(error, HasSubstr("descriptor 3 is bound to " + unit_path));
  EXPECT_THAT(error, HasSubstr("ListenStream="));
}

TEST_F(SystemdListenTest, PicksTheMatchingSocketAmongSeveral) {
  InheritedFdSlots::Place(BoundUnixSocket(SOCK_STREAM, Path("other.sock"), true), 3);
  InheritedFdSlots::Place(BoundUnixSocket(SOCK_STREAM, Path("cam0.sock"), true), 4);
  Activate(2);
  std::string error;
  EXPECT_EQ(TakeListenSocket(Path("cam0.sock"), &error), 4) << error;
  EXPECT_THAT(error, IsEmpty());
}

TEST_F(SystemdListenTest, RefusesASocketThatIsNotListening) {
  InheritedFdSlots::Place(BoundUnixSocket(SOCK_STREAM, Path("cam0.sock"), false), 3);
  Activate(1);
  std::string error;
  EXPECT_EQ(TakeListenSocket(Path("cam0.sock"), &error), -1);
  EXPECT_THAT(error, HasSubstr("descriptor 3 is an AF_UNIX stream socket bound to " +
                               Path("cam0.sock") + " that is not listening"));
}

TEST_F(SystemdListenTest, RefusesADatagramSocket) {
  InheritedFdSlots::Place(BoundUnixSocket(SOCK_DGRAM, Path("cam0.sock"), false), 3);
  Activate(1);
  std::string error;
  EXPECT_EQ(TakeListenSocket(Path("cam0.sock"), &error), -1);
  EXPECT_THAT(error, HasSubstr("descriptor 3 is an AF_UNIX socket bound to " + Path("cam0.sock") +
                               " that is not a stream socket"));
}

TEST_F(SystemdListenTest, RefusesAnInternetSocketAndANonSocket) {
  const int inet = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  ASSERT_GE(inet, 0) << std::strerror(errno);
  InheritedFdSlots::Place(inet, 3);
  int pipe_fds[2];
  ASSERT_EQ(::pipe2(pipe_fds, O_CLOEXEC), 0);
  ::close(pipe_fds[1]);
  InheritedFdSlots::Place(pipe_fds[0], 4);
  Activate(2);
  std::string error;
  EXPECT_EQ(TakeListenSocket(Path("cam0.sock"), &error), -1);
  EXPECT_THAT(error, HasSubstr("descriptor 3 is a socket of address family " +
                               std::to_string(AF_INET) + ", not AF_UNIX"));
  EXPECT_THAT(error, HasSubstr("descriptor 4 is not a socket"));
  EXPECT_THAT(error, HasSubstr("systemd passed 2 descriptors"));
}

TEST_F(SystemdListenTest, MalformedListenFdsIsAnError) {
  env_.Set("LISTEN_FDS", "three");
  env_.Set("LISTEN_PID", std::to_string(getpid()));
  std::string error;
  EXPECT_EQ(TakeListenSocket(Path("cam0.sock"), &error), -1);
  EXPECT_THAT(error, HasSubstr("$LISTEN_FDS"));
  EXPECT_THAT(error, Not(IsEmpty()));
}

}  // namespace
}  // namespace calibd
