#include "daemon/control_server.h"

#include <fcntl.h>
#include <pthread.h>
#include <sys/epoll.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstddef>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <optional>
#include <system_error>
#include <thread>
#include <unordered_map>
#include <vector>

#include <spdlog/spdlog.h>

namespace calibd {
namespace {

using json = nlohmann::json;
using Clock = std::chrono::steady_clock;

// epoll data of the two fixed descriptors; clients are numbered from kFirstClientId, never
// reused, so a stale id (a client closed earlier in the same batch) finds nothing.
constexpr uint64_t kListenId = 0;
constexpr uint64_t kWakeId = 1;
constexpr uint64_t kFirstClientId = 2;
// Connections accepted per loop iteration, so a burst of connects cannot starve the clients
// already connected (the listening socket is level-triggered and comes back).
constexpr int kMaxAcceptsPerWake = 32;
// After accept() fails for lack of descriptors or memory the listening socket stays
// readable; it is left out of the epoll set this long instead of spinning on it.
constexpr auto kAcceptPause = std::chrono::milliseconds(100);
constexpr size_t kReadChunkBytes = 64 * 1024;
// Bound on idle_timeout_s: a day, far below what a steady_clock duration can hold.
constexpr double kMaxIdleTimeoutS = 86400.0;
// SO_PEERGROUPS (Linux 4.13) as asm-generic/socket.h numbers it, for older libc headers.
#ifndef SO_PEERGROUPS
#define SO_PEERGROUPS 59
#endif

// True for 1, 10, 100, ...: what is logged of an event a peer can repeat at will, so that a
// connect loop cannot flood the journal.
bool PowerOfTen(uint64_t n) {
  uint64_t power = 1;
  while (power * 10 <= n) power *= 10;
  return n == power;
}

std::string Seconds(double s) {
  char text[32];
  std::snprintf(text, sizeof(text), "%g", s);
  return text;
}

std::string SystemError(int err) { return std::strerror(err); }

std::string FileKind(mode_t mode) {
  if (S_ISREG(mode)) return "a regular file";
  if (S_ISDIR(mode)) return "a directory";
  if (S_ISLNK(mode)) return "a symbolic link";
  if (S_ISFIFO(mode)) return "a FIFO";
  if (S_ISCHR(mode) || S_ISBLK(mode)) return "a device";
  return "not a socket";
}

bool FillAddress(const std::string& path, sockaddr_un* addr, std::string* error) {
  std::memset(addr, 0, sizeof(*addr));
  addr->sun_family = AF_UNIX;
  if (path.empty()) {
    *error = "control socket path is empty";
    return false;
  }
  if (path.size() >= sizeof(addr->sun_path)) {
    *error = "control socket path '" + path + "' is " + std::to_string(path.size()) +
             " bytes; a Unix socket path must be shorter than " +
             std::to_string(sizeof(addr->sun_path)) + " bytes";
    return false;
  }
  std::memcpy(addr->sun_path, path.data(), path.size());
  return true;
}

void CloseFd(int* fd) {
  if (*fd >= 0) ::close(*fd);
  *fd = -1;
}

}  // namespace

std::vector<std::string> ControlServerOptions::Validate() const {
  std::vector<std::string> errors;
  if (max_clients < 1) errors.push_back("max_clients = 0: must be >= 1");
  if (max_clients_per_uid < 1) errors.push_back("max_clients_per_uid = 0: must be >= 1");
  if (max_clients >= 1 && reserved_privileged >= max_clients) {
    errors.push_back("reserved_privileged = " + std::to_string(reserved_privileged) +
                     ": must be < max_clients (" + std::to_string(max_clients) +
                     "), or no unprivileged peer could ever connect");
  }
  if (!(idle_timeout_s >= 0.0 && idle_timeout_s <= kMaxIdleTimeoutS)) {
    errors.push_back("idle_timeout_s = " + Seconds(idle_timeout_s) + ": must be in [0, " +
                     Seconds(kMaxIdleTimeoutS) + "] (0 = never)");
  }
  if (max_queued_bytes_per_client < 1) {
    errors.push_back("max_queued_bytes_per_client = 0: must be >= 1");
  }
  if ((socket_mode & ~mode_t{0777}) != 0) {
    char mode[16];
    std::snprintf(mode, sizeof(mode), "%o", static_cast<unsigned>(socket_mode));
    errors.push_back(std::string("socket_mode = ") + mode +
                     ": only permission bits (0777) are allowed");
  }
  return errors;
}

// What a Responder reaches the server through: cleared by Stop(), so a reply given after the
// server is gone does nothing. `mu` is taken before the server's own lock, never after.
struct ControlServer::Channel {
  std::mutex mu;
  ControlServer::Impl* impl = nullptr;
};

struct ControlServer::Responder::State {
  std::shared_ptr<Channel> channel;
  uint64_t client_id = 0;
  json request_id;
  std::string id_text;
  std::string command;
  std::atomic<bool> done{false};

  void Deliver(json reply);
  ~State() {
    if (!done.load()) {
      Deliver(ErrorReply(request_id, ControlError{ControlErrorCode::kInternal,
                                                  "the daemon gave no answer to " + command}));
    }
  }
};

class ControlServer::Impl {
 public:
  struct Client {
    uint64_t id = 0;
    int fd = -1;
    PeerCredentials peer;
    bool privileged = false;  // IsPrivilegedPeer, as of accept
    LineReader reader;
    Clock::time_point last_active;  // last complete request line or output taken

