#include "daemon/control_protocol.h"

#include <algorithm>
#include <cstdio>
#include <cstdlib>

namespace calibd {
namespace {

using json = nlohmann::json;

struct CommandSpec {
  ControlCommand command;
  const char* name;
  bool mutating;
  std::vector<std::string> arguments;
};

const std::vector<CommandSpec>& Specs() {
  static const std::vector<CommandSpec> specs = {
      {ControlCommand::kStatus, "status", false, {}},
      {ControlCommand::kStartCapture, "start_capture", true, {}},
      {ControlCommand::kStopCapture, "stop_capture", true, {}},
      {ControlCommand::kCalibrate, "calibrate", true, {}},
      {ControlCommand::kCancel, "cancel", true, {}},
      {ControlCommand::kGetResult, "get_result", false, {}},
      {ControlCommand::kSave, "save", true, {"force"}},
      {ControlCommand::kReset, "reset", true, {}},
      {ControlCommand::kSubscribe, "subscribe", false, {"events"}},
      {ControlCommand::kGetActive, "get_active", false, {}},
      {ControlCommand::kVerify, "verify", true, {}},
  };
  return specs;
}

const CommandSpec& SpecOf(ControlCommand command) {
  for (const auto& s : Specs()) {
    if (s.command == command) return s;
  }
  std::fprintf(stderr, "%s:%d: unknown ControlCommand %d\n", __FILE__, __LINE__,
               static_cast<int>(command));
  std::abort();
}

std::string Join(const std::vector<std::string>& items) {
  std::string out;
  for (const auto& item : items) out += (out.empty() ? "" : ", ") + item;
  return out;
}

std::string CommandList() {
  std::vector<std::string> names;
  for (const auto& s : Specs()) names.push_back(s.name);
  return Join(names);
}

// Client text quoted in a message: at most 64 bytes, cut on a UTF-8 character boundary so the
// message stays valid UTF-8, and JSON-escaped so control characters stay visible.
std::string Quote(std::string_view text) {
  constexpr size_t kMax = 64;
  bool cut = false;
  if (text.size() > kMax) {
    size_t end = kMax;
    while (end > 0 && (static_cast<unsigned char>(text[end]) & 0xC0) == 0x80) --end;
    text = text.substr(0, end);
    cut = true;
  }
  std::string quoted = json(std::string(text)).dump(-1, ' ', false, json::error_handler_t::replace);
  if (cut) quoted.insert(quoted.size() - 1, "...");
  return quoted;
}

// Cuts `text` to at most `max_bytes` on a UTF-8 character boundary, marking the cut.
std::string Cut(std::string text, size_t max_bytes) {
  if (text.size() <= max_bytes) return text;
  size_t end = max_bytes;
  while (end > 0 && (static_cast<unsigned char>(text[end]) & 0xC0) == 0x80) --end;
  text.resize(end);
  return text + "...";
}

// nlohmann's text without its "[json.exception.parse_error.101] parse error at line 1, column
// 5: " prefix, cut short: it quotes the offending token, which a client controls.
std::string JsonErrorDetail(const json::exception& e) {
  std::string detail = e.what();
  if (const size_t bracket = detail.find("] "); bracket != std::string::npos) {
    detail = detail.substr(bracket + 2);
  }
  if (detail.rfind("parse error", 0) == 0) {
    if (const size_t colon = detail.find(": "); colon != std::string::npos) {
      detail = detail.substr(colon + 2);
    }
  }
  return Cut(detail, 160);
}

const char* TypeName(const json& value) {
  if (value.is_number_integer()) return "integer";
  return value.type_name();
}

ControlError Error(ControlErrorCode code, std::string message) {
  return ControlError{code, std::move(message)};
}

// Deepest array/object nesting in `text`, outside strings; stops counting past `limit`.
int NestingDepth(std::string_view text, int limit) {
  int depth = 0, max_depth = 0;
  bool in_string = false, escaped = false;
  for (char c : text) {
    if (in_string) {
      if (escaped) {
        escaped = false;
      } else if (c == '\\') {
        escaped = true;
      } else if (c == '"') {
        in_string = false;
      }
      continue;
    }
    if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      max_depth = std::max(max_depth, ++depth);
      if (max_depth > limit) return max_depth;
    } else if (c == ']' || c == '}') {
      --depth;
    }
  }
  return max_depth;
}

void CheckData(const json& data, std::initializer_list<const char*> reserved, const char* what) {
  bool ok = data.is_object();
  for (const char* key : reserved) ok = ok && !data.contains(key);
  if (!ok) {
    std::fprintf(stderr, "%s:%d: %s data must be an object without reserved keys: %s\n", __FILE__,
                 __LINE__, what, data.dump().substr(0, 200).c_str());
    std::abort();
  }
}

}  // namespace

