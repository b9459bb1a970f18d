// The control server: calibd's Unix stream socket, speaking the line protocol of
// protocol/control_protocol.h to many clients at once from ONE thread (an epoll loop over
// non-blocking sockets, woken by an eventfd).
//
// Per connection: SO_PEERCRED and SO_PEERGROUPS are read on accept, the connection limits
// below are checked, and the greeting line is sent. Each request
// line is parsed (ParseControlRequest); a bad line, a too-long line (LineTooLongError) or a
// mutating command from a peer without permission (CheckPermission) is answered with an error
// reply by the server itself and the connection goes on. `subscribe` is handled by the server
// too (it records the event kinds). Every other request goes to the Handler, whose reply is
// sent as is, with the request's id written exactly as the client sent it
// (ToControlReplyLine). Replies come in request order.
//
// Connection limits, so that no unprivileged user can lock the operator out. A peer is
// privileged when IsPrivilegedPeer() says so (root, the daemon's user, control.allow_uids /
// control.allow_gids). A connection over a limit gets one line, {"id":null,"ok":false,
// "error":{"code":"too_many_clients","message":<which limit, its config key and value>}},
// instead of the greeting, and is closed:
//   - max_clients: connections served at once, privileged or not;
//   - reserved_privileged: of those, slots only privileged peers may take: an unprivileged
//     peer is refused once max_clients - reserved_privileged connections are open;
//   - max_clients_per_uid: connections one unprivileged uid may hold at once (privileged peers
//     are bounded by max_clients only). Under systemd's PrivateUsers=yes every peer looks like
//     uid 65534, so this then bounds all unprivileged peers together.
// Idle unprivileged connections are closed: a connection is idle while it is not subscribed
// and it has neither sent a complete request line (a bad or too-long line counts, an
// unfinished one does not) nor taken any of its pending output (a reply being written that
// the peer reads); after idle_timeout_s of that it is sent {"id":null,"ok":false,"error":
// {"code":"idle_timeout",...}} (one attempt, without waiting) and closed. A subscriber is
// never idle: it waits for events by design, and one that stops reading is dropped by the
// output bound below instead. Privileged peers are never closed for idleness: they cannot
// take an unprivileged user's slot, and the operator's tools (a line controller holding one
// connection, calibctl or a test waiting on another) may rightly be quiet for minutes.
//
// Output is buffered per client and written as the socket accepts it, so nothing a client
// does (or fails to do) ever blocks the loop, the handler's caller or Publish():
//   - a subscriber whose unsent bytes would exceed max_queued_bytes_per_client when an event
//     is published is disconnected and counted (Stats::subscribers_dropped_slow);
//   - a client that pipelines requests without reading the replies is throttled instead: the
//     server stops reading its requests while its unsent replies exceed that bound.
//
// Deferred replies: the handler (an AsyncHandler) is given a Responder and may answer later,
// from any thread. While a client's reply is outstanding the server reads no further request
// of that client (its lines wait in the socket), so each client's replies keep request order;
// every other client is served meanwhile. A completed reply is queued under the server's lock
// and the server thread is woken through the eventfd (as for Publish) to write it. A client
// waiting for a reply is never closed for idleness; one that shuts its side still gets it.
//
// Threads: Start() spawns the server thread; Publish(), stats(), num_subscribers(), Stop() and
// a Responder may be called from any thread (Stop() not from the handler). The handler runs on
// the server thread, so while it runs no other client is served: it must be quick (the
// daemon's handler copies state under a short lock, and hands anything that waits, for a
// worker or the disk, to a thread of its own that answers through the Responder) and must not
// call Stop().
#pragma once

#include <sys/types.h>

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "protocol/control_protocol.h"

namespace calibd {

struct ControlServerOptions {
  // Path of the socket to create (ControlConfig::socket); shorter than sizeof(sun_path) (108
  // bytes). An existing socket file there is replaced only if nothing answers on it (a stale
  // file left by a crash); anything else at the path makes Start() fail and is left alone.
  // With listen_fd >= 0 it is only used in messages (and filled in from the socket when
  // empty).
  std::string socket_path;
  // A listening Unix stream socket inherited from systemd socket activation (sd_listen_fds),
  // or -1. When given, it is used as is: not bound, not chmod'ed, never unlinked. Once Start()
  // succeeds the server owns the descriptor (sets it non-blocking, closes it in Stop()); when
  // Start() fails it is left open for the caller.
  int listen_fd = -1;
  // Permission bits of the socket file created. Read-only commands are open to anyone who can
  // connect, so this (with the directory's permissions) is what keeps strangers out.
  mode_t socket_mode = 0660;
  // Who may run mutating commands (CheckPermission).
  AccessPolicy policy;
  // Sent in the greeting (GreetingMessage).
  std::string daemon_version;
  // Connections served at once (see "Connection limits" above); one more is sent a
  // too_many_clients line and closed. >= 1. Each costs a descriptor and up to
  // max_queued_bytes_per_client of output.
  size_t max_clients = 128;
  // Connections one unprivileged uid may hold at once. >= 1.
  size_t max_clients_per_uid = 32;
  // Of max_clients, the slots kept for privileged peers. < max_clients.
  size_t reserved_privileged = 8;
  // Seconds an idle unprivileged connection (see above) is kept; 0 = never closed for
  // idleness. In [0, 86400].
  double idle_timeout_s = 60.0;
  // Bound on a client's unsent output, bytes (see above). >= 1; 1 MiB holds about a thousand
  // status events.
  size_t max_queued_bytes_per_client = size_t{1} << 20;