    // Server thread only.
    std::string sending;  // being written; bytes before send_pos are gone
    size_t send_pos = 0;
    bool reading_paused = false;  // too much unsent output: requests wait
    bool input_closed = false;    // the peer shut its side; close once the output is out
    bool registered = false;      // in the epoll set
    bool awaiting = false;        // a deferred reply is outstanding: no further request read
    uint32_t epoll_mask = 0;      // as registered

    // Guarded by mu_.
    std::string queued;    // appended to by replies and Publish(), taken by the writer
    size_t in_flight = 0;  // sending.size() - send_pos, as of the writer's last update
    bool subscribed = false;
    std::vector<std::string> kinds;  // empty = all
    bool dirty = false;              // listed in dirty_
    bool dropped = false;            // too slow: to be closed by the server thread
  };

  Impl(const ControlServerOptions& options, AsyncHandler handler)
      : options_(options),
        handler_(std::move(handler)),
        // Out of range (NaN included) is refused by Validate() in Open(); never converted.
        idle_timeout_(options.idle_timeout_s > 0.0 && options.idle_timeout_s <= kMaxIdleTimeoutS
                          ? std::chrono::duration_cast<Clock::duration>(
                                std::chrono::duration<double>(options.idle_timeout_s))
                          : Clock::duration::zero()),
        read_buffer_(kReadChunkBytes) {}

  ~Impl() { Stop(); }

  bool Open(std::string* error);
  void StartThread() {
    {
      std::lock_guard lock(channel_->mu);
      channel_->impl = this;
    }
    thread_ = std::thread([this] {
      server_thread_id_ = std::this_thread::get_id();
      Loop();
    });
    pthread_setname_np(thread_.native_handle(), "calibd-control");
  }
  // A reply line for client `client_id` (Responder::State::Deliver, under channel_->mu): taken
  // at once when it is the handler's own inline answer, else queued for the server thread.
  void Complete(uint64_t client_id, std::string line);
  const std::shared_ptr<Channel>& channel() const { return channel_; }
  void Stop();
  void Publish(const std::string& kind, const json& data);

  Stats stats() const {
    std::lock_guard lock(mu_);
    return stats_;
  }
  size_t num_subscribers() const {
    std::lock_guard lock(mu_);
    return subscribers_.size();
  }
  const std::string& socket_path() const { return socket_path_; }

 private:
  bool CreateSocket(std::string* error);
  bool AdoptSocket(std::string* error);
  void Loop();
  void Accept();
  // Fills *peer from SO_PEERCRED and SO_PEERGROUPS; false (logged) if the first fails.
  bool ReadPeer(int fd, PeerCredentials* peer);
  // Empty when a new connection from `peer` may be served; else why not (the refusal line).
  std::string Refusal(const PeerCredentials& peer, bool privileged) const;
  // Closes the clients idle for idle_timeout_ and schedules the next check.
  void CloseIdle();
  void SetAcceptEnabled(bool enabled);
  // Each returns false when it closed the client (which must then not be touched).
  bool ReadFrom(Client* c);
  bool ProcessLines(Client* c);
  bool Flush(Client* c);
  void HandleLine(Client* c, const LineReader::Item& item);
  void Answer(Client* c, const ControlRequest& request, const std::string& id_text);
  // Queues the reply to c's outstanding request and counts it.
  void QueueReply(Client* c, const std::string& line);
  void Queue(Client* c, const std::string& line);
  // False (logged) when epoll_ctl failed: the caller closes the client.
  bool UpdateEpoll(Client* c);
  void ProcessDirty();
  void Close(Client* c, const char* why);
  size_t Unsent(const Client* c) {  // server thread; takes mu_
    std::lock_guard lock(mu_);
    return c->queued.size() + (c->sending.size() - c->send_pos);
  }
  void Wake() {
    const uint64_t one = 1;
    // EAGAIN means the counter is already non-zero: the loop is woken anyway.
    (void)!::write(wake_fd_, &one, sizeof(one));
  }

  const ControlServerOptions options_;
  const AsyncHandler handler_;
  const std::shared_ptr<Channel> channel_ = std::make_shared<Channel>();
  std::atomic<std::thread::id> server_thread_id_{};
  // Server thread only: the client whose handler call is running, and its inline answer.
  uint64_t inline_client_ = 0;
  std::optional<std::string> inline_line_;
  const Clock::duration idle_timeout_;  // zero: never
  std::string socket_path_;
  int listen_fd_ = -1;
  int epoll_fd_ = -1;
  int wake_fd_ = -1;
  bool created_file_ = false;  // unlink in Stop(), if it is still this file
  dev_t file_dev_ = 0;
  ino_t file_ino_ = 0;

  std::thread thread_;
  std::atomic<bool> stop_requested_{false};
  std::mutex stop_mu_;
  bool stopped_ = false;

  // Server thread only (and Stop(), after the thread has ended).
  std::unordered_map<uint64_t, std::unique_ptr<Client>> clients_;
  uint64_t next_id_ = kFirstClientId;
  std::vector<char> read_buffer_;
  bool accept_enabled_ = true;
  Clock::time_point accept_resume_at_;
  std::unordered_map<uint32_t, size_t> unprivileged_per_uid_;  // open connections
  // No client can be idle before this (it may be earlier than needed, never later).
  Clock::time_point next_idle_check_ = Clock::time_point::max();
  bool groups_unavailable_logged_ = false;
  uint64_t idle_closed_ = 0;
  uint64_t bad_events_ = 0;  // Publish() calls with data EventMessage refuses (under mu_)

