// The control protocol spoken on calibd's Unix stream socket: pure functions and a line
// reader, no sockets, so every rule here is unit-tested and fuzzed
// (tools/fuzz/control_protocol_fuzz.cpp). The socket server (daemon/control_server.h) feeds bytes
// into a LineReader, parses each line with ParseControlRequest(), checks CheckPermission() for
// mutating commands, and writes the JSON built by the reply functions below, one object per line.
//
// Wire format, UTF-8 JSON, one object per line ('\n'; a '\r' before it is ignored), each way:
//   server, on connect:  {"event":"hello","protocol":"calibd.control","protocol_version":1,
//                         "daemon_version":"0.1.0"}
//   client request:      {"id":<any JSON, optional>,"cmd":"<name>",...arguments}
//   reply (success):     {"id":<echoed>,"ok":true,...data}
//   reply (failure):     {"id":<echoed>,"ok":false,"error":{"code":"<code>","message":"..."}}
//   event (subscribers): {"event":"<kind>",...}   never has an "ok" key
//   server, then closes: {"id":null,"ok":false,"error":{"code":"too_many_clients",...}}
//                        instead of the greeting (a connection limit), or "idle_timeout"
//                        (daemon/control_server.h, "Connection limits")
// Replies come in request order. `id` is echoed exactly: its JSON text as the client wrote it,
// with only the whitespace between its tokens removed, so a number keeps its literal (an id
// 123456789012345678901234567890 or 18446744073709551615 comes back as those digits, never as a
// rounded float) and a string its escapes; the server writes it as the first key of the reply
// (ToControlReplyLine). It is null when the request had none or could not be read as an object
// (invalid JSON, a duplicate "id" key). A bad line gets an error reply and the connection goes
// on. A key that appears twice in one object, at any depth (`{"cmd":"status","cmd":"reset"}`),
// makes the line invalid_json naming the key: JSON leaves duplicates' meaning open, and a
// request must never mean something other than what a reader of it sees.
//
// Commands (arguments other than "id" and "cmd"; any other key is a bad_argument):
//   status         read-only  none                       the status JSON
//   get_result     read-only  none                       the latest calibration result
//                             ({"source": "candidate"|"active", "result": document})
//   get_active     read-only  none                       the active calibration document
//                             ({"result": document, "history": [...]})
//   subscribe      read-only  "events": array of event kinds (state, view, progress, result,
//                             drift, status: the status JSON once a second); absent or
//                             empty = all. The connection then also receives
//                             events.
//   start_capture  mutating   none                       idle -> capturing
//   stop_capture   mutating   none                       capturing -> idle (keeps the views)
//   calibrate      mutating   none                       -> calibrating (config's method)
//   cancel         mutating   none                       stops capture or calibration
//   save           mutating   "force": boolean, default false: make the candidate the active
//                             calibration even when it is worse than the active one
//   reset          mutating   none                       drops the session's views and result
//   verify         mutating   none                       captures fresh views and checks the
//                             active calibration against them (a `drift` event and the
//                             status's `verification` carry the verdict)
// Mutating commands need permission (CheckPermission); read-only ones are open to anyone
// who can connect (the socket is mode 0660).
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

