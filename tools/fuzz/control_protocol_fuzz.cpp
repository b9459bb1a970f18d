// libFuzzer target for the control protocol (protocol/control_protocol.h). Build with
// CXX=clang++ -DCALIBD_BUILD_FUZZ=ON and run, e.g.:
//   build-fuzz/tools/control_protocol_fuzz -max_total_time=300 -max_len=4096
//       -dict=tools/fuzz/control_protocol.dict /tmp/corpus tests/fuzz_corpus/control_protocol
// (one command line).
// The input is a byte stream as a client would send it. The first byte picks the size of the
// chunks it is fed to the LineReader in (as a socket would deliver it); every line goes through
// ParseControlRequest and the reply the server would send (ToControlReplyLine). Besides crashes
// and sanitizer findings, it checks the protocol's promises and aborts when one is broken:
// bounded lines, one-line replies with the id and "ok", re-serialisable requests, no accepted
// request with a duplicate key (checked by an independent SAX pass), the id echoed exactly
// (its text is the client's own, whitespace aside), and replies and events built from any
// object data (the request's id, when it is one) well-formed, never an abort.
// tests/protocol/control_protocol_corpus_test.cpp runs the seed corpus through the same checks.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <set>
#include <string>
#include <string_view>
#include <vector>

#include "protocol/control_protocol.h"

namespace calibd {
namespace fuzz {

// Finds a key that appears twice in one object, independently of ParseControlRequest's own
// check (a SAX pass instead of a parser callback).
class DuplicateKeyFinder : public nlohmann::json_sax<nlohmann::json> {
 public:
  bool found = false;
  bool null() override { return true; }
  bool boolean(bool) override { return true; }
  bool number_integer(number_integer_t) override { return true; }
  bool number_unsigned(number_unsigned_t) override { return true; }
  bool number_float(number_float_t, const string_t&) override { return true; }
  bool string(string_t&) override { return true; }
  bool binary(binary_t&) override { return true; }
  bool start_object(std::size_t) override {
    open_.emplace_back();
    return true;
  }
  bool key(string_t& key) override {
    if (!open_.empty() && !open_.back().insert(key).second) found = true;
    return true;
  }
  bool end_object() override {
    if (!open_.empty()) open_.pop_back();
    return true;
  }
  bool start_array(std::size_t) override { return true; }
  bool end_array() override { return true; }
  bool parse_error(std::size_t, const std::string&, const nlohmann::detail::exception&) override {
    return false;
  }