  mutable std::mutex mu_;
  std::vector<Client*> subscribers_;  // clients stay alive while listed (Close() unlists)
  std::vector<uint64_t> dirty_;       // clients with new output or dropped
  // Deferred replies completed on other threads: (client id, reply line), in completion order.
  std::vector<std::pair<uint64_t, std::string>> completed_;
  bool wake_pending_ = false;
  Stats stats_;
};

bool ControlServer::Impl::Open(std::string* error) {
  if (!handler_) {
    *error = "control server: no request handler given";
    return false;
  }
  if (const std::vector<std::string> problems = options_.Validate(); !problems.empty()) {
    *error = "control server:";
    for (size_t i = 0; i < problems.size(); ++i) *error += (i ? "; " : " ") + problems[i];
    return false;
  }
  epoll_fd_ = ::epoll_create1(EPOLL_CLOEXEC);
  wake_fd_ = ::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
  if (epoll_fd_ < 0 || wake_fd_ < 0) {
    *error = "control server: cannot create epoll/eventfd: " + SystemError(errno);
    return false;
  }
  epoll_event ev{};
  ev.events = EPOLLIN;
  ev.data.u64 = kWakeId;
  if (::epoll_ctl(epoll_fd_, EPOLL_CTL_ADD, wake_fd_, &ev) != 0) {
    *error = "control server: epoll_ctl: " + SystemError(errno);
    return false;
  }
  if (!(options_.listen_fd >= 0 ? AdoptSocket(error) : CreateSocket(error))) return false;
  ev.data.u64 = kListenId;
  if (::epoll_ctl(epoll_fd_, EPOLL_CTL_ADD, listen_fd_, &ev) != 0) {
    *error = "control server: epoll_ctl on the listening socket: " + SystemError(errno);
    if (options_.listen_fd >= 0) listen_fd_ = -1;  // not adopted after all: the caller's
    return false;
  }
  return true;
}

bool ControlServer::Impl::CreateSocket(std::string* error) {
  const std::string& path = options_.socket_path;
  socket_path_ = path;
  sockaddr_un addr;
  if (!FillAddress(path, &addr, error)) return false;

  struct stat st;
  if (::lstat(path.c_str(), &st) == 0) {
    if (!S_ISSOCK(st.st_mode)) {
      *error = "control socket path '" + path + "' exists and is " + FileKind(st.st_mode) +
               ", not a socket; refusing to replace it (remove it or set control.socket)";
      return false;
    }
    // A socket file: a live daemon, or one left by a process that died. Non-blocking, so a
    // listener with a full backlog (EAGAIN) counts as alive rather than blocking Start().
    int probe = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    if (probe < 0) {
      *error = "control server: socket(): " + SystemError(errno);
      return false;
    }
    const int rc = ::connect(probe, reinterpret_cast<const sockaddr*>(&addr), sizeof(addr));
    const int err = rc == 0 ? 0 : errno;
    ::close(probe);
    if (rc == 0 || err == EAGAIN || err == EINPROGRESS) {
      *error = "another daemon is listening on " + path;
      return false;
    }
    if (err != ECONNREFUSED) {
      *error =
          "cannot tell whether the socket " + path + " is in use: connect: " + SystemError(err);
      return false;
    }
    if (::unlink(path.c_str()) != 0 && errno != ENOENT) {
      *error = "cannot remove the stale socket " + path + ": " + SystemError(errno);
      return false;
    }
    spdlog::info("control server: replaced the stale socket {}", path);
  } else if (errno != ENOENT) {
    *error = "cannot stat the control socket path " + path + ": " + SystemError(errno);
    return false;
  }

  listen_fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
  if (listen_fd_ < 0) {
    *error = "control server: socket(): " + SystemError(errno);
    return false;
  }
  // The umask decides the mode bind() gives the file; with it at ~socket_mode the file is
  // never wider than socket_mode, not even between bind() and chmod().
  const mode_t old_umask = ::umask(~options_.socket_mode & 0777);
  const int bind_rc = ::bind(listen_fd_, reinterpret_cast<const sockaddr*>(&addr), sizeof(addr));
  const int bind_err = errno;
  ::umask(old_umask);
  if (bind_rc != 0) {
    *error = bind_err == EADDRINUSE
                 ? "another daemon is listening on " + path + " (it appeared while starting)"
                 : "cannot bind the control socket " + path + ": " + SystemError(bind_err);
    return false;
  }
  created_file_ = true;
  if (::stat(path.c_str(), &st) == 0) {
    file_dev_ = st.st_dev;
    file_ino_ = st.st_ino;
  }
  // The umask can only take bits away; chmod gives exactly socket_mode.
  if (::chmod(path.c_str(), options_.socket_mode) != 0) {
    *error = "cannot chmod the control socket " + path + ": " + SystemError(errno);
    return false;
  }
  if (::listen(listen_fd_, SOMAXCONN) != 0) {
    *error = "cannot listen on the control socket " + path + ": " + SystemError(errno);
    return false;
  }
  return true;
}

bool ControlServer::Impl::AdoptSocket(std::string* error) {
  const int fd = options_.listen_fd;
  const std::string name = "listen_fd " + std::to_string(fd);
  int domain = 0, type = 0, listening = 0;
  socklen_t len = sizeof(int);
  if (::getsockopt(fd, SOL_SOCKET, SO_DOMAIN, &domain, &len) != 0) {
    *error = name + " is not a usable socket: " + SystemError(errno);
    return false;
  }
  len = sizeof(int);
  ::getsockopt(fd, SOL_SOCKET, SO_TYPE, &type, &len);
  len = sizeof(int);
  ::getsockopt(fd, SOL_SOCKET, SO_ACCEPTCONN, &listening, &len);
  if (domain != AF_UNIX || type != SOCK_STREAM || !listening) {
    *error = name +
             " is not a listening Unix stream socket (check the ListenStream= of the "
             "calibd@.socket unit)";
    return false;
  }
  const int flags = ::fcntl(fd, F_GETFL);
  if (flags < 0 || ::fcntl(fd, F_SETFL, flags | O_NONBLOCK) != 0 ||
      ::fcntl(fd, F_SETFD, FD_CLOEXEC) != 0) {
    *error = "cannot make " + name + " non-blocking: " + SystemError(errno);
    return false;
  }
  socket_path_ = options_.socket_path;
  if (socket_path_.empty()) {
    sockaddr_un addr{};
    socklen_t addr_len = sizeof(addr);
    if (::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &addr_len) == 0 &&
        addr_len > offsetof(sockaddr_un, sun_path) && addr.sun_path[0] != '\0') {
      socket_path_.assign(addr.sun_path, strnlen(addr.sun_path, sizeof(addr.sun_path)));
    }
  }
  listen_fd_ = fd;  // owned once Start() succeeds
  return true;
}