namespace calibd {

inline constexpr int kControlProtocolVersion = 1;
// Longest request line accepted, bytes, not counting the '\n'.
inline constexpr size_t kMaxControlLineBytes = 64 * 1024;
// Deepest nesting of arrays/objects accepted in a request (an id may be structured, but a
// 30000-deep array would only exhaust the stack when echoed).
inline constexpr int kMaxControlNestingDepth = 32;

// Stable error codes, sent as their snake_case names.
enum class ControlErrorCode {
  kInvalidJson,       // the line is not JSON (or nested deeper than kMaxControlNestingDepth)
  kNotAnObject,       // JSON, but not an object
  kMissingCmd,        // no "cmd" key
  kUnknownCmd,        // "cmd" is a string naming no command
  kBadArgument,       // "cmd" not a string, an argument of the wrong type, an unknown argument
  kLineTooLong,       // the line exceeded kMaxControlLineBytes; it was discarded
  kPermissionDenied,  // a mutating command from a peer without permission
  kInvalidState,      // the command makes no sense in the daemon's current state
  kTooManyClients,    // on connect, instead of the greeting: a connection limit was reached
                      // (ControlServerOptions: max_clients, max_clients_per_uid,
                      // reserved_privileged); the message names the limit; then closed
  kIdleTimeout,       // a connection sent no request for idle_timeout_s; then closed
  kInternal,          // the daemon failed (e.g. could not write a file); the message says how
};
// Its wire names: ControlErrorCodeName and to_json, both from one table in control_protocol.cpp.
const char* ControlErrorCodeName(ControlErrorCode code);
void to_json(nlohmann::json& j, const ControlErrorCode& code);

struct ControlError {
  ControlErrorCode code = ControlErrorCode::kInternal;
  std::string message;  // names what was wrong; never contains more than 64 bytes of input
};

enum class ControlCommand {
  kStatus,
  kStartCapture,
  kStopCapture,
  kCalibrate,
  kCancel,
  kGetResult,
  kSave,
  kReset,
  kSubscribe,
  kGetActive,
  kVerify,
};
// The wire name ("start_capture"); ParseControlCommand is its inverse (false if unknown). A
// value outside the enum (only a cast in calibd's own code can make one) is a programmer error
// and aborts; every command ParseControlRequest returns is in the table.
const char* ControlCommandName(ControlCommand command);
bool ParseControlCommand(std::string_view name, ControlCommand* command);
// Every command, in the order above.
const std::vector<ControlCommand>& AllControlCommands();
// True for the commands that change anything and need permission.
bool IsMutating(ControlCommand command);

// Event kinds a subscriber can ask for.
inline const std::vector<std::string>& ControlEventKinds() {
  static const std::vector<std::string> kinds = {"state",  "view",  "progress",
                                                 "result", "drift", "status"};
  return kinds;
}

struct ControlRequest {
  nlohmann::json id;  // as sent; null when absent
  // The id's exact JSON text (see the wire format above); "null" when absent. The server
  // writes the reply's id from this, not from `id`, whose numbers nlohmann may have rounded.
  std::string id_text = "null";
  ControlCommand command = ControlCommand::kStatus;
  bool force = false;               // save
  std::vector<std::string> events;  // subscribe; empty = all kinds
};

struct ParsedControlRequest {
  bool ok = false;
  ControlRequest request;        // when ok
  ControlError error;            // when !ok
  nlohmann::json id;             // to echo in the reply either way (null if unknown)
  std::string id_text = "null";  // its exact text, as ControlRequest::id_text
};

// Parses one line (without its '\n'). Never throws; every failure is an error value.
ParsedControlRequest ParseControlRequest(std::string_view line);

// The request as it would be sent (id only when not null, arguments only when not default);
// ParseControlRequest(RequestToJson(r).dump()) gives r back, except id_text where nlohmann
// writes a number differently from the client (1e2 as 100.0).
nlohmann::json RequestToJson(const ControlRequest& request);

// Messages. None of them ever aborts or throws, whatever `data` holds: data is built at run
// time (from the state directory, a camera, a calibration), so a clash with the protocol's own
// keys is a daemon bug that must reach the client as an error, not kill the daemon.
//   OkReply:      `data` should be an object without the keys "id", "ok", "error". When it is
//                 not, the reply is instead ErrorReply(id, {kInternal, "the daemon built an
//                 invalid reply: its data has the reserved key \"error\" ..."}) naming the
//                 first reserved key found (or the data's type); nothing of `data` is sent.
//   EventMessage: `data` should be an object without the keys "event", "ok". When it is not,
//                 the event is {"event": kind, "error": {"code": "internal", "message": "the
//                 daemon built an invalid <kind> event: ..."}} (an event may carry an "error"
//                 key of its own, e.g. a status event in state failed). EventDataProblem() says
//                 beforehand whether that happens, so the publisher can log it.
nlohmann::json GreetingMessage(const std::string& daemon_version);
nlohmann::json OkReply(const nlohmann::json& id,
                       const nlohmann::json& data = nlohmann::json::object());
nlohmann::json ErrorReply(const nlohmann::json& id, const ControlError& error);
nlohmann::json EventMessage(const std::string& kind,
                            const nlohmann::json& data = nlohmann::json::object());
// Empty when `data` is fit for OkReply (resp. EventMessage); else what is wrong with it.
std::string ReplyDataProblem(const nlohmann::json& data);
std::string EventDataProblem(const nlohmann::json& data);
// One wire line: compact JSON plus '\n'. Invalid UTF-8 in strings is replaced (U+FFFD), never
// thrown.
std::string ToControlLine(const nlohmann::json& message);
// The wire line of a reply to a request whose id was sent as `id_text` (ParsedControlRequest::
// id_text): {"id":<id_text>, then the reply's other keys}, so the id is echoed exactly whatever
// "id" the reply object holds. `id_text` must be compact JSON text as the parser produced it
// (empty is taken as null). A `reply` that is not an object becomes an internal error reply.
std::string ToControlReplyLine(nlohmann::json reply, std::string_view id_text);

// The deepest array/object nesting in the JSON text `text`, not counting brackets inside
// strings; stops counting (and returns) once past `limit`. Linear, no recursion: a reader
// bounds nesting with it before anything recursive (dump, comparison) touches a value.
int JsonNestingDepth(std::string_view text, int limit);

// Splits a byte stream into lines with a bounded buffer. Feed bytes with Append() as they
// arrive and drain Next() until it returns false. A line longer than `max_line_bytes` is
// reported once, as soon as it crosses the limit (kTooLong), and its bytes are discarded up to
// and including the next '\n', where reading resynchronises. Empty lines (and lines that are
// only "\r") are skipped. Memory held: at most max_line_bytes of the current line plus the
// bytes appended and not yet drained.
class LineReader {
 public:
  enum class Kind {
    kLine,     // `line` holds one line without its "\n" (or "\r\n")
    kTooLong,  // a line crossed the limit; `discarded_bytes` so far
  };
  struct Item {
    Kind kind = Kind::kLine;
    std::string line;
    size_t discarded_bytes = 0;
  };