 private:
  std::vector<std::set<std::string>> open_;
};

// `text` without whitespace outside strings.
inline std::string WithoutSpace(std::string_view text) {
  std::string out;
  bool in_string = false, escaped = false;
  for (char c : text) {
    if (in_string) {
      out.push_back(c);
      if (escaped) {
        escaped = false;
      } else if (c == '\\') {
        escaped = true;
      } else if (c == '"') {
        in_string = false;
      }
      continue;
    }
    if (c == '"') in_string = true;
    if (c != ' ' && c != '\t' && c != '\r' && c != '\n') out.push_back(c);
  }
  return out;
}

// Empty when `line` is one well-formed reply line echoing `id` as `id_text`.
inline std::string CheckReplyLine(const std::string& line, const nlohmann::json& id,
                                  const std::string& id_text) {
  using json = nlohmann::json;
  if (line.find('\n') != line.size() - 1) return "reply is not exactly one line";
  const json back = json::parse(line, nullptr, /*allow_exceptions=*/false);
  if (back.is_discarded() || !back.is_object()) return "reply is not a JSON object";
  if (!back.contains("id") || !back.contains("ok") || !back["ok"].is_boolean()) {
    return "reply lacks id or ok";
  }
  if (back.contains("event")) return "reply carries an event key";
  if (line.rfind("{\"id\":" + id_text + (back.size() > 1 ? "," : "}"), 0) != 0) {
    return "reply does not start with the id's text " + id_text.substr(0, 64);
  }
  if (back["id"] != id) return "echoed id differs from the parsed id";
  return "";
}

}  // namespace fuzz

// Empty when every promise holds for `data`; else which one broke.
inline std::string CheckControlProtocolInput(const uint8_t* data, size_t size) {
  using json = nlohmann::json;
  if (size == 0) return "";
  // Small limit so that too-long lines are common; the real limit is exercised in unit tests.
  constexpr size_t kLimit = 512;
  const size_t chunk = 1 + data[0] % 64;
  const std::string_view stream(reinterpret_cast<const char*>(data) + 1, size - 1);
  LineReader reader(kLimit);
  const AccessPolicy policy{{1000}, {27}, 998};
  LineReader::Item item;
  for (size_t at = 0; at < stream.size(); at += chunk) {
    reader.Append(stream.substr(at, chunk));
    while (reader.Next(&item)) {
      json reply;
      if (item.kind == LineReader::Kind::kTooLong) {
        if (item.discarded_bytes <= kLimit) return "too-long line within the limit";
        reply = ErrorReply(nullptr, LineTooLongError(kLimit));
      } else {
        if (item.line.size() > kLimit) return "line over the limit delivered";
        if (item.line.find('\n') != std::string::npos) return "line contains a newline";
        const ParsedControlRequest p = ParseControlRequest(item.line);
        // Duplicate keys are never accepted; a valid, shallow object with one says so.
        fuzz::DuplicateKeyFinder dups;
        const bool parsed = json::sax_parse(item.line, &dups);
        if (p.ok && dups.found) return "request with a duplicate key accepted";
        if (parsed && dups.found && !p.ok && p.error.code != ControlErrorCode::kNotAnObject &&
            p.error.message.find("nested deeper") == std::string::npos &&
            p.error.message.find("duplicate key") == std::string::npos) {
          return "duplicate key not named: " + p.error.message;
        }
        // The id's text is the client's own (whitespace aside) and reads back as the id.
        if (p.id_text != "null" || !p.id.is_null()) {
          if (json::parse(p.id_text, nullptr, false) != p.id) return "id_text is not the id";
          if (fuzz::WithoutSpace(p.id_text) != p.id_text) return "id_text has whitespace";
          if (fuzz::WithoutSpace(item.line).find(":" + p.id_text) == std::string::npos) {
            return "id_text is not the text the client sent";
          }
        }
        if (p.ok && p.request.id_text != p.id_text) return "request's id_text differs";
        if (p.ok) {
          // The request survives being written back and parsed again.
          const ParsedControlRequest again = ParseControlRequest(RequestToJson(p.request).dump());
          if (!again.ok) return "re-serialised request refused: " + again.error.message;
          if (again.request.command != p.request.command || again.request.id != p.request.id ||
              again.request.force != p.request.force || again.request.events != p.request.events) {
            return "re-serialised request differs";
          }
          const auto denied = CheckPermission(p.request.command, {1234, 1234, 1, {}}, policy);
          if (denied.has_value() != IsMutating(p.request.command)) {
            return "permission check disagrees with IsMutating";
          }
          reply = OkReply(p.id);
          if (p.id.is_object()) {
            // Client-shaped data, reserved keys included: never an abort, always well-formed.
            const json with_data = OkReply(p.id, p.id);
            const bool bad = !ReplyDataProblem(p.id).empty();
            if (with_data.value("ok", true) == bad) return "reply data check disagrees";
            if (bad && with_data["error"].value("code", "") != "internal") {
              return "reserved key in reply data is not an internal error";
            }
            const std::string broken =
                fuzz::CheckReplyLine(ToControlReplyLine(with_data, p.id_text), p.id, p.id_text);
            if (!broken.empty()) return "with data: " + broken;
            const json event = json::parse(ToControlLine(EventMessage("state", p.id)));
            if (!event.is_object() || event.value("event", "") != "state" || event.contains("ok")) {
              return "event built from data is malformed";
            }
          }
        } else {
          if (p.error.message.empty()) return "error without a message";
          reply = ErrorReply(p.id, p.error);
        }
        // What the server sends is one line of valid JSON with the id echoed exactly and "ok".
        const std::string broken =
            fuzz::CheckReplyLine(ToControlReplyLine(reply, p.id_text), p.id, p.id_text);
        if (!broken.empty()) return broken;
        continue;
      }
      const std::string broken =
          fuzz::CheckReplyLine(ToControlReplyLine(reply, "null"), nullptr, "null");
      if (!broken.empty()) return broken;
    }
    // Never unbounded buffering: the unfinished line stays within the limit.
    if (reader.partial_bytes() > kLimit) return "unfinished line over the limit buffered";
    if (reader.buffered_bytes() > kLimit) return "buffered bytes over the limit after draining";
  }
  return "";
}

}  // namespace calibd

#ifndef CALIBD_FUZZ_NO_ENTRY_POINT
extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string broken = calibd::CheckControlProtocolInput(data, size);
  if (!broken.empty()) {
    std::fprintf(stderr, "control protocol promise broken: %s\n", broken.c_str());
    std::abort();
  }
  return 0;
}
#endif