void ControlServer::Impl::Loop() {
  epoll_event events[64];
  while (!stop_requested_.load()) {
    Clock::time_point wake_at = next_idle_check_;
    if (!accept_enabled_) wake_at = std::min(wake_at, accept_resume_at_);
    int timeout_ms = -1;
    if (wake_at != Clock::time_point::max()) {
      // Rounded up, so the loop never wakes just before the deadline and spins.
      const auto left = std::chrono::ceil<std::chrono::milliseconds>(wake_at - Clock::now());
      timeout_ms = static_cast<int>(std::clamp<int64_t>(left.count(), 0, 1000 * 1000));
    }
    const int n = ::epoll_wait(epoll_fd_, events, 64, timeout_ms);
    if (n < 0) {
      if (errno == EINTR) continue;
      // Only a broken descriptor or argument (EBADF, EFAULT, EINVAL: a programmer error, never
      // a peer's doing) makes epoll_wait fail.
      spdlog::critical("control server: epoll_wait: {}", SystemError(errno));
      std::abort();
    }
    for (int i = 0; i < n && !stop_requested_.load(); ++i) {
      const uint64_t id = events[i].data.u64;
      const uint32_t ev = events[i].events;
      if (id == kWakeId) {
        uint64_t count;
        (void)!::read(wake_fd_, &count, sizeof(count));
        continue;
      }
      if (id == kListenId) {
        Accept();
        continue;
      }
      auto it = clients_.find(id);
      if (it == clients_.end()) continue;  // closed earlier in this batch
      Client* c = it->second.get();
      if ((ev & EPOLLERR) || ((ev & EPOLLHUP) && c->awaiting)) {
        // A peer gone while its reply is outstanding: nothing can reach it (and a level-
        // triggered hang-up would wake the loop until the reply came). The reply is dropped.
        Close(c, (ev & EPOLLERR) ? "socket error" : "peer closed");
        continue;
      }
      if ((ev & (EPOLLIN | EPOLLHUP)) && !c->input_closed) {
        if (!ReadFrom(c)) continue;
      }
      if (ev & (EPOLLOUT | EPOLLHUP)) Flush(c);
    }
    if (stop_requested_.load()) break;
    ProcessDirty();
    if (!accept_enabled_ && Clock::now() >= accept_resume_at_) SetAcceptEnabled(true);
    if (Clock::now() >= next_idle_check_) CloseIdle();
  }
}

void ControlServer::Impl::SetAcceptEnabled(bool enabled) {
  if (enabled == accept_enabled_) return;
  accept_enabled_ = enabled;
  if (enabled) {
    epoll_event ev{};
    ev.events = EPOLLIN;
    ev.data.u64 = kListenId;
    ::epoll_ctl(epoll_fd_, EPOLL_CTL_ADD, listen_fd_, &ev);
  } else {
    ::epoll_ctl(epoll_fd_, EPOLL_CTL_DEL, listen_fd_, nullptr);
    accept_resume_at_ = Clock::now() + kAcceptPause;
  }
}

void ControlServer::Impl::Accept() {
  for (int k = 0; k < kMaxAcceptsPerWake; ++k) {
    const int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
    if (fd < 0) {
      const int err = errno;
      if (err == EAGAIN || err == EWOULDBLOCK) return;
      if (err == EINTR || err == ECONNABORTED || err == EPROTO) continue;
      spdlog::warn("control server: accept on {}: {}; pausing new connections for {} ms",
                   socket_path_, SystemError(err), kAcceptPause.count());
      SetAcceptEnabled(false);
      return;
    }
    PeerCredentials peer;
    if (!ReadPeer(fd, &peer)) {
      ::close(fd);
      continue;
    }
    const bool privileged = IsPrivilegedPeer(peer, options_.policy);
    if (const std::string why = Refusal(peer, privileged); !why.empty()) {
      uint64_t refused;
      {
        std::lock_guard lock(mu_);  // counted before the peer can see the refusal
        refused = ++stats_.clients_refused;
      }
      // One short line fits in a fresh socket's buffer, so this send does not block.
      const std::string line =
          ToControlLine(ErrorReply(nullptr, ControlError{ControlErrorCode::kTooManyClients, why}));
      (void)!::send(fd, line.data(), line.size(), MSG_NOSIGNAL | MSG_DONTWAIT);
      ::close(fd);
      if (PowerOfTen(refused)) {
        spdlog::warn("control server: refused a connection from pid {} uid {} ({} so far): {}",
                     peer.pid, peer.uid, refused, why);
      }
      continue;
    }
    auto client = std::make_unique<Client>();
    Client* c = client.get();
    c->id = next_id_++;
    c->fd = fd;
    c->peer = std::move(peer);
    c->privileged = privileged;
    c->last_active = Clock::now();
    if (!privileged) ++unprivileged_per_uid_[c->peer.uid];
    if (!privileged && idle_timeout_ > Clock::duration::zero()) {
      next_idle_check_ = std::min(next_idle_check_, c->last_active + idle_timeout_);
    }
    clients_.emplace(c->id, std::move(client));
    {
      std::lock_guard lock(mu_);
      ++stats_.clients_accepted;
      stats_.clients_connected = clients_.size();
    }
    spdlog::debug("control server: client {} connected (pid {}, uid {}, gid {})", c->id,
                  c->peer.pid, c->peer.uid, c->peer.gid);
    Queue(c, ToControlLine(GreetingMessage(options_.daemon_version)));
    if (!UpdateEpoll(c)) {  // registers it
      Close(c, "epoll_ctl failed");
      continue;
    }
    Flush(c);
  }
}

