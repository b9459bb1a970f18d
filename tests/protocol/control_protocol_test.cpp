#include "protocol/control_protocol.h"

#include <random>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

namespace calibd {
namespace {

using json = nlohmann::json;
using ::testing::ElementsAre;
using ::testing::HasSubstr;

ControlError ParseError(const std::string& line) {
  const ParsedControlRequest p = ParseControlRequest(line);
  EXPECT_FALSE(p.ok) << line;
  return p.error;
}

TEST(ControlProtocolTest, GreetingCarriesTheProtocolVersionAndNoOk) {
  const json g = GreetingMessage("0.1.0");
  EXPECT_EQ(g["event"], "hello");
  EXPECT_EQ(g["protocol"], "calibd.control");
  EXPECT_EQ(g["protocol_version"], kControlProtocolVersion);
  EXPECT_EQ(g["daemon_version"], "0.1.0");
  EXPECT_FALSE(g.contains("ok"));
  EXPECT_EQ(ToControlLine(g),
            R"({"daemon_version":"0.1.0","event":"hello","protocol":"calibd.control",)"
            R"("protocol_version":1})"
            "\n");
}

TEST(ControlProtocolTest, EveryCommandParsesAndEchoesAnyId) {
  const std::vector<json> ids = {
      nullptr, 7, -1.5, "abc", json::array({1, "x"}), json{{"a", {{"b", true}}}}};
  for (ControlCommand c : AllControlCommands()) {
    for (const json& id : ids) {
      json request = {{"cmd", ControlCommandName(c)}};
      if (!id.is_null()) request["id"] = id;
      const ParsedControlRequest p = ParseControlRequest(request.dump());
      ASSERT_TRUE(p.ok) << request.dump() << ": " << p.error.message;
      EXPECT_EQ(p.request.command, c);
      EXPECT_EQ(p.request.id, id);
      EXPECT_EQ(p.id, id);
      EXPECT_EQ(p.id_text, id.dump());
      EXPECT_EQ(RequestToJson(p.request), request);
    }
  }
  EXPECT_EQ(AllControlCommands().size(), 11u);
}

TEST(ControlProtocolTest, CommandNamesRoundTrip) {
  for (ControlCommand c : AllControlCommands()) {
    ControlCommand back;
    ASSERT_TRUE(ParseControlCommand(ControlCommandName(c), &back));
    EXPECT_EQ(back, c);
  }
  ControlCommand unused;
  EXPECT_FALSE(ParseControlCommand("Status", &unused));
  EXPECT_FALSE(ParseControlCommand("", &unused));
}

TEST(ControlProtocolTest, MutatingCommands) {
  std::vector<std::string> mutating, read_only;
  for (ControlCommand c : AllControlCommands()) {
    (IsMutating(c) ? mutating : read_only).push_back(ControlCommandName(c));
  }
  EXPECT_THAT(mutating, ElementsAre("start_capture", "stop_capture", "calibrate", "cancel", "save",
                                    "reset", "verify"));
  EXPECT_THAT(read_only, ElementsAre("status", "get_result", "subscribe", "get_active"));
}

TEST(ControlProtocolTest, Arguments) {
  ParsedControlRequest p = ParseControlRequest(R"({"id":1,"cmd":"save","force":true})");
  ASSERT_TRUE(p.ok);
  EXPECT_TRUE(p.request.force);
  p = ParseControlRequest(R"({"cmd":"save","force":false})");
  ASSERT_TRUE(p.ok);
  EXPECT_FALSE(p.request.force);
  p = ParseControlRequest(R"({"cmd":"save"})");
  ASSERT_TRUE(p.ok);
  EXPECT_FALSE(p.request.force);
  p = ParseControlRequest(R"({"cmd":"subscribe","events":["progress","state","progress"]})");
  ASSERT_TRUE(p.ok);
  EXPECT_THAT(p.request.events, ElementsAre("progress", "state"));  // duplicates dropped
  p = ParseControlRequest(R"({"cmd":"subscribe","events":[]})");
  ASSERT_TRUE(p.ok);
  EXPECT_TRUE(p.request.events.empty());
  // Whitespace and a trailing '\r' inside the line are JSON whitespace.
  p = ParseControlRequest(" { \"cmd\" : \"status\" } \r");
  EXPECT_TRUE(p.ok);
}

TEST(ControlProtocolTest, ErrorsHaveStableCodesAndNameWhatWasWrong) {
  ControlError e = ParseError("{\"cmd\": ");
  EXPECT_EQ(e.code, ControlErrorCode::kInvalidJson);
  EXPECT_THAT(e.message, HasSubstr("invalid JSON: syntax error"));

  e = ParseError("[\"status\"]");
  EXPECT_EQ(e.code, ControlErrorCode::kNotAnObject);
  EXPECT_EQ(e.message, "a request must be a JSON object, got array");
  EXPECT_EQ(ParseError("42").message, "a request must be a JSON object, got integer");

  ParsedControlRequest p = ParseControlRequest(R"({"id":"a1"})");
  EXPECT_EQ(p.error.code, ControlErrorCode::kMissingCmd);
  EXPECT_EQ(p.error.message,
            "missing \"cmd\": a request names its command (status, start_capture, stop_capture, "
            "calibrate, cancel, get_result, save, reset, subscribe, get_active, verify)");
  EXPECT_EQ(p.id, "a1");  // the id is echoed even in an error

  e = ParseError(R"({"cmd":"launch"})");
  EXPECT_EQ(e.code, ControlErrorCode::kUnknownCmd);
  EXPECT_EQ(e.message,
            "unknown command \"launch\" (commands: status, start_capture, stop_capture, "
            "calibrate, cancel, get_result, save, reset, subscribe, get_active, verify)");

  e = ParseError(R"({"cmd":3})");
  EXPECT_EQ(e.code, ControlErrorCode::kBadArgument);
  EXPECT_EQ(e.message, "\"cmd\" must be a string, got integer");

  e = ParseError(R"({"cmd":"save","force":"yes"})");
  EXPECT_EQ(e.code, ControlErrorCode::kBadArgument);
  EXPECT_EQ(e.message, "save: \"force\" must be a boolean, got string");

  e = ParseError(R"({"cmd":"save","forse":true})");
  EXPECT_EQ(e.code, ControlErrorCode::kBadArgument);
  EXPECT_EQ(e.message, "save: unknown argument \"forse\" (allowed: force)");

  e = ParseError(R"({"cmd":"start_capture","force":true})");
  EXPECT_EQ(e.message, "start_capture: unknown argument \"force\" (takes none)");

  e = ParseError(R"({"cmd":"subscribe","events":"progress"})");
  EXPECT_EQ(e.message,
            "subscribe: \"events\" must be an array of event kinds (state, view, "
            "progress, result, drift, status), got string");
  e = ParseError(R"({"cmd":"subscribe","events":["state",1]})");
  EXPECT_EQ(e.message, "subscribe: \"events\"[1] must be a string, got integer");
  e = ParseError(R"({"cmd":"subscribe","events":["colour"]})");
  EXPECT_EQ(e.message,
            "subscribe: \"events\"[0] = \"colour\": unknown event kind (kinds: state, "
            "view, progress, result, drift, status)");
}

// Found by the fuzzer: nlohmann throws out_of_range (not parse_error) for a number beyond a
// double's range, even from its non-throwing parse. It must be an error reply, not a crash.
TEST(ControlProtocolTest, NumberOverflowIsInvalidJson) {
  for (const char* line : {R"({"cmd":"status","id":1e400})",
                           R"({"cmd":"status","id":9999999999999999999E999999999999999999})"}) {
    const ControlError e = ParseError(line);
    EXPECT_EQ(e.code, ControlErrorCode::kInvalidJson);
    EXPECT_THAT(e.message, HasSubstr("invalid JSON: number overflow parsing")) << line;
  }
}

// Issue #12 item 11: {"cmd":"status","cmd":"reset"} ran reset (nlohmann keeps the last).
TEST(ControlProtocolTest, DuplicateKeysAreRefusedNamingTheKey) {
  ParsedControlRequest p = ParseControlRequest(R"({"id":5,"cmd":"status","cmd":"reset"})");
  ASSERT_FALSE(p.ok);
  EXPECT_EQ(p.error.code, ControlErrorCode::kInvalidJson);
  EXPECT_EQ(p.error.message,
            "invalid JSON: duplicate key \"cmd\" (a key may appear only once in an object)");
  EXPECT_EQ(p.id, 5);  // the id itself is unambiguous: echoed
  EXPECT_EQ(p.id_text, "5");
  // Written differently, the same key (JSON escapes are decoded before comparing).
  p = ParseControlRequest(R"({"cmd":"status","c\u006dd":"reset"})");
  ASSERT_FALSE(p.ok);
  EXPECT_THAT(p.error.message, HasSubstr("duplicate key \"cmd\""));
  // A duplicated id cannot be echoed: which one?
  p = ParseControlRequest(R"({"id":1,"cmd":"status","id":2})");
  ASSERT_FALSE(p.ok);
  EXPECT_THAT(p.error.message, HasSubstr("duplicate key \"id\""));
  EXPECT_TRUE(p.id.is_null());
  EXPECT_EQ(p.id_text, "null");
  // At any depth, and an argument too.
  EXPECT_THAT(ParseError(R"({"id":{"a":1,"b":{"c":1,"c":2}},"cmd":"status"})").message,
              HasSubstr("duplicate key \"c\""));
  EXPECT_THAT(ParseError(R"({"cmd":"save","force":false,"force":true})").message,
              HasSubstr("duplicate key \"force\""));
  // The same key in different objects is no duplicate.
  p = ParseControlRequest(R"({"id":{"cmd":1,"x":{"cmd":2}},"cmd":"status"})");
  EXPECT_TRUE(p.ok) << p.error.message;
  p = ParseControlRequest(R"({"id":[{"a":1},{"a":2}],"cmd":"status"})");
  EXPECT_TRUE(p.ok) << p.error.message;
  // A long or odd key is quoted short and escaped.
  const std::string key(300, 'k');
  const ControlError e = ParseError("{\"" + key + "\":1,\"" + key + "\":2,\"cmd\":\"status\"}");
  EXPECT_LE(e.message.size(), 200u);
}

// Issue #12 item 11: a big integer id came back as a float (1.2345678901234568e+29).
TEST(ControlProtocolTest, TheIdIsEchoedExactlyAsWritten) {
  struct Case {
    std::string sent, echoed;
  };
  const std::vector<Case> cases = {
      {"18446744073709551615", "18446744073709551615"},
      {"-9223372036854775808", "-9223372036854775808"},
      {"123456789012345678901234567890", "123456789012345678901234567890"},
      {"-123456789012345678901234567890", "-123456789012345678901234567890"},
      {"1e2", "1e2"},
      {"1.50", "1.50"},
      {"-0", "-0"},
      {"7", "7"},
      {R"("\u00e9\n")", R"("\u00e9\n")"},
      {R"("a b")", R"("a b")"},
      {"[ 1 , 123456789012345678901234567890 ,\t\"x y\" ]",
       R"([1,123456789012345678901234567890,"x y"])"},
      {R"({ "b" : 1 , "a" : [ ] })", R"({"b":1,"a":[]})"},
      {"null", "null"},
      {"true", "true"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.sent);
    for (const std::string& line : {"{\"id\":" + c.sent + ",\"cmd\":\"status\"}",
                                    "{ \"cmd\" : \"status\" , \"i\\u0064\" : " + c.sent + " }",
                                    "{\"cmd\":\"nope\",\"id\":" + c.sent + "}"}) {
      SCOPED_TRACE(line);
      const ParsedControlRequest p = ParseControlRequest(line);
      EXPECT_EQ(p.id_text, c.echoed);
      EXPECT_EQ(p.id, json::parse(c.sent));
      if (p.ok) {
        EXPECT_EQ(p.request.id_text, c.echoed);
      }
      const json reply =
          p.ok ? OkReply(p.request.id, {{"state", "idle"}}) : ErrorReply(p.id, p.error);
      const std::string wire = ToControlReplyLine(reply, p.id_text);
      EXPECT_EQ(wire.substr(0, 6 + c.echoed.size() + 1), "{\"id\":" + c.echoed + ",");
      EXPECT_EQ(wire.back(), '\n');
      EXPECT_EQ(wire.find('\n'), wire.size() - 1);
      const json back = json::parse(wire);
      EXPECT_EQ(back["id"], json::parse(c.sent));
      EXPECT_EQ(back["ok"], p.ok);
    }
  }
  // No id: null. An id the reply object lacks or gets wrong is still the request's.
  EXPECT_EQ(ParseControlRequest(R"({"cmd":"status"})").id_text, "null");
  EXPECT_EQ(ToControlReplyLine(json{{"ok", true}}, "12345678901234567890123"),
            "{\"id\":12345678901234567890123,\"ok\":true}\n");
  EXPECT_EQ(ToControlReplyLine(json{{"ok", true}, {"id", 3}}, ""), "{\"id\":null,\"ok\":true}\n");
  EXPECT_EQ(ToControlReplyLine(json::object(), "1"), "{\"id\":1}\n");
  const json not_object = json::parse(ToControlReplyLine(json::array(), "1"));
  EXPECT_EQ(not_object["id"], 1);
  EXPECT_EQ(not_object["error"]["code"], "internal");
}

TEST(ControlProtocolTest, InvalidJsonMessageQuotesLittleInput) {
  const std::string line = "{\"cmd\":\"status\",\"id\":\"" + std::string(5000, 'x') + "\u0001\"}";
  const ControlError e = ParseError(line);
  EXPECT_EQ(e.code, ControlErrorCode::kInvalidJson);
  EXPECT_LE(e.message.size(), 200u);
}

TEST(ControlProtocolTest, QuotedInputIsShortAndValidUtf8) {
  // 100 two-byte characters: the quote is cut at 64 bytes on a character boundary.
  std::string name;
  for (int i = 0; i < 100; ++i) name += "\xC3\xA9";
  const ControlError e = ParseError(json{{"cmd", name}}.dump());
  EXPECT_EQ(e.code, ControlErrorCode::kUnknownCmd);
  std::string expected_prefix = "unknown command \"";
  for (int i = 0; i < 32; ++i) expected_prefix += "\xC3\xA9";
  EXPECT_EQ(e.message.substr(0, expected_prefix.size() + 4), expected_prefix + "...\"");
  // The message survives a JSON round trip unchanged (it is valid UTF-8).
  EXPECT_EQ(json::parse(ToControlLine(ErrorReply(nullptr, e)))["error"]["message"], e.message);
}

TEST(ControlProtocolTest, DeepNestingIsRefusedBeforeParsing) {
  const std::string deep =
      "{\"cmd\":\"status\",\"id\":" + std::string(1000, '[') + std::string(1000, ']') + "}";
  const ControlError e = ParseError(deep);
  EXPECT_EQ(e.code, ControlErrorCode::kInvalidJson);
  EXPECT_EQ(e.message, "invalid JSON: nested deeper than 32 levels");
  // Brackets inside strings do not count; 32 levels are fine.
  EXPECT_TRUE(ParseControlRequest(
                  "{\"cmd\":\"status\",\"id\":\"[[[[\\\"[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[\"}")
                  .ok);
  const std::string ok_depth =
      "{\"cmd\":\"status\",\"id\":" + std::string(31, '[') + std::string(31, ']') + "}";
  EXPECT_TRUE(ParseControlRequest(ok_depth).ok);
}

TEST(ControlProtocolTest, RepliesAndEvents) {
  const json ok = OkReply("r1", {{"state", "idle"}});
  EXPECT_EQ(ToControlLine(ok), "{\"id\":\"r1\",\"ok\":true,\"state\":\"idle\"}\n");
  const json err = ErrorReply(5, {ControlErrorCode::kInvalidState, "calibrate: no views kept"});
  EXPECT_EQ(ToControlLine(err),
            "{\"error\":{\"code\":\"invalid_state\",\"message\":\"calibrate: no views kept\"},"
            "\"id\":5,\"ok\":false}\n");
  const json ev = EventMessage("progress", {{"iteration", 3}});
  EXPECT_EQ(ToControlLine(ev), "{\"event\":\"progress\",\"iteration\":3}\n");
  EXPECT_FALSE(ev.contains("ok"));
  // Every code's wire name is the enum's JSON name.
  for (int c = 0; c <= static_cast<int>(ControlErrorCode::kInternal); ++c) {
    const auto code = static_cast<ControlErrorCode>(c);
    EXPECT_EQ(json(code).get<std::string>(), ControlErrorCodeName(code));
  }
}

// Issue #12 item 1: the service's status carried "error" in state failed and OkReply aborted
// the daemon on it. Data is built at run time, so a reserved key must come back as a
// well-formed internal error naming the key, never an abort.
TEST(ControlProtocolTest, ReservedKeysInReplyDataAreAnInternalErrorNamingTheKey) {
  for (const char* key : {"error", "ok", "id"}) {
    SCOPED_TRACE(key);
    const json data = {{"state", "failed"}, {key, "view 50 does not exist"}};
    const json reply = OkReply(7, data);
    EXPECT_EQ(reply["id"], 7);
    EXPECT_EQ(reply["ok"], false);
    EXPECT_EQ(reply["error"]["code"], "internal");
    EXPECT_THAT(reply["error"]["message"].get<std::string>(),
                HasSubstr("reserved key \"" + std::string(key) + "\""));
    EXPECT_FALSE(reply.contains("state"));  // nothing of the data is sent
    EXPECT_THAT(ReplyDataProblem(data), HasSubstr(key));
    const json back = json::parse(ToControlLine(reply));
    EXPECT_EQ(back, reply);
  }
  const json reply = OkReply("x", json::array({1, 2}));
  EXPECT_EQ(reply["ok"], false);
  EXPECT_EQ(reply["id"], "x");
  EXPECT_THAT(reply["error"]["message"].get<std::string>(), HasSubstr("array, not an object"));
  EXPECT_EQ(ReplyDataProblem({{"state", "idle"}}), "");
}

TEST(ControlProtocolTest, ReservedKeysInEventDataAreAVisibleInternalError) {
  for (const json& data :
       {json{{"ok", true}, {"state", "idle"}}, json{{"event", "view"}}, json("text")}) {
    SCOPED_TRACE(data.dump());
    EXPECT_NE(EventDataProblem(data), "");
    const json event = EventMessage("state", data);
    EXPECT_EQ(event["event"], "state");
    EXPECT_FALSE(event.contains("ok"));
    EXPECT_EQ(event["error"]["code"], "internal");
    EXPECT_THAT(event["error"]["message"].get<std::string>(),
                HasSubstr("the daemon built an invalid state event"));
    EXPECT_FALSE(event.contains("state"));
  }
  // "error" is an event's own key (a status event in state failed carries one).
  EXPECT_EQ(EventDataProblem({{"error", "x"}}), "");
  EXPECT_EQ(EventMessage("status", {{"error", "x"}})["error"], "x");
}

TEST(ControlProtocolTest, InvalidUtf8NeverThrowsWhenSerialised) {
  const json reply = OkReply(nullptr, {{"text", std::string("a\xFF"
                                                            "b")}});
  const std::string line = ToControlLine(reply);
  EXPECT_EQ(json::parse(line)["text"],
            "a\xEF\xBF\xBD"
            "b");
}

std::vector<LineReader::Item> Drain(LineReader* reader) {
  std::vector<LineReader::Item> items;
  LineReader::Item item;
  while (reader->Next(&item)) items.push_back(item);
  return items;
}

TEST(LineReaderTest, SplitsLinesAcrossAppends) {
  LineReader reader;
  reader.Append("{\"cmd\":\"st");
  EXPECT_TRUE(Drain(&reader).empty());
  EXPECT_EQ(reader.partial_bytes(), 10u);
  reader.Append("atus\"}\r\n\n\r\n{\"cmd\":\"reset\"}\n{\"c");
  const auto items = Drain(&reader);
  ASSERT_EQ(items.size(), 2u);  // the empty lines are skipped
  EXPECT_EQ(items[0].kind, LineReader::Kind::kLine);
  EXPECT_EQ(items[0].line, "{\"cmd\":\"status\"}");
  EXPECT_EQ(items[1].line, "{\"cmd\":\"reset\"}");
  EXPECT_EQ(reader.partial_bytes(), 3u);
  EXPECT_EQ(reader.buffered_bytes(), 3u);
}

TEST(LineReaderTest, LineAtTheLimitPassesOneByteMoreIsRefused) {
  LineReader reader(kMaxControlLineBytes);
  const std::string at_limit(kMaxControlLineBytes, 'x');
  reader.Append(at_limit + "\n");
  auto items = Drain(&reader);
  ASSERT_EQ(items.size(), 1u);
  EXPECT_EQ(items[0].kind, LineReader::Kind::kLine);
  EXPECT_EQ(items[0].line.size(), kMaxControlLineBytes);

  reader.Append(at_limit + "y\n{\"cmd\":\"status\"}\n");
  items = Drain(&reader);
  ASSERT_EQ(items.size(), 2u);
  EXPECT_EQ(items[0].kind, LineReader::Kind::kTooLong);
  EXPECT_EQ(items[1].kind, LineReader::Kind::kLine);
  EXPECT_EQ(items[1].line, "{\"cmd\":\"status\"}");
}

TEST(LineReaderTest, EndlessLineIsReportedOnceAndNeverBuffered) {
  LineReader reader(1024);
  std::mt19937 rng(5);
  size_t max_buffered = 0;
  int too_long = 0;
  // 10 MB without a newline, in chunks of random size up to 4 KiB, drained after each.
  for (size_t sent = 0; sent < 10'000'000;) {
    const size_t n = 1 + rng() % 4096;
    reader.Append(std::string(n, 'a'));
    sent += n;
    for (const auto& item : Drain(&reader)) {
      EXPECT_EQ(item.kind, LineReader::Kind::kTooLong);
      EXPECT_GT(item.discarded_bytes, 1024u);
      ++too_long;
    }
    max_buffered = std::max(max_buffered, reader.buffered_bytes());
  }
  EXPECT_EQ(too_long, 1);
  EXPECT_TRUE(reader.discarding());
  EXPECT_LE(max_buffered, 1024u);
  // Resynchronised at the next newline.
  reader.Append("tail\n{\"cmd\":\"status\"}\n");
  const auto items = Drain(&reader);
  ASSERT_EQ(items.size(), 1u);
  EXPECT_EQ(items[0].line, "{\"cmd\":\"status\"}");
  EXPECT_FALSE(reader.discarding());
}

TEST(LineReaderTest, ByteByByteEqualsAllAtOnce) {
  std::string stream;
  std::mt19937 rng(11);
  for (int i = 0; i < 200; ++i) {
    const int len = rng() % 40 == 0 ? 300 : rng() % 60;  // some lines over the 256 limit
    for (int k = 0; k < len; ++k) stream += static_cast<char>('a' + rng() % 26);
    stream += rng() % 5 == 0 ? "\r\n" : "\n";
  }
  auto run = [&](size_t chunk) {
    LineReader reader(256);
    std::vector<std::pair<LineReader::Kind, std::string>> out;
    for (size_t i = 0; i < stream.size(); i += chunk) {
      reader.Append(std::string_view(stream).substr(i, chunk));
      for (const auto& item : Drain(&reader)) out.emplace_back(item.kind, item.line);
    }
    return out;
  };
  const auto whole = run(stream.size());
  EXPECT_EQ(run(1), whole);
  EXPECT_EQ(run(7), whole);
  EXPECT_EQ(run(256), whole);
  int too_long = 0;
  for (const auto& [kind, line] : whole) {
    if (kind == LineReader::Kind::kTooLong) {
      ++too_long;
    } else {
      EXPECT_LE(line.size(), 256u);
      EXPECT_FALSE(line.empty());
      EXPECT_EQ(line.find('\r'), std::string::npos);
    }
  }
  EXPECT_GT(too_long, 0);
}

TEST(LineReaderTest, TooLongErrorReply) {
  const json reply = ErrorReply(nullptr, LineTooLongError());
  EXPECT_EQ(reply["error"]["code"], "line_too_long");
  EXPECT_EQ(reply["error"]["message"],
            "line longer than 65536 bytes: discarded up to the next newline");
  EXPECT_TRUE(reply["id"].is_null());
}

TEST(PermissionTest, RootDaemonUserAndListsMayMutate) {
  AccessPolicy policy;
  policy.daemon_uid = 998;
  policy.allow_uids = {1000};
  policy.allow_gids = {27};
  auto allowed = [&](uint32_t uid, uint32_t gid) {
    return IsPrivilegedPeer({uid, gid, 1, {}}, policy);
  };
  EXPECT_TRUE(allowed(0, 0));        // root
  EXPECT_TRUE(allowed(998, 998));    // the daemon's own user
  EXPECT_TRUE(allowed(1000, 1000));  // listed uid
  EXPECT_TRUE(allowed(1001, 27));    // listed gid
  EXPECT_FALSE(allowed(1001, 1001));
  // The overflow id is never granted through the lists (PrivateUsers=yes maps every peer to it).
  policy.allow_uids.push_back(65534);
  policy.allow_gids.push_back(65534);
  EXPECT_FALSE(allowed(65534, 65534));
}

// Issue #12 item 13: allow_gids matched the primary gid only.
TEST(PermissionTest, SupplementaryGroupsCountForAllowGids) {
  AccessPolicy policy;
  policy.daemon_uid = 998;
  policy.allow_gids = {27, 65534};
  EXPECT_TRUE(IsPrivilegedPeer({1001, 1001, 1, {100, 27}}, policy));
  EXPECT_FALSE(IsPrivilegedPeer({1001, 1001, 1, {100, 28}}, policy));
  EXPECT_FALSE(IsPrivilegedPeer({1001, 1001, 1, {65534}}, policy));  // never the overflow id
  const auto denied = CheckPermission(ControlCommand::kReset, {1001, 1001, 1, {100, 28}}, policy);
  ASSERT_TRUE(denied);
  EXPECT_EQ(denied->message,
            "reset changes the daemon's state: uid 1001 (gid 1001, groups 100, 28) is neither "
            "root, the daemon's user (uid 998) nor listed in control.allow_uids / "
            "control.allow_gids");
  // A peer in thousands of groups gets a message of bounded length.
  PeerCredentials many{1001, 1001, 1, {}};
  for (uint32_t g = 2000; g < 6000; ++g) many.groups.push_back(g);
  const auto long_denied = CheckPermission(ControlCommand::kReset, many, policy);
  ASSERT_TRUE(long_denied);
  EXPECT_THAT(long_denied->message, HasSubstr("2015, ... (4000 groups)"));
  EXPECT_LE(long_denied->message.size(), 400u);
}

TEST(PermissionTest, OnlyMutatingCommandsAreChecked) {
  const AccessPolicy policy{{}, {}, 998};
  const PeerCredentials stranger{1234, 100, 42, {}};
  for (ControlCommand c : AllControlCommands()) {
    const auto denied = CheckPermission(c, stranger, policy);
    EXPECT_EQ(denied.has_value(), IsMutating(c)) << ControlCommandName(c);
    EXPECT_FALSE(CheckPermission(c, {0, 0, 1, {}}, policy).has_value());
  }
  const auto denied = CheckPermission(ControlCommand::kSave, stranger, policy);
  ASSERT_TRUE(denied);
  EXPECT_EQ(denied->code, ControlErrorCode::kPermissionDenied);
  EXPECT_EQ(denied->message,
            "save changes the daemon's state: uid 1234 (gid 100) is neither root, the daemon's "
            "user (uid 998) nor listed in control.allow_uids / control.allow_gids");
}

}  // namespace
}  // namespace calibd
