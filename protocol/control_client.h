// A client for calibd's control socket (protocol/control_protocol.h describes the wire format):
// connects, checks the daemon's greeting, sends requests one line each and matches replies to
// them by id, and queues the events a subscribed connection receives in between. calibctl is
// built on it, and so are the end-to-end tests and the status latency benchmark.
//
//   std::string error;
//   auto client = ControlClient::Connect("/run/calibd/cam0.sock", 2s, &error);
//   if (!client) { fprintf(stderr, "%s\n", error.c_str()); ... }
//   auto reply = client->Call({{"cmd", "status"}}, 2s, &error);   // nullopt + error on failure
//   client->Call({{"cmd", "subscribe"}}, 2s, &error);
//   nlohmann::json event;
//   while (client->NextEvent(&event, 1s, &error)) { ... }  // false: timeout (error empty) or
//                                                         // connection closed (error set)
//
// Not thread-safe: one thread uses a client at a time (give each thread its own connection;
// the daemon serves many). Blocking calls wait with poll() up to their timeout and never
// longer; a signal interrupting poll() does not end the wait early (callers that must react to
// signals pass short timeouts and loop).
#pragma once

#include <chrono>
#include <deque>
#include <memory>
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "protocol/control_protocol.h"

namespace calibd {

class ControlClient {
 public:
  // Longest line accepted from the daemon, bytes. Replies carry whole calibration documents
  // (per-view poses, optimizer history), far more than the 64 KiB the daemon accepts from
  // clients; a longer line is a broken daemon and fails the call waiting for it.
  static constexpr size_t kMaxIncomingLineBytes = 64 * 1024 * 1024;
  // Deepest array/object nesting accepted in a line from the daemon (its documents nest a
  // handful of levels); a deeper line fails the call like a line that is not JSON.
  static constexpr int kMaxIncomingNestingDepth = 256;

  // Connects to the daemon's socket and reads its greeting, within `timeout` in all. Checks
  // that the greeting is {"event":"hello","protocol":"calibd.control","protocol_version":
  // kControlProtocolVersion}. On failure returns nullptr and sets *error to one line naming
  // the socket path and the reason: "no daemon socket at PATH (is calibd running?)" (ENOENT),
  // "permission denied on PATH (are you in the calibd group?)" (EACCES), "nobody listening on
  // PATH (connection refused; is calibd running?)", a protocol version mismatch naming both
  // versions, the daemon's refusal (an error reply instead of a greeting, e.g. too many
  // clients), a timeout, ...
  static std::unique_ptr<ControlClient> Connect(const std::string& socket_path,
                                                std::chrono::milliseconds timeout,
                                                std::string* error);

  ~ControlClient();
  ControlClient(const ControlClient&) = delete;
  ControlClient& operator=(const ControlClient&) = delete;

  // Sends `request` (an object with "cmd"; when it has no "id", or a null one, a fresh integer
  // id is assigned) as one line and waits up to `timeout` for the reply carrying that id.
  // Returns the reply, whether "ok" is true or false (a daemon-side error is a reply, not a
  // failure of the call). Events arriving meanwhile are queued for NextEvent(); replies to
  // earlier calls that timed out are discarded. A reply with a null id and "ok": false is taken
  // as the answer (the daemon could not read our line, e.g. line_too_long), since every
  // request this client sends carries an id.
  // Returns nullopt and sets *error on: a request that is not an object or whose line exceeds
  // kMaxControlLineBytes (nothing is sent), a timeout, the connection closing or failing, a
  // line from the daemon that is not a JSON object or is nested deeper than
  // kMaxIncomingNestingDepth. Nothing the daemon (or whatever answers on the socket) sends
  // makes a call throw or abort. After a timeout the connection stays
  // usable unless the request was only partly written (then every later call fails).
  std::optional<nlohmann::json> Call(nlohmann::json request, std::chrono::milliseconds timeout,
                                     std::string* error);

  // The next event ({"event": kind, ...}), the queued ones first, in the order they arrived.
  // Waits up to `timeout` (0 = only what has already arrived). Returns false with *error
  // cleared on timeout, false with *error set when the connection closed or failed (events
  // queued before that are returned first). Replies nobody waits for are discarded.
  bool NextEvent(nlohmann::json* event, std::chrono::milliseconds timeout, std::string* error);

  // The daemon's greeting, as received (has "daemon_version").
  const nlohmann::json& greeting() const { return greeting_; }
  const std::string& socket_path() const { return socket_path_; }
  // Events received and not yet returned by NextEvent().
  size_t queued_events() const { return events_.size(); }
  // False once the daemon closed the connection or it failed.
  bool connected() const { return fd_ >= 0 && broken_.empty(); }

 private:
  ControlClient(int fd, std::string socket_path);

  using Clock = std::chrono::steady_clock;
  enum class ReadResult { kMessage, kTimeout, kError };
  // The next JSON object from the daemon, reading until `deadline`; its text in *line if given.
  ReadResult ReadMessage(Clock::time_point deadline, nlohmann::json* message, std::string* error,
                         std::string* line = nullptr);
  bool WriteAll(const std::string& bytes, Clock::time_point deadline, std::string* error);
  // Marks the connection dead; every later call fails with `reason`.
  void Break(const std::string& reason);

  int fd_ = -1;
  std::string socket_path_;
  nlohmann::json greeting_;
  LineReader reader_;
  std::deque<nlohmann::json> events_;
  int64_t next_id_ = 1;
  std::string broken_;  // why the connection is unusable; empty while it works
};

}  // namespace calibd