bool ControlServer::Impl::ReadPeer(int fd, PeerCredentials* peer) {
  ucred cred{};
  socklen_t len = sizeof(cred);
  if (::getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cred, &len) != 0) {
    spdlog::warn("control server: SO_PEERCRED on a new connection: {}; closing it",
                 SystemError(errno));
    return false;
  }
  peer->uid = cred.uid;
  peer->gid = cred.gid;
  peer->pid = cred.pid;
  // The peer's supplementary groups as of its connect(); ERANGE tells the size needed.
  std::vector<gid_t> groups(32);
  for (int attempt = 0; attempt < 2; ++attempt) {
    len = static_cast<socklen_t>(groups.size() * sizeof(gid_t));
    if (::getsockopt(fd, SOL_SOCKET, SO_PEERGROUPS, groups.data(), &len) == 0) {
      groups.resize(len / sizeof(gid_t));
      peer->groups.assign(groups.begin(), groups.end());
      return true;
    }
    if (errno != ERANGE) break;
    groups.resize(len / sizeof(gid_t) + 1);
  }
  if (!groups_unavailable_logged_) {
    groups_unavailable_logged_ = true;
    spdlog::warn(
        "control server: SO_PEERGROUPS unavailable ({}): control.allow_gids matches peers' "
        "primary gid only, not their supplementary groups (needs Linux >= 4.13)",
        SystemError(errno));
  }
  return true;
}

std::string ControlServer::Impl::Refusal(const PeerCredentials& peer, bool privileged) const {
  const size_t open = clients_.size();
  if (open >= options_.max_clients) {
    return "too many control clients: calibd serves at most " +
           std::to_string(options_.max_clients) + " at once (control.max_clients); try again later";
  }
  if (privileged) return "";
  if (open >= options_.max_clients - options_.reserved_privileged) {
    return "too many control clients: the " +
           std::to_string(options_.max_clients - options_.reserved_privileged) +
           " connections open to unprivileged peers are in use (control.max_clients = " +
           std::to_string(options_.max_clients) + ", of which control.reserved_privileged = " +
           std::to_string(options_.reserved_privileged) +
           " are kept for root, the daemon's user and control.allow_uids / allow_gids); try "
           "again later";
  }
  const auto it = unprivileged_per_uid_.find(peer.uid);
  if (it != unprivileged_per_uid_.end() && it->second >= options_.max_clients_per_uid) {
    return "too many control clients: uid " + std::to_string(peer.uid) + " already holds " +
           std::to_string(it->second) + " connections, the most one user may " +
           "(control.max_clients_per_uid = " + std::to_string(options_.max_clients_per_uid) +
           "); close one and try again";
  }
  return "";
}

void ControlServer::Impl::CloseIdle() {
  next_idle_check_ = Clock::time_point::max();
  if (idle_timeout_ <= Clock::duration::zero()) return;
  const Clock::time_point now = Clock::now();
  std::vector<Client*> idle;
  {
    std::lock_guard lock(mu_);  // `subscribed` is guarded by it
    for (auto& [id, c] : clients_) {
      if (c->privileged || c->subscribed || c->dropped || c->awaiting) continue;
      const Clock::time_point due = c->last_active + idle_timeout_;
      if (due <= now) {
        idle.push_back(c.get());
      } else {
        next_idle_check_ = std::min(next_idle_check_, due);
      }
    }
  }
  for (Client* c : idle) {
    Queue(c,
          ToControlLine(ErrorReply(
              nullptr, ControlError{ControlErrorCode::kIdleTimeout,
                                    "closed: no request for " + Seconds(options_.idle_timeout_s) +
                                        " s (control.idle_timeout_s); reconnect to go on"})));
    {
      std::lock_guard lock(mu_);
      ++stats_.clients_closed_idle;
    }
    if (PowerOfTen(++idle_closed_)) {
      spdlog::info("control server: closed client {} (pid {}, uid {}): idle for {} s ({} so far)",
                   c->id, c->peer.pid, c->peer.uid, Seconds(options_.idle_timeout_s), idle_closed_);
    }
    // One attempt to get the line out; Flush() may already close it (the peer is gone).
    if (Flush(c)) Close(c, "idle");
  }
}

bool ControlServer::Impl::ReadFrom(Client* c) {
  if (c->reading_paused) return true;
  const ssize_t n = ::recv(c->fd, read_buffer_.data(), read_buffer_.size(), 0);
  if (n > 0) {
    c->reader.Append(std::string_view(read_buffer_.data(), static_cast<size_t>(n)));
    return ProcessLines(c) && Flush(c);
  }
  if (n == 0) {
    // The peer shut its side (an unfinished line is dropped); its replies still go out, as a
    // client that shuts down writing after its last request expects.
    c->input_closed = true;
    return Flush(c);
  }
  if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) return true;
  Close(c, "read error");
  return false;
}

