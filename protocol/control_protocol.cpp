#include "protocol/control_protocol.h"

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <optional>
#include <unordered_set>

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
  // A programmer-error invariant, not reachable from input: ParseControlRequest only returns
  // commands found in this table, so only a cast in calibd's own code gets here.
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

bool IsJsonSpace(char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; }

// Index just past the JSON string starting at text[i] == '"'; text.size() if unterminated.
size_t SkipJsonString(std::string_view text, size_t i) {
  for (++i; i < text.size(); ++i) {
    if (text[i] == '\\') {
      ++i;
    } else if (text[i] == '"') {
      return i + 1;
    }
  }
  return text.size();
}

// Index just past the JSON value starting at text[i] (valid JSON text, already parsed).
size_t SkipJsonValue(std::string_view text, size_t i) {
  if (i >= text.size()) return text.size();
  if (text[i] == '"') return SkipJsonString(text, i);
  if (text[i] == '[' || text[i] == '{') {
    int depth = 0;
    while (i < text.size()) {
      const char c = text[i];
      if (c == '"') {
        i = SkipJsonString(text, i);
        continue;
      }
      if (c == '[' || c == '{') ++depth;
      if ((c == ']' || c == '}') && --depth == 0) return i + 1;
      ++i;
    }
    return text.size();
  }
  while (i < text.size() && text[i] != ',' && text[i] != '}' && text[i] != ']' &&
         !IsJsonSpace(text[i])) {
    ++i;
  }
  return i;
}

// `text` without the whitespace between its tokens (strings are kept as they are).
std::string CompactJson(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (size_t i = 0; i < text.size();) {
    if (text[i] == '"') {
      const size_t end = SkipJsonString(text, i);
      out.append(text.substr(i, end - i));
      i = end;
    } else {
      if (!IsJsonSpace(text[i])) out.push_back(text[i]);
      ++i;
    }
  }
  return out;
}

// The text of the value of the top-level key "id" in `line`, a JSON object that has already
// parsed without duplicate keys, compacted; empty when there is no "id" (or, defensively, when
// the text does not scan as the parser said it would).
std::string IdText(std::string_view line) {
  size_t i = 0;
  auto skip_space = [&] {
    while (i < line.size() && IsJsonSpace(line[i])) ++i;
  };
  skip_space();
  if (i >= line.size() || line[i] != '{') return "";
  ++i;
  while (true) {
    skip_space();
    if (i >= line.size() || line[i] != '"') return "";
    const size_t key_begin = i;
    i = SkipJsonString(line, i);
    const std::string_view key = line.substr(key_begin, i - key_begin);
    skip_space();
    if (i >= line.size() || line[i] != ':') return "";
    ++i;
    skip_space();
    const size_t value_begin = i;
    i = SkipJsonValue(line, i);
    bool is_id = key == "\"id\"";
    if (!is_id && key.find('\\') != std::string_view::npos) {
      // Escapes ("i\u0064") are decoded as the parser decoded them.
      const json decoded = json::parse(key, nullptr, /*allow_exceptions=*/false);
      is_id = decoded.is_string() && decoded.get_ref<const std::string&>() == "id";
    }
    if (is_id) return CompactJson(line.substr(value_begin, i - value_begin));
    skip_space();
    if (i >= line.size() || line[i] != ',') return "";
    ++i;
  }
}

std::string DataProblem(const json& data, std::initializer_list<const char*> reserved) {
  if (!data.is_object()) return std::string("its data is ") + TypeName(data) + ", not an object";
  for (const char* key : reserved) {
    if (data.contains(key)) return std::string("its data has the reserved key \"") + key + "\"";
  }
  return "";
}

// What a daemon bug in the data of a message is told as, to the client and in the log.
constexpr const char* kBugNote = " (a bug in calibd: please report it)";

}  // namespace