  explicit LineReader(size_t max_line_bytes = kMaxControlLineBytes);

  void Append(std::string_view bytes);
  // The next line or too-long notice; false when more bytes are needed.
  bool Next(Item* item);

  // Bytes of an unfinished line held (what a peer closing now would leave unanswered).
  size_t partial_bytes() const { return partial_.size(); }
  // All bytes held: the unfinished line plus appended bytes not yet drained.
  size_t buffered_bytes() const { return partial_.size() + (input_.size() - pos_); }
  // True while discarding the rest of a too-long line.
  bool discarding() const { return discarding_; }

 private:
  size_t max_line_bytes_;
  std::string partial_;
  std::string input_;
  size_t pos_ = 0;
  bool discarding_ = false;
};

// The error reply for a too-long line (its id cannot be known).
ControlError LineTooLongError(size_t max_line_bytes = kMaxControlLineBytes);

// A peer as SO_PEERCRED (uid, gid, pid) and SO_PEERGROUPS (groups) report it, as of its
// connect().
struct PeerCredentials {
  uint32_t uid = 0;
  uint32_t gid = 0;  // primary
  int32_t pid = 0;
  // Supplementary groups (Linux >= 4.13). Empty when the peer has none or the kernel cannot
  // tell (the server then logs once that control.allow_gids matches primary gids only).
  std::vector<uint32_t> groups;
};

// Who may run mutating commands: root, the daemon's own user, and the configured lists
// (control.allow_uids; control.allow_gids, matched against the peer's primary gid and its
// supplementary groups, as Unix groups are expected to work). The overflow id 65534 (what
// every peer looks like under systemd's PrivateUsers=yes, and "nobody") is never granted
// through the lists.
struct AccessPolicy {
  std::vector<uint32_t> allow_uids;
  std::vector<uint32_t> allow_gids;
  uint32_t daemon_uid = 0;  // getuid() of the daemon
};

// True if `peer` may run mutating commands.
bool IsPrivilegedPeer(const PeerCredentials& peer, const AccessPolicy& policy);
// nullopt when `command` is read-only or the peer is privileged; else a kPermissionDenied
// error naming the command, the peer's uid, gid and (the first 16) groups and how to grant
// access.
std::optional<ControlError> CheckPermission(ControlCommand command, const PeerCredentials& peer,
                                            const AccessPolicy& policy);

}  // namespace calibd