  // Every violation of the ranges above, each naming the field, the value and the rule
  // ("max_clients = 0: must be >= 1"); empty when the options are usable.
  std::vector<std::string> Validate() const;
};

class ControlServer {
 public:
  // Answers one request that is neither invalid, nor refused, nor `subscribe`: returns the
  // complete reply object (OkReply / ErrorReply with the request's id). Called on the server
  // thread; must be quick. An exception thrown, or a reply that is not a JSON object, is
  // answered as an `internal` error naming the command.
  using Handler =
      std::function<nlohmann::json(const ControlRequest& request, const PeerCredentials& peer)>;

  // The reply to one request, to be given once, from any thread, now or later (see "Deferred
  // replies" above). Copyable; the first call counts, later ones are ignored. When the last
  // copy is destroyed without a call (a handler that dropped the request, a daemon shutting
  // down), the client is answered with an `internal` error, so it never waits forever. Safe
  // to call after the server has stopped (it then does nothing).
  class Responder {
   public:
    void operator()(nlohmann::json reply) const;
    struct State;  // shared by the copies; its destructor answers a dropped request
    // Made by the server (State is its own).
    explicit Responder(std::shared_ptr<State> state) : state_(std::move(state)) {}

   private:
    std::shared_ptr<State> state_;
  };
  // Answers one request as Handler does, but through `respond`, which it may keep and call
  // later from another thread. An exception thrown before `respond` was called is answered
  // as an `internal` error naming the command.
  using AsyncHandler = std::function<void(const ControlRequest& request,
                                          const PeerCredentials& peer, Responder respond)>;

  struct Stats {
    size_t clients_connected = 0;           // now
    size_t subscribers = 0;                 // now: connected clients that sent `subscribe`
    uint64_t clients_accepted = 0;          // total, served connections since Start()
    uint64_t clients_refused = 0;           // total, connections refused by a connection limit
    uint64_t clients_closed_idle = 0;       // total, connections closed after idle_timeout_s
    uint64_t requests_handled = 0;          // request lines answered, errors included
    uint64_t handler_calls = 0;             // of those, answered by the handler
    uint64_t request_errors = 0;            // lines refused as invalid (parse errors)
    uint64_t lines_too_long = 0;            // lines longer than kMaxControlLineBytes
    uint64_t permission_denied = 0;         // mutating commands refused
    uint64_t events_published = 0;          // Publish() calls
    uint64_t events_queued = 0;             // event lines queued, summed over subscribers
    uint64_t subscribers_dropped_slow = 0;  // disconnected for exceeding the output bound
  };

  // Creates (or adopts, with options.listen_fd) the listening socket and starts the server
  // thread. nullptr with *error naming the path and the system error when the options are
  // invalid, the path is too long, another daemon answers on it, something that is not a
  // socket is in the way, or a system call fails.
  //
  // The socket file is bound under a umask that allows no more than socket_mode, then chmod'ed
  // to exactly socket_mode, so it is never wider even for an instant. The umask is process
  // wide: call Start() before other threads create files (the daemon does, at startup).
  static std::unique_ptr<ControlServer> Start(const ControlServerOptions& options, Handler handler,
                                              std::string* error);
  // The same with a handler that may defer its replies (Start() wraps a Handler into one).
  static std::unique_ptr<ControlServer> StartAsync(const ControlServerOptions& options,
                                                   AsyncHandler handler, std::string* error);

  ~ControlServer();  // Stop()
  ControlServer(const ControlServer&) = delete;
  ControlServer& operator=(const ControlServer&) = delete;

  // Stops the server thread, tries once (without waiting) to write each client's unsent
  // output, closes every client and the listening socket, and unlinks the socket file if
  // this server created it (and it is still the same file). Idempotent. Not from the handler.
  void Stop();

  // Sends the event {"event": kind, ...data} to every subscriber that asked for `kind` (or
  // for all kinds). `data` should be an object without the keys "event" and "ok"; when it is
  // not (a daemon bug), subscribers get EventMessage's internal-error event instead and the
  // server logs it (the 1st, 10th, 100th... time). Any
  // thread; never waits for a client: the line is formatted once, appended to each
  // subscriber's buffer and the server thread is woken to write it. A subscriber whose buffer
  // would exceed max_queued_bytes_per_client is disconnected instead. The handler may publish
  // too: an event it publishes reaches the requesting subscriber before the reply. Costs
  // about one formatting of `data` (nlohmann dump) plus a lock and an append per subscriber.
  void Publish(const std::string& kind, const nlohmann::json& data = nlohmann::json::object());

  Stats stats() const;
  size_t num_subscribers() const;
  // The socket's path (as given, or as read from an inherited socket).
  const std::string& socket_path() const;

 private:
  class Impl;
  struct Channel;  // what a Responder reaches the server through
  explicit ControlServer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// For the daemon's status JSON (e.g. under "control").
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(ControlServer::Stats, clients_connected, subscribers,
                                   clients_accepted, clients_refused, clients_closed_idle,
                                   requests_handled, handler_calls, request_errors, lines_too_long,
                                   permission_denied, events_published, events_queued,
                                   subscribers_dropped_slow)

}  // namespace calibd
