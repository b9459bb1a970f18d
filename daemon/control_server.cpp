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
#include <cstddef>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <optional>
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

class ControlServer::Impl {
 public:
  struct Client {
    uint64_t id = 0;
    int fd = -1;
    PeerCredentials peer;
    LineReader reader;

    // Server thread only.
    std::string sending;  // being written; bytes before send_pos are gone
    size_t send_pos = 0;
    bool reading_paused = false;  // too much unsent output: requests wait
    bool input_closed = false;    // the peer shut its side; close once the output is out
    bool registered = false;      // in the epoll set
    uint32_t epoll_mask = 0;      // as registered

    // Guarded by mu_.
    std::string queued;      // appended to by replies and Publish(), taken by the writer
    size_t in_flight = 0;    // sending.size() - send_pos, as of the writer's last update
    bool subscribed = false;
    std::vector<std::string> kinds;  // empty = all
    bool dirty = false;              // listed in dirty_
    bool dropped = false;            // too slow: to be closed by the server thread
  };

  Impl(const ControlServerOptions& options, Handler handler)
      : options_(options), handler_(std::move(handler)), read_buffer_(kReadChunkBytes) {}

  ~Impl() { Stop(); }

  bool Open(std::string* error);
  void StartThread() {
    thread_ = std::thread([this] { Loop(); });
    pthread_setname_np(thread_.native_handle(), "calibd-control");
  }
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
  void SetAcceptEnabled(bool enabled);
  // Each returns false when it closed the client (which must then not be touched).
  bool ReadFrom(Client* c);
  bool ProcessLines(Client* c);
  bool Flush(Client* c);
  void HandleLine(Client* c, const LineReader::Item& item);
  json Answer(Client* c, const ControlRequest& request);
  void Queue(Client* c, const std::string& line);
  void UpdateEpoll(Client* c);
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
  const Handler handler_;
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

  mutable std::mutex mu_;
  std::vector<Client*> subscribers_;  // clients stay alive while listed (Close() unlists)
  std::vector<uint64_t> dirty_;       // clients with new output or dropped
  bool wake_pending_ = false;
  Stats stats_;
};