const char* ControlErrorCodeName(ControlErrorCode code) {
  switch (code) {
    case ControlErrorCode::kInvalidJson:
      return "invalid_json";
    case ControlErrorCode::kNotAnObject:
      return "not_an_object";
    case ControlErrorCode::kMissingCmd:
      return "missing_cmd";
    case ControlErrorCode::kUnknownCmd:
      return "unknown_cmd";
    case ControlErrorCode::kBadArgument:
      return "bad_argument";
    case ControlErrorCode::kLineTooLong:
      return "line_too_long";
    case ControlErrorCode::kPermissionDenied:
      return "permission_denied";
    case ControlErrorCode::kInvalidState:
      return "invalid_state";
    case ControlErrorCode::kInternal:
      return "internal";
  }
  return "internal";
}

const char* ControlCommandName(ControlCommand command) { return SpecOf(command).name; }

bool ParseControlCommand(std::string_view name, ControlCommand* command) {
  for (const auto& s : Specs()) {
    if (name == s.name) {
      *command = s.command;
      return true;
    }
  }
  return false;
}

const std::vector<ControlCommand>& AllControlCommands() {
  static const std::vector<ControlCommand> all = [] {
    std::vector<ControlCommand> v;
    for (const auto& s : Specs()) v.push_back(s.command);
    return v;
  }();
  return all;
}

bool IsMutating(ControlCommand command) { return SpecOf(command).mutating; }

ParsedControlRequest ParseControlRequest(std::string_view line) {
  ParsedControlRequest out;
  auto fail = [&](ControlErrorCode code, std::string message) {
    out.ok = false;
    out.error = Error(code, std::move(message));
    return out;
  };
  if (NestingDepth(line, kMaxControlNestingDepth) > kMaxControlNestingDepth) {
    return fail(
        ControlErrorCode::kInvalidJson,
        "invalid JSON: nested deeper than " + std::to_string(kMaxControlNestingDepth) + " levels");
  }
  json request;
  try {
    request = json::parse(line.begin(), line.end());
  } catch (const json::exception& e) {
    // parse_error says where and why; out_of_range.406 is a number too large for a double
    // (thrown even by the non-throwing parse, so it is caught here, not tested for).
    return fail(ControlErrorCode::kInvalidJson, "invalid JSON: " + JsonErrorDetail(e));
  }
  if (!request.is_object()) {
    return fail(ControlErrorCode::kNotAnObject,
                std::string("a request must be a JSON object, got ") + TypeName(request));
  }
  if (auto it = request.find("id"); it != request.end()) out.id = *it;
  out.request.id = out.id;

  const auto cmd = request.find("cmd");
  if (cmd == request.end()) {
    return fail(ControlErrorCode::kMissingCmd,
                "missing \"cmd\": a request names its command (" + CommandList() + ")");
  }
  if (!cmd->is_string()) {
    return fail(ControlErrorCode::kBadArgument,
                std::string("\"cmd\" must be a string, got ") + TypeName(*cmd));
  }
  const std::string& name = cmd->get_ref<const std::string&>();
  if (!ParseControlCommand(name, &out.request.command)) {
    return fail(ControlErrorCode::kUnknownCmd,
                "unknown command " + Quote(name) + " (commands: " + CommandList() + ")");
  }
  const CommandSpec& spec = SpecOf(out.request.command);

  for (auto it = request.begin(); it != request.end(); ++it) {
    const std::string& key = it.key();
    if (key == "id" || key == "cmd") continue;
    if (std::find(spec.arguments.begin(), spec.arguments.end(), key) == spec.arguments.end()) {
      return fail(ControlErrorCode::kBadArgument,
                  std::string(spec.name) + ": unknown argument " + Quote(key) +
                      (spec.arguments.empty() ? " (takes none)"
                                              : " (allowed: " + Join(spec.arguments) + ")"));
    }
    const json& value = it.value();
    if (key == "force") {
      if (!value.is_boolean()) {
        return fail(
            ControlErrorCode::kBadArgument,
            std::string(spec.name) + ": \"force\" must be a boolean, got " + TypeName(value));
      }
      out.request.force = value.get<bool>();
    } else if (key == "events") {
      if (!value.is_array()) {
        return fail(ControlErrorCode::kBadArgument,
                    std::string(spec.name) + ": \"events\" must be an array of event kinds (" +
                        Join(ControlEventKinds()) + "), got " + TypeName(value));
      }
      std::vector<std::string> events;
      for (size_t i = 0; i < value.size(); ++i) {
        const json& kind = value[i];
        const std::string where =
            std::string(spec.name) + ": \"events\"[" + std::to_string(i) + "]";
        if (!kind.is_string()) {
          return fail(ControlErrorCode::kBadArgument,
                      where + " must be a string, got " + TypeName(kind));
        }
        const std::string& k = kind.get_ref<const std::string&>();
        const auto& kinds = ControlEventKinds();
        if (std::find(kinds.begin(), kinds.end(), k) == kinds.end()) {
          return fail(
              ControlErrorCode::kBadArgument,
              where + " = " + Quote(k) + ": unknown event kind (kinds: " + Join(kinds) + ")");
        }
        if (std::find(events.begin(), events.end(), k) == events.end()) events.push_back(k);
      }
      out.request.events = std::move(events);
    }
  }
  out.ok = true;
  return out;
}