bool ControlServer::Impl::ProcessLines(Client* c) {
  LineReader::Item item;
  while (true) {
    if (c->awaiting) break;  // the next request waits for the outstanding reply
    if (Unsent(c) > options_.max_queued_bytes_per_client) {
      // The client sends faster than it reads: leave its requests in the socket until it
      // catches up, rather than buffering replies without bound.
      c->reading_paused = true;
      break;
    }
    if (!c->reader.Next(&item)) break;
    HandleLine(c, item);
  }
  return true;
}

void ControlServer::Impl::HandleLine(Client* c, const LineReader::Item& item) {
  c->last_active = Clock::now();  // a complete line, even a bad one, is not idleness
  if (item.kind == LineReader::Kind::kTooLong) {
    {
      std::lock_guard lock(mu_);
      ++stats_.requests_handled;
      ++stats_.lines_too_long;
    }
    Queue(c, ToControlReplyLine(ErrorReply(nullptr, LineTooLongError()), "null"));
    return;
  }
  ParsedControlRequest parsed = ParseControlRequest(item.line);
  if (!parsed.ok) {
    {
      std::lock_guard lock(mu_);
      ++stats_.requests_handled;
      ++stats_.request_errors;
    }
    Queue(c, ToControlReplyLine(ErrorReply(parsed.id, parsed.error), parsed.id_text));
    return;
  }
  const ControlRequest& request = parsed.request;
  if (request.command == ControlCommand::kSubscribe) {
    const std::vector<std::string>& kinds =
        request.events.empty() ? ControlEventKinds() : request.events;
    const std::string line =
        ToControlReplyLine(OkReply(request.id, {{"events", kinds}}), request.id_text);
    // The reply is queued in the same critical section that registers the subscriber, so
    // every event reaches the client after the reply, none before.
    std::lock_guard lock(mu_);
    ++stats_.requests_handled;
    if (c->dropped) return;
    c->queued += line;
    c->kinds = request.events;
    if (!c->subscribed) {
      c->subscribed = true;
      subscribers_.push_back(c);
      stats_.subscribers = subscribers_.size();
    }
    return;
  }
  if (std::optional<ControlError> denied =
          CheckPermission(request.command, c->peer, options_.policy)) {
    {
      std::lock_guard lock(mu_);
      ++stats_.requests_handled;
      ++stats_.permission_denied;
    }
    Queue(c, ToControlReplyLine(ErrorReply(request.id, *denied), request.id_text));
    return;
  }
  c->awaiting = true;
  inline_client_ = c->id;
  inline_line_.reset();
  Answer(c, request, request.id_text);
  inline_client_ = 0;
  if (inline_line_) {  // answered at once (or the handler dropped the request)
    QueueReply(c, *inline_line_);
    inline_line_.reset();
  }
}

void ControlServer::Impl::QueueReply(Client* c, const std::string& line) {
  c->awaiting = false;
  {
    std::lock_guard lock(mu_);
    ++stats_.requests_handled;
    ++stats_.handler_calls;
  }
  Queue(c, line);
}

void ControlServer::Impl::Answer(Client* c, const ControlRequest& request,
                                 const std::string& id_text) {
  auto state = std::make_shared<Responder::State>();
  state->channel = channel_;
  state->client_id = c->id;
  state->request_id = request.id;
  state->id_text = id_text;
  state->command = ControlCommandName(request.command);
  const std::string& command = state->command;
  const Responder respond(state);
  try {
    handler_(request, c->peer, respond);
  } catch (const std::exception& e) {
    spdlog::error("control server: the handler failed on {}: {}", command, e.what());
    respond(ErrorReply(request.id,
                       ControlError{ControlErrorCode::kInternal,
                                    "the daemon failed to answer " + command + ": " + e.what()}));
  } catch (...) {
    spdlog::error("control server: the handler failed on {} (unknown exception)", command);
    respond(ErrorReply(request.id, ControlError{ControlErrorCode::kInternal,
                                                "the daemon failed to answer " + command}));
  }
}

void ControlServer::Impl::Complete(uint64_t client_id, std::string line) {
  if (std::this_thread::get_id() == server_thread_id_.load() && client_id == inline_client_) {
    inline_line_ = std::move(line);
    return;
  }
  bool wake = false;
  {
    std::lock_guard lock(mu_);
    completed_.emplace_back(client_id, std::move(line));
    if (!wake_pending_) {
      wake_pending_ = true;
      wake = true;
    }
  }
  if (wake) Wake();
}

void ControlServer::Responder::State::Deliver(json reply) {
  if (done.exchange(true)) return;  // the first answer counts
  if (!reply.is_object()) {
    spdlog::error("control server: the handler answered {} with a {}, not an object", command,
                  reply.type_name());
    reply = ErrorReply(request_id, ControlError{ControlErrorCode::kInternal,
                                                "the daemon built no valid reply to " + command});
  }
  // The request's own id text, whatever id the handler put in: echoed exactly.
  std::string line = ToControlReplyLine(std::move(reply), id_text);
  std::lock_guard lock(channel->mu);
  if (channel->impl != nullptr) channel->impl->Complete(client_id, std::move(line));
}

void ControlServer::Responder::operator()(json reply) const {
  if (state_) state_->Deliver(std::move(reply));
}

void ControlServer::Impl::Queue(Client* c, const std::string& line) {
  std::lock_guard lock(mu_);
  if (!c->dropped) c->queued += line;
}