bool ControlServer::Impl::Open(std::string* error) {
  if (!handler_) {
    *error = "control server: no request handler given";
    return false;
  }
  if (options_.max_clients < 1) {
    *error = "control server: max_clients = 0: must be >= 1";
    return false;
  }
  if (options_.max_queued_bytes_per_client < 1) {
    *error = "control server: max_queued_bytes_per_client = 0: must be >= 1";
    return false;
  }
  if ((options_.socket_mode & ~mode_t{0777}) != 0) {
    char mode[16];
    std::snprintf(mode, sizeof(mode), "%o", static_cast<unsigned>(options_.socket_mode));
    *error = std::string("control server: socket_mode = ") + mode +
             ": only permission bits (0777) are allowed";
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
      *error = "cannot tell whether the socket " + path + " is in use: connect: " +
               SystemError(err);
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
    *error = name + " is not a listening Unix stream socket (check the ListenStream= of the "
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
    int timeout_ms = -1;
    if (!accept_enabled_) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          accept_resume_at_ - Clock::now());
      timeout_ms = static_cast<int>(std::max<int64_t>(0, left.count()) + 1);
    }
    const int n = ::epoll_wait(epoll_fd_, events, 64, timeout_ms);
    if (n < 0) {
      if (errno == EINTR) continue;
      // Only a broken descriptor (a programmer error) makes epoll_wait fail.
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
      if (ev & EPOLLERR) {
        Close(c, "socket error");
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
    if (clients_.size() >= options_.max_clients) {
      // One short line fits in a fresh socket's buffer, so this send does not block.
      const std::string line = ToControlLine(ErrorReply(
          nullptr, ControlError{ControlErrorCode::kInternal,
                                "too many control clients: calibd serves at most " +
                                    std::to_string(options_.max_clients) +
                                    " at once; try again later"}));
      (void)!::send(fd, line.data(), line.size(), MSG_NOSIGNAL | MSG_DONTWAIT);
      ::close(fd);
      uint64_t refused;
      {
        std::lock_guard lock(mu_);
        refused = ++stats_.clients_refused;
      }
      // Logged at the 1st, 10th, 100th... refusal: a connect loop must not flood the journal.
      uint64_t power = 1;
      while (power * 10 <= refused) power *= 10;
      if (refused == power) {
        spdlog::warn("control server: {} already has {} clients; refused a connection ({} so far)",
                     socket_path_, options_.max_clients, refused);
      }
      continue;
    }
    ucred cred{};
    socklen_t len = sizeof(cred);
    if (::getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cred, &len) != 0) {
      spdlog::warn("control server: SO_PEERCRED on a new connection: {}; closing it",
                   SystemError(errno));
      ::close(fd);
      continue;
    }
    auto client = std::make_unique<Client>();
    Client* c = client.get();
    c->id = next_id_++;
    c->fd = fd;
    c->peer.uid = cred.uid;
    c->peer.gid = cred.gid;
    c->peer.pid = cred.pid;
    clients_.emplace(c->id, std::move(client));
    {
      std::lock_guard lock(mu_);
      ++stats_.clients_accepted;
      stats_.clients_connected = clients_.size();
    }
    spdlog::debug("control server: client {} connected (pid {}, uid {}, gid {})", c->id,
                  c->peer.pid, c->peer.uid, c->peer.gid);
    Queue(c, ToControlLine(GreetingMessage(options_.daemon_version)));
    UpdateEpoll(c);  // registers it
    Flush(c);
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
  if (item.kind == LineReader::Kind::kTooLong) {
    {
      std::lock_guard lock(mu_);
      ++stats_.requests_handled;
      ++stats_.lines_too_long;
    }
    Queue(c, ToControlLine(ErrorReply(nullptr, LineTooLongError())));
    return;
  }
  ParsedControlRequest parsed = ParseControlRequest(item.line);
  if (!parsed.ok) {
    {
      std::lock_guard lock(mu_);
      ++stats_.requests_handled;
      ++stats_.request_errors;
    }
    Queue(c, ToControlLine(ErrorReply(parsed.id, parsed.error)));
    return;
  }
  const ControlRequest& request = parsed.request;
  if (request.command == ControlCommand::kSubscribe) {
    const std::vector<std::string>& kinds =
        request.events.empty() ? ControlEventKinds() : request.events;
    const std::string line = ToControlLine(OkReply(request.id, {{"events", kinds}}));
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
  if (std::optional<ControlError> denied = CheckPermission(request.command, c->peer,
                                                           options_.policy)) {
    {
      std::lock_guard lock(mu_);
      ++stats_.requests_handled;
      ++stats_.permission_denied;
    }
    Queue(c, ToControlLine(ErrorReply(request.id, *denied)));
    return;
  }
  json reply = Answer(c, request);
  {
    std::lock_guard lock(mu_);
    ++stats_.requests_handled;
    ++stats_.handler_calls;
  }
  Queue(c, ToControlLine(reply));
}

json ControlServer::Impl::Answer(Client* c, const ControlRequest& request) {
  const std::string command = ControlCommandName(request.command);
  try {
    json reply = handler_(request, c->peer);
    if (reply.is_object()) return reply;
    spdlog::error("control server: the handler answered {} with a {}, not an object", command,
                  reply.type_name());
    return ErrorReply(request.id,
                      ControlError{ControlErrorCode::kInternal,
                                   "the daemon built no valid reply to " + command});
  } catch (const std::exception& e) {
    spdlog::error("control server: the handler failed on {}: {}", command, e.what());
    return ErrorReply(request.id, ControlError{ControlErrorCode::kInternal,
                                               "the daemon failed to answer " + command + ": " +
                                                   e.what()});
  } catch (...) {
    spdlog::error("control server: the handler failed on {} (unknown exception)", command);
    return ErrorReply(request.id,
                      ControlError{ControlErrorCode::kInternal,
                                   "the daemon failed to answer " + command});
  }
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
  if (c->input_closed && !c->reading_paused && Unsent(c) == 0) {
    Close(c, "peer closed");
    return false;
  }
  UpdateEpoll(c);
  return true;
}

void ControlServer::Impl::UpdateEpoll(Client* c) {
  uint32_t mask = 0;
  if (!c->reading_paused && !c->input_closed) mask |= EPOLLIN;
  if (c->send_pos < c->sending.size()) mask |= EPOLLOUT;
  if (c->registered && c->epoll_mask == mask) return;
  // An empty mask still reports EPOLLHUP/EPOLLERR, all a paused, written-out client needs.
  epoll_event ev{};
  ev.events = mask;
  ev.data.u64 = c->id;
  if (::epoll_ctl(epoll_fd_, c->registered ? EPOLL_CTL_MOD : EPOLL_CTL_ADD, c->fd, &ev) != 0) {
    // Only a programmer error (a closed descriptor) can make this fail.
    spdlog::critical("control server: epoll_ctl on client {}: {}", c->id, SystemError(errno));
    std::abort();
  }
  c->registered = true;
  c->epoll_mask = mask;
}

void ControlServer::Impl::ProcessDirty() {
  std::vector<uint64_t> ids;
  {
    std::lock_guard lock(mu_);
    ids.swap(dirty_);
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
  if (dropped) {
    spdlog::warn(
        "control server: dropped subscriber {} (pid {}, uid {}): it read too slowly and more "
        "than {} bytes waited for it",
        c->id, c->peer.pid, c->peer.uid, options_.max_queued_bytes_per_client);
  } else {
    spdlog::debug("control server: client {} closed ({})", c->id, why);
  }
  ::epoll_ctl(epoll_fd_, EPOLL_CTL_DEL, c->fd, nullptr);
  ::close(c->fd);
  clients_.erase(c->id);
}

void ControlServer::Impl::Publish(const std::string& kind, const json& data) {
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
      if (!c->kinds.empty() && std::find(c->kinds.begin(), c->kinds.end(), kind) == c->kinds.end()) {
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
  if (thread_.joinable()) {
    if (std::this_thread::get_id() == thread_.get_id()) {
      std::fprintf(stderr, "%s:%d: ControlServer::Stop() called from its own handler\n",
                   __FILE__, __LINE__);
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
    if (::lstat(socket_path_.c_str(), &st) == 0 && S_ISSOCK(st.st_mode) &&
        st.st_dev == file_dev_ && st.st_ino == file_ino_) {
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
  std::string local_error;
  if (error == nullptr) error = &local_error;
  auto impl = std::make_unique<Impl>(options, std::move(handler));
  if (!impl->Open(error)) {
    impl->Stop();  // closes what was opened, unlinks a file it bound
    return nullptr;
  }
  impl->StartThread();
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