json RequestToJson(const ControlRequest& request) {
  json j = json::object();
  if (!request.id.is_null()) j["id"] = request.id;
  j["cmd"] = ControlCommandName(request.command);
  if (request.command == ControlCommand::kSave && request.force) j["force"] = true;
  if (request.command == ControlCommand::kSubscribe && !request.events.empty()) {
    j["events"] = request.events;
  }
  return j;
}

json GreetingMessage(const std::string& daemon_version) {
  return {{"event", "hello"},
          {"protocol", "calibd.control"},
          {"protocol_version", kControlProtocolVersion},
          {"daemon_version", daemon_version}};
}

json OkReply(const json& id, const json& data) {
  CheckData(data, {"id", "ok", "error"}, "OkReply");
  json reply = data;
  reply["id"] = id;
  reply["ok"] = true;
  return reply;
}

json ErrorReply(const json& id, const ControlError& error) {
  return {{"id", id},
          {"ok", false},
          {"error", {{"code", ControlErrorCodeName(error.code)}, {"message", error.message}}}};
}

json EventMessage(const std::string& kind, const json& data) {
  CheckData(data, {"event", "ok"}, "EventMessage");
  json event = data;
  event["event"] = kind;
  return event;
}

std::string ToControlLine(const json& message) {
  std::string line = message.dump(-1, ' ', false, json::error_handler_t::replace);
  line.push_back('\n');
  return line;
}

LineReader::LineReader(size_t max_line_bytes) : max_line_bytes_(max_line_bytes) {}

void LineReader::Append(std::string_view bytes) {
  // Drop what was drained before growing the buffer, so it holds only undrained bytes.
  if (pos_ > 0) {
    input_.erase(0, pos_);
    pos_ = 0;
  }
  input_.append(bytes);
}

bool LineReader::Next(Item* item) {
  while (pos_ < input_.size()) {
    const size_t newline = input_.find('\n', pos_);
    const size_t end = newline == std::string::npos ? input_.size() : newline;
    const size_t length = end - pos_;
    const size_t next = newline == std::string::npos ? input_.size() : newline + 1;
    if (discarding_) {
      pos_ = next;
      if (newline != std::string::npos) discarding_ = false;
      continue;
    }
    if (partial_.size() + length > max_line_bytes_) {
      item->kind = Kind::kTooLong;
      item->line.clear();
      item->discarded_bytes = partial_.size() + length;
      partial_.clear();
      partial_.shrink_to_fit();
      pos_ = next;
      discarding_ = newline == std::string::npos;
      return true;
    }
    partial_.append(input_, pos_, length);
    pos_ = next;
    if (newline == std::string::npos) break;
    if (!partial_.empty() && partial_.back() == '\r') partial_.pop_back();
    if (partial_.empty()) continue;
    item->kind = Kind::kLine;
    item->line = std::move(partial_);
    item->discarded_bytes = 0;
    partial_.clear();
    return true;
  }
  input_.clear();
  pos_ = 0;
  return false;
}

ControlError LineTooLongError(size_t max_line_bytes) {
  return Error(ControlErrorCode::kLineTooLong, "line longer than " +
                                                   std::to_string(max_line_bytes) +
                                                   " bytes: discarded up to the next newline");
}

bool IsPrivilegedPeer(const PeerCredentials& peer, const AccessPolicy& policy) {
  constexpr uint32_t kOverflowId = 65534;
  if (peer.uid == 0 || peer.uid == policy.daemon_uid) return true;
  auto listed = [](const std::vector<uint32_t>& list, uint32_t id) {
    return id != kOverflowId && std::find(list.begin(), list.end(), id) != list.end();
  };
  return listed(policy.allow_uids, peer.uid) || listed(policy.allow_gids, peer.gid);
}

std::optional<ControlError> CheckPermission(ControlCommand command, const PeerCredentials& peer,
                                            const AccessPolicy& policy) {
  if (!IsMutating(command) || IsPrivilegedPeer(peer, policy)) return std::nullopt;
  return Error(ControlErrorCode::kPermissionDenied,
               std::string(ControlCommandName(command)) + " changes the daemon's state: uid " +
                   std::to_string(peer.uid) + " (gid " + std::to_string(peer.gid) +
                   ") is neither root, the daemon's user (uid " +
                   std::to_string(policy.daemon_uid) +
                   ") nor listed in control.allow_uids / control.allow_gids");
}

}  // namespace calibd