int JsonNestingDepth(std::string_view text, int limit) {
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

namespace {

struct ErrorCodeName {
  ControlErrorCode code;
  const char* name;
};
constexpr ErrorCodeName kErrorCodeNames[] = {
    {ControlErrorCode::kInvalidJson, "invalid_json"},
    {ControlErrorCode::kNotAnObject, "not_an_object"},
    {ControlErrorCode::kMissingCmd, "missing_cmd"},
    {ControlErrorCode::kUnknownCmd, "unknown_cmd"},
    {ControlErrorCode::kBadArgument, "bad_argument"},
    {ControlErrorCode::kLineTooLong, "line_too_long"},
    {ControlErrorCode::kPermissionDenied, "permission_denied"},
    {ControlErrorCode::kInvalidState, "invalid_state"},
    {ControlErrorCode::kTooManyClients, "too_many_clients"},
    {ControlErrorCode::kIdleTimeout, "idle_timeout"},
    {ControlErrorCode::kInternal, "internal"},
};

}  // namespace

const char* ControlErrorCodeName(ControlErrorCode code) {
  for (const ErrorCodeName& e : kErrorCodeNames) {
    if (e.code == code) return e.name;
  }
  return "internal";
}

void to_json(json& j, const ControlErrorCode& code) { j = ControlErrorCodeName(code); }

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
  if (JsonNestingDepth(line, kMaxControlNestingDepth) > kMaxControlNestingDepth) {
    return fail(
        ControlErrorCode::kInvalidJson,
        "invalid JSON: nested deeper than " + std::to_string(kMaxControlNestingDepth) + " levels");
  }
  json request;
  // Keys seen in each object being parsed (innermost last), and the first key seen twice in
  // one object: nlohmann keeps the last of duplicates silently, so the parser callback
  // watches for them.
  std::vector<std::unordered_set<std::string>> open_objects;
  std::optional<std::string> duplicate;
  bool duplicate_is_top_level_id = false;
  const json::parser_callback_t watch_keys = [&](int /*depth*/, json::parse_event_t event,
                                                 json& parsed) {
    if (event == json::parse_event_t::object_start) {
      open_objects.emplace_back();
    } else if (event == json::parse_event_t::object_end) {
      if (!open_objects.empty()) open_objects.pop_back();
    } else if (event == json::parse_event_t::key && !open_objects.empty() && parsed.is_string()) {
      const std::string& key = parsed.get_ref<const std::string&>();
      if (!open_objects.back().insert(key).second) {
        if (!duplicate) duplicate = key;
        if (open_objects.size() == 1 && key == "id") duplicate_is_top_level_id = true;
      }
    }
    return true;
  };
  try {
    request = json::parse(line.begin(), line.end(), watch_keys);
  } catch (const json::exception& e) {
    // parse_error says where and why; out_of_range.406 is a number too large for a double.
    return fail(ControlErrorCode::kInvalidJson, "invalid JSON: " + JsonErrorDetail(e));
  }
  if (!request.is_object()) {
    return fail(ControlErrorCode::kNotAnObject,
                std::string("a request must be a JSON object, got ") + TypeName(request));
  }
  if (auto it = request.find("id"); it != request.end() && !duplicate_is_top_level_id) {
    out.id = *it;
    // The literal text, so that numbers nlohmann rounds to a double are echoed as written.
    out.id_text = IdText(line);
    if (out.id_text.empty())
      out.id_text = out.id.dump(-1, ' ', false, json::error_handler_t::replace);
  }
  out.request.id = out.id;
  out.request.id_text = out.id_text;
  if (duplicate) {
    return fail(ControlErrorCode::kInvalidJson, "invalid JSON: duplicate key " + Quote(*duplicate) +
                                                    " (a key may appear only once in an object)");
  }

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

std::string ReplyDataProblem(const json& data) { return DataProblem(data, {"id", "ok", "error"}); }

std::string EventDataProblem(const json& data) { return DataProblem(data, {"event", "ok"}); }

json OkReply(const json& id, const json& data) {
  if (const std::string problem = ReplyDataProblem(data); !problem.empty()) {
    return ErrorReply(id, Error(ControlErrorCode::kInternal,
                                "the daemon built an invalid reply: " + problem + kBugNote));
  }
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
  if (const std::string problem = EventDataProblem(data); !problem.empty()) {
    return {{"event", kind},
            {"error",
             {{"code", ControlErrorCodeName(ControlErrorCode::kInternal)},
              {"message",
               "the daemon built an invalid " + Cut(kind, 64) + " event: " + problem + kBugNote}}}};
  }
  json event = data;
  event["event"] = kind;
  return event;
}

std::string ToControlLine(const json& message) {
  std::string line = message.dump(-1, ' ', false, json::error_handler_t::replace);
  line.push_back('\n');
  return line;
}

std::string ToControlReplyLine(json reply, std::string_view id_text) {
  if (!reply.is_object()) {
    reply = ErrorReply(nullptr, Error(ControlErrorCode::kInternal,
                                      std::string("the daemon built a reply that is ") +
                                          TypeName(reply) + ", not an object" + kBugNote));
  }
  reply.erase("id");
  const std::string rest = reply.dump(-1, ' ', false, json::error_handler_t::replace);
  std::string line = "{\"id\":";
  line.append(id_text.empty() ? std::string_view("null") : id_text);
  // rest is "{}" or "{...}": its keys follow the id.
  if (rest.size() > 2) line.push_back(',');
  line.append(rest, 1, std::string::npos);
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
  if (listed(policy.allow_uids, peer.uid) || listed(policy.allow_gids, peer.gid)) return true;
  for (uint32_t group : peer.groups) {
    if (listed(policy.allow_gids, group)) return true;
  }
  return false;
}

std::optional<ControlError> CheckPermission(ControlCommand command, const PeerCredentials& peer,
                                            const AccessPolicy& policy) {
  if (!IsMutating(command) || IsPrivilegedPeer(peer, policy)) return std::nullopt;
  std::string groups;
  constexpr size_t kMaxGroupsNamed = 16;
  for (size_t i = 0; i < peer.groups.size() && i < kMaxGroupsNamed; ++i) {
    groups += (i == 0 ? ", groups " : ", ") + std::to_string(peer.groups[i]);
  }
  if (peer.groups.size() > kMaxGroupsNamed) {
    groups += ", ... (" + std::to_string(peer.groups.size()) + " groups)";
  }
  return Error(ControlErrorCode::kPermissionDenied,
               std::string(ControlCommandName(command)) + " changes the daemon's state: uid " +
                   std::to_string(peer.uid) + " (gid " + std::to_string(peer.gid) + groups +
                   ") is neither root, the daemon's user (uid " +
                   std::to_string(policy.daemon_uid) +
                   ") nor listed in control.allow_uids / control.allow_gids");
}

}  // namespace calibd
