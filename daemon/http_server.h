// The HTTP server: the control socket's commands over HTTP, for the operator's page and for
// scripts (issue 14's interface contract), on libmicrohttpd's one polling thread (epoll).
//
//   GET  /api/<command>   a read-only command (status, get_result, get_active): its reply
//   POST /api/<command>   an action (start_capture, stop_capture, calibrate, cancel, save,
//                         reset, verify), the body a JSON object of the socket command's
//                         arguments (empty or {} for none); needs the token
//   GET  /api/events      the event stream (Server-Sent Events): every event the control
//                         socket's subscribers get, as "event: <kind>" and "data: <json>"
//   GET  /api/live        the live view (HttpServerOptions::resources; daemon/live_view.h)
//   GET  /metrics         Prometheus metrics (HttpServerOptions::resources; daemon/metrics.h)
//   GET  /                the operator's page (HttpServerOptions::page_html), with a
//                         Content-Security-Policy that allows only its own script and style
//                         (a nonce drawn per response) and connections to this server
//
// The replies are the control socket's, byte for byte the same JSON ({"id": null, "ok": ...}),
// made by the same handler: one source of truth. HTTP status: 200 for an ok reply, else by the
// error's code (bad_argument 400, permission_denied 403, unknown_cmd 404, invalid_state 409,
// internal 500). A path outside the API is 404; a read command POSTed or an action fetched
// with GET is 405 (with Allow).
//
// A resource (HttpServerOptions::resources) is any other GET path the daemon serves, with
// the content type it names; read-only, so open as the read commands are.
//
// Access: reading is open to whoever reaches the address; an action needs
// "Authorization: Bearer <token>" (compared in constant time), else 403 and nothing changes.
//
// Hostile clients: libmicrohttpd bounds the connections (max_connections, and per client
// address), the memory of one connection (request line and headers: a larger header gets
// 431), and drops a connection idle or stalled for connection_timeout_s (a slowloris client);
// a body larger than max_body_bytes gets 413 before any of it is parsed; a request line of
// garbage gets 400. Nothing a client does blocks the polling thread: an action whose reply
// waits (save, cancel) suspends its connection and is resumed by the reply, from any thread.
// An event subscriber whose unsent events exceed max_queued_event_bytes is dropped.
//
// Threads: Start() starts libmicrohttpd's polling thread and a keep-alive thread (every
// keepalive_s a comment line to each event subscriber, so that a subscriber that went away is
// noticed: libmicrohttpd does not watch a suspended connection). Publish(), stats() and Stop()
// may be called from any thread; the handler runs on the polling thread and must be quick (as
// ControlServer's).
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "protocol/control_protocol.h"

namespace calibd {

struct HttpListenAddress {
  std::string host;   // an IPv4 or IPv6 literal, without brackets
  uint16_t port = 0;  // 0: any free port (tests)
  bool ipv6 = false;
  bool loopback = false;  // 127.0.0.0/8 or ::1
};
// "127.0.0.1:8090", "[::1]:8090": a numeric address (no names: nothing to resolve) and a
// port. false with *error naming what is wrong.
bool ParseHttpListenAddress(const std::string& text, HttpListenAddress* address,
                            std::string* error);

// `num_bytes` random bytes (getrandom) as lowercase hex: the actions' token, the page's
// nonces. "" with *error when the kernel gives none.
std::string RandomHex(size_t num_bytes, std::string* error);

// What a resource answers (HttpServerOptions::resources): 200 with this body and type.
struct HttpResource {
  std::string body;
  std::string content_type = "application/json";
};

struct HttpServerOptions {
  std::string listen = "127.0.0.1:8090";
  // What an action's Authorization header must carry. >= 16 characters.
  std::string token;
  // Connections at once, and from one client address. >= 1.
  size_t max_connections = 64;
  size_t max_connections_per_address = 16;
  // Event subscribers at once (each holds a connection); one more gets 503. >= 1.
  size_t max_subscribers = 16;
  // A connection that sends or takes nothing for this long is closed, s. In [1, 3600].
  int connection_timeout_s = 10;
  // Memory of one connection: request line, headers and buffers, bytes. In [4096, 1 MiB].
  size_t connection_memory_bytes = 32 * 1024;
  // An action's body, bytes. In [2, kMaxControlLineBytes].
  size_t max_body_bytes = 16 * 1024;
  // A subscriber's unsent events, bytes. >= 1.
  size_t max_queued_event_bytes = size_t{1} << 20;
  // Interval of the keep-alive comment to subscribers, s. In (0, 3600].
  double keepalive_s = 15.0;
  // The page served at GET /, each "{{NONCE}}" replaced by the response's nonce; empty = no
  // page (404).
  std::string page_html;
  // Other GET paths (the live view /api/live, the metrics /metrics): false when it does not
  // serve `path`, else fills *resource (its content type preset to JSON). Asked before the
  // API's own paths, with the path as sent (without the query). Called on the polling
  // thread: must be quick.
  std::function<bool(const std::string& path, HttpResource* resource)> resources;

  std::vector<std::string> Validate() const;
};

class HttpServer {
 public:
  // Answers one parsed request through `respond`, now or later, from any thread (the first
  // call counts). Requests reach it only when they parse and are allowed.
  using Respond = std::function<void(nlohmann::json reply)>;
  using Handler = std::function<void(const ControlRequest& request, Respond respond)>;

  struct Stats {
    uint64_t requests = 0;          // requests answered, refusals included
    uint64_t actions_refused = 0;   // 403: no or a wrong token
    uint64_t bodies_too_large = 0;  // 413
    uint64_t not_found = 0;         // 404
    uint64_t subscribers_now = 0;   // event streams open
    uint64_t subscribers_dropped_slow = 0;
    uint64_t events_published = 0;
  };

  // Binds the address and starts the threads; nullptr with *error naming the option, the
  // address or the system error.
  static std::unique_ptr<HttpServer> Start(const HttpServerOptions& options, Handler handler,
                                           std::string* error);
  ~HttpServer();  // Stop()
  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  // Ends every event stream, answers every request still waiting with 503, stops the threads.
  // Idempotent.
  void Stop();
  // Sends {"event": kind, ...data} to every event subscriber as one Server-Sent Event. Never
  // waits for a client.
  void Publish(const std::string& kind, const nlohmann::json& data);

  uint16_t port() const;    // the bound port
  std::string url() const;  // the page: "http://127.0.0.1:8090/", "http://[::1]:8090/"
  Stats stats() const;

 private:
  struct Impl;
  explicit HttpServer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace calibd