bool ControlServer::Impl::Flush(Client* c) {
  bool blocked = false;  // the socket took all it could for now
  while (true) {
    while (true) {
      if (c->send_pos == c->sending.size()) {
        c->sending.clear();
        c->send_pos = 0;
        {
          // Swapping keeps both buffers' capacity: no allocation per write once warmed up.
          std::lock_guard lock(mu_);
          c->sending.swap(c->queued);
          c->in_flight = c->sending.size();
        }
        if (c->sending.empty()) break;
      }
      const ssize_t n = ::send(c->fd, c->sending.data() + c->send_pos,
                               c->sending.size() - c->send_pos, MSG_NOSIGNAL | MSG_DONTWAIT);
      if (n > 0) {
        c->send_pos += static_cast<size_t>(n);
        c->last_active = Clock::now();  // the peer takes its output: not idle
        continue;
      }
      if (n < 0 && errno == EINTR) continue;
      if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
        blocked = true;
        break;
      }
      Close(c, n < 0 && errno == EPIPE ? "peer closed" : "write error");
      return false;
    }
    if (c->reading_paused && Unsent(c) <= options_.max_queued_bytes_per_client / 2) {
      // Caught up: answer the requests that waited (may pause again), then write the replies.
      c->reading_paused = false;
      ProcessLines(c);
      if (!blocked) continue;
    }
    break;
  }
  {
    std::lock_guard lock(mu_);
    c->in_flight = c->sending.size() - c->send_pos;
  }
  if (c->input_closed && !c->reading_paused && !c->awaiting && Unsent(c) == 0) {
    Close(c, "peer closed");
    return false;
  }
  if (!UpdateEpoll(c)) {
    Close(c, "epoll_ctl failed");
    return false;
  }
  return true;
}

bool ControlServer::Impl::UpdateEpoll(Client* c) {
  uint32_t mask = 0;
  if (!c->reading_paused && !c->input_closed && !c->awaiting) mask |= EPOLLIN;
  if (c->send_pos < c->sending.size()) mask |= EPOLLOUT;
  if (c->registered && c->epoll_mask == mask) return true;
  // An empty mask still reports EPOLLHUP/EPOLLERR, all a paused, written-out client needs.
  epoll_event ev{};
  ev.events = mask;
  ev.data.u64 = c->id;
  if (::epoll_ctl(epoll_fd_, c->registered ? EPOLL_CTL_MOD : EPOLL_CTL_ADD, c->fd, &ev) != 0) {
    // Not only a programmer error: ENOMEM, or ENOSPC past fs.epoll.max_user_watches, which
    // many connections can reach. That client is closed; the others are served on.
    spdlog::error("control server: epoll_ctl on client {}: {}; closing it", c->id,
                  SystemError(errno));
    return false;
  }
  c->registered = true;
  c->epoll_mask = mask;
  return true;
}

void ControlServer::Impl::ProcessDirty() {
  std::vector<uint64_t> ids;
  std::vector<std::pair<uint64_t, std::string>> completed;
  {
    std::lock_guard lock(mu_);
    ids.swap(dirty_);
    completed.swap(completed_);
    wake_pending_ = false;
    for (uint64_t id : ids) {
      auto it = clients_.find(id);
      if (it != clients_.end()) it->second->dirty = false;
    }
  }
  for (uint64_t id : ids) {
    auto it = clients_.find(id);
    if (it == clients_.end()) continue;
    Client* c = it->second.get();
    bool dropped;
    {
      std::lock_guard lock(mu_);
      dropped = c->dropped;
    }
    if (dropped) {
      Close(c, "too slow");
    } else {
      Flush(c);
    }
  }
  for (auto& [id, line] : completed) {
    auto it = clients_.find(id);
    if (it == clients_.end()) continue;  // closed while its reply was outstanding
    Client* c = it->second.get();
    if (!c->awaiting) continue;  // not expected: one reply per request line
    QueueReply(c, line);
    // The requests that waited behind it, then the replies out.
    ProcessLines(c);
    Flush(c);
  }
}

void ControlServer::Impl::Close(Client* c, const char* why) {
  bool dropped;
  {
    std::lock_guard lock(mu_);
    if (c->subscribed) {
      subscribers_.erase(std::remove(subscribers_.begin(), subscribers_.end(), c),
                         subscribers_.end());
      stats_.subscribers = subscribers_.size();
    }
    dropped = c->dropped;
    stats_.clients_connected = clients_.size() - 1;
  }
  if (!c->privileged) {
    if (auto it = unprivileged_per_uid_.find(c->peer.uid);
        it != unprivileged_per_uid_.end() && --it->second == 0) {
      unprivileged_per_uid_.erase(it);
    }
  }
  if (dropped) {
    spdlog::warn(
        "control server: dropped subscriber {} (pid {}, uid {}): it read too slowly and more "
        "than {} bytes waited for it",
        c->id, c->peer.pid, c->peer.uid, options_.max_queued_bytes_per_client);
  } else {
    spdlog::debug("control server: client {} closed ({})", c->id, why);
  }
  if (c->registered) ::epoll_ctl(epoll_fd_, EPOLL_CTL_DEL, c->fd, nullptr);
  ::close(c->fd);
  clients_.erase(c->id);
}

void ControlServer::Impl::Publish(const std::string& kind, const json& data) {
  if (const std::string problem = EventDataProblem(data); !problem.empty()) {
    // A daemon bug, not the subscribers' business to crash over: they get EventMessage's
    // internal-error event; the journal gets a line now and then.
    uint64_t bad;
    {
      std::lock_guard lock(mu_);
      bad = ++bad_events_;
    }
    if (PowerOfTen(bad)) {
      spdlog::error("control server: an invalid {} event was published: {} ({} so far)",
                    kind.substr(0, 64), problem, bad);
    }
  }
  {
    std::lock_guard lock(mu_);
    ++stats_.events_published;
    if (subscribers_.empty()) return;
  }
  // Formatted once, outside the lock, whatever the number of subscribers.
  const std::string line = ToControlLine(EventMessage(kind, data));
  bool wake = false;
  {
    std::lock_guard lock(mu_);
    bool any_dropped = false;
    for (Client* c : subscribers_) {
      if (!c->kinds.empty() &&
          std::find(c->kinds.begin(), c->kinds.end(), kind) == c->kinds.end()) {
        continue;
      }
      if (c->queued.size() + c->in_flight + line.size() > options_.max_queued_bytes_per_client) {
        c->dropped = true;
        std::string().swap(c->queued);
        ++stats_.subscribers_dropped_slow;
        any_dropped = true;
      } else {
        c->queued += line;
        ++stats_.events_queued;
      }
      if (!c->dirty) {
        c->dirty = true;
        dirty_.push_back(c->id);
      }
    }
    if (any_dropped) {
      // Unlisted now, so no further event is queued for them; the server thread closes them.
      for (Client* c : subscribers_) {
        if (c->dropped) c->subscribed = false;
      }
      subscribers_.erase(std::remove_if(subscribers_.begin(), subscribers_.end(),
                                        [](const Client* c) { return c->dropped; }),
                         subscribers_.end());
      stats_.subscribers = subscribers_.size();
    }
    if (!dirty_.empty() && !wake_pending_) {
      wake_pending_ = true;
      wake = true;
    }
  }
  if (wake) Wake();
}

void ControlServer::Impl::Stop() {
  std::lock_guard stop_lock(stop_mu_);
  if (stopped_) return;
  {
    // From now on a Responder does nothing (it may outlive the server).
    std::lock_guard lock(channel_->mu);
    channel_->impl = nullptr;
  }
  if (thread_.joinable()) {
    if (std::this_thread::get_id() == thread_.get_id()) {
      // A programmer error (the handler's code), never a peer's: joining itself would hang.
      std::fprintf(stderr, "%s:%d: ControlServer::Stop() called from its own handler\n", __FILE__,
                   __LINE__);
      std::abort();
    }
    stop_requested_ = true;
    Wake();
    thread_.join();
  }
  stopped_ = true;
  {
    // Unlisted first: a Publish() racing with Stop() must not reach a client being freed
    // (and with no subscriber it never touches the eventfd closed below).
    std::lock_guard lock(mu_);
    subscribers_.clear();
    dirty_.clear();
  }
  for (auto& [id, c] : clients_) {
    // One attempt, without waiting: a reply or event already queued may still reach a client
    // that reads, but a stuck one cannot hold up the daemon's exit.
    std::string rest = c->sending.substr(std::min(c->send_pos, c->sending.size()));
    {
      std::lock_guard lock(mu_);
      rest += c->queued;
    }
    if (!rest.empty()) (void)!::send(c->fd, rest.data(), rest.size(), MSG_NOSIGNAL | MSG_DONTWAIT);
    ::close(c->fd);
  }
  clients_.clear();
  unprivileged_per_uid_.clear();
  {
    std::lock_guard lock(mu_);
    stats_.clients_connected = 0;
    stats_.subscribers = 0;
  }
  CloseFd(&listen_fd_);
  CloseFd(&epoll_fd_);
  CloseFd(&wake_fd_);
  if (created_file_) {
    // Only the file this server bound: if a newer daemon replaced it, it is not ours.
    struct stat st;
    if (::lstat(socket_path_.c_str(), &st) == 0 && S_ISSOCK(st.st_mode) && st.st_dev == file_dev_ &&
        st.st_ino == file_ino_) {
      ::unlink(socket_path_.c_str());
    }
    created_file_ = false;
  }
}

// ---------------------------------------------------------------------------------------

ControlServer::ControlServer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

ControlServer::~ControlServer() { Stop(); }

std::unique_ptr<ControlServer> ControlServer::Start(const ControlServerOptions& options,
                                                    Handler handler, std::string* error) {
  AsyncHandler async;
  if (handler) {
    async = [handler = std::move(handler)](const ControlRequest& request,
                                           const PeerCredentials& peer,
                                           Responder respond) { respond(handler(request, peer)); };
  }
  return StartAsync(options, std::move(async), error);
}

std::unique_ptr<ControlServer> ControlServer::StartAsync(const ControlServerOptions& options,
                                                         AsyncHandler handler, std::string* error) {
  std::string local_error;
  if (error == nullptr) error = &local_error;
  auto impl = std::make_unique<Impl>(options, std::move(handler));
  if (!impl->Open(error)) {
    impl->Stop();  // closes what was opened, unlinks a file it bound
    return nullptr;
  }
  try {
    impl->StartThread();
  } catch (const std::system_error& e) {  // no thread could be created (EAGAIN)
    *error = std::string("control server: cannot start its thread: ") + e.what();
    impl->Stop();
    return nullptr;
  }
  return std::unique_ptr<ControlServer>(new ControlServer(std::move(impl)));
}

void ControlServer::Stop() { impl_->Stop(); }

void ControlServer::Publish(const std::string& kind, const nlohmann::json& data) {
  impl_->Publish(kind, data);
}

ControlServer::Stats ControlServer::stats() const { return impl_->stats(); }

size_t ControlServer::num_subscribers() const { return impl_->num_subscribers(); }

const std::string& ControlServer::socket_path() const { return impl_->socket_path(); }

}  // namespace calibd
