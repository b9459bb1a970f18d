// protocol/status.h and protocol/replies.h: (a) the status objects and events that calibd run
// produced (captured into tests/protocol/data/ by tests/protocol/data/capture_golden.py) come
// back from from_json then to_json exactly, as text, so key for key and type for type; (b) every
// member of them missing, null, or of another type, in turn, parses without throwing and
// leaves exactly that member unset; (c) the same for every event payload; and the reply views
// calibctl reads are as lenient.
#include "protocol/status.h"

#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "protocol/replies.h"

namespace calibd::protocol {
namespace {

using json = nlohmann::json;

const std::string kDataDir = std::string(CALIBD_SOURCE_DIR) + "/tests/protocol/data";

json Load(const std::string& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  return json::parse(text.str());
}

// Every golden file whose name starts with `prefix`, by name.
std::map<std::string, json> Golden(const std::string& prefix) {
  std::map<std::string, json> files;
  for (const auto& entry : std::filesystem::directory_iterator(kDataDir)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind(prefix, 0) == 0 && entry.path().extension() == ".json") {
      files[name] = Load(entry.path().string());
    }
  }
  return files;
}

// Parses `payload` as T and writes it again.
template <typename T>
json RoundTrip(const json& payload) {
  T value;
  from_json(payload, value);
  json back;
  to_json(back, value);
  return back;
}

// The payload of an event message, parsed as its kind's struct and written again.
json RoundTripEvent(const std::string& kind, const json& payload) {
  if (kind == "state") return RoundTrip<StateEvent>(payload);
  if (kind == "view") return RoundTrip<ViewEvent>(payload);
  if (kind == "progress") return RoundTrip<ProgressEvent>(payload);
  if (kind == "result") return RoundTrip<ResultEvent>(payload);
  if (kind == "drift") return RoundTrip<DriftEvent>(payload);
  if (kind == "status") return RoundTrip<StatusEvent>(payload);
  ADD_FAILURE() << "no struct for event kind " << kind;
  return nullptr;
}

// The members that are always written, as null when unset, by JSON pointer of the payload.
std::set<std::string> NullablePaths(const std::string& kind) {
  const std::set<std::string> status = {"/result", "/active", "/verification",
                                        "/verification/verdict"};
  if (kind == "status") return status;
  if (kind == "state") {
    std::set<std::string> nested;
    for (const auto& p : status) nested.insert("/status" + p);
    return nested;
  }
  if (kind == "result") return {"/result"};
  if (kind == "drift") return {"/verdict"};
  return {};
}

// Values that are of another type than `original` for the reading rules (protocol/
// json_fields.h): a double member takes any number, an integer member no float.
std::vector<json> WrongTypes(const json& original) {
  const std::vector<json> all = {json("text"),  json(true),    json(5),
                                 json(1.5),     json::array(), json::array({1, "a"}),
                                 json::object()};
  std::vector<json> wrong;
  for (const auto& v : all) {
    bool same = v.type() == original.type();
    if (original.is_number_float() && v.is_number()) same = true;
    if ((original.is_number_integer() || original.is_number_unsigned()) &&
        (v.is_number_integer() || v.is_number_unsigned())) {
      same = true;
    }
    // A null member is a nullable struct (or a verdict): an object may be a valid, empty one.
    if (original.is_null() && v.is_object()) same = true;
    if (!same) wrong.push_back(v);
  }
  return wrong;
}

// One damage: the payload with the member at `pointer` changed to `value` (removed when
// `remove`), and what to_json must give after from_json.
struct Damage {
  std::string pointer;
  std::string what;
  json damaged;
  json expected;
};

// Every damage of every member of `payload`, recursively (objects, and the elements of arrays
// of objects). `nullable` as NullablePaths.
void ForEachDamage(const json& payload, const std::set<std::string>& nullable,
                   const std::function<void(const Damage&)>& use) {
  std::function<void(const json&, const std::string&)> walk = [&](const json& node,
                                                                  const std::string& at) {
    if (node.is_array()) {
      // A list of strings drops an element of another type (the others stay, in order).
      bool strings = !node.empty();
      for (const auto& e : node) strings = strings && e.is_string();
      for (size_t i = 0; i < node.size(); ++i) {
        const json::json_pointer pointer(at + "/" + std::to_string(i));
        if (strings) {
          json expected = payload;
          expected[pointer.parent_pointer()].erase(i);
          for (const json& wrong : {json(5), json(nullptr), json::object()}) {
            json damaged = payload;
            damaged[pointer] = wrong;
            use({pointer.to_string(), "set to " + wrong.dump(), damaged, expected});
          }
        }
        walk(node[i], pointer.to_string());
      }
      return;
    }
    if (!node.is_object()) return;
    for (const auto& [key, value] : node.items()) {
      const json::json_pointer pointer(at + "/" + key);
      const bool is_nullable = nullable.count(pointer.to_string()) > 0;
      // Unset: absent, or null for a nullable member.
      json unset = payload;
      if (is_nullable) {
        unset[pointer] = nullptr;
      } else {
        unset[pointer.parent_pointer()].erase(key);
      }
      const bool is_failure = key == "failure" && at.empty();
      json removed = payload;
      removed[pointer.parent_pointer()].erase(key);
      use({pointer.to_string(), "removed", removed, unset});
      json null = payload;
      null[pointer] = nullptr;
      use({pointer.to_string(), "null", null, unset});
      for (const auto& wrong : WrongTypes(value)) {
        json damaged = payload;
        damaged[pointer] = wrong;
        json expected = unset;
        // A failure that cannot be read still says something failed (protocol/status.h), and
        // a number as its message is kept as text.
        if (is_failure) expected[pointer] = json::object();
        if (key == "message" && at == "/failure" && wrong.is_number()) {
          expected[pointer] = wrong.dump();
        }
        use({pointer.to_string(), "set to " + wrong.dump(), damaged, expected});
      }
      walk(value, pointer.to_string());
    }
  };
  walk(payload, "");
}

void ExpectLenient(const std::string& kind, const std::string& name, const json& payload);

// ---- (a) round trip ----

TEST(StatusGoldenTest, TheGoldenFilesCoverEveryStateAndEventKind) {
  std::set<std::string> states;
  for (const auto& [name, status] : Golden("status_")) states.insert(status.value("state", ""));
  for (const char* state : {"idle", "capturing", "calibrating", "done", "verifying"}) {
    EXPECT_TRUE(states.count(state)) << "no golden status in state " << state;
  }
  std::set<std::string> kinds;
  for (const auto& [name, event] : Golden("event_")) kinds.insert(event.value("event", ""));
  for (const char* kind : {"state", "view", "progress", "result", "drift", "status"}) {
    EXPECT_TRUE(kinds.count(kind)) << "no golden event of kind " << kind;
  }
}

TEST(StatusGoldenTest, EveryStatusTheDaemonProducedComesBackExactly) {
  const auto files = Golden("status_");
  ASSERT_GE(files.size(), 6u);
  for (const auto& [name, status] : files) {
    EXPECT_EQ(RoundTrip<Status>(status).dump(), status.dump()) << name;
  }
}

TEST(StatusGoldenTest, EveryEventTheDaemonProducedComesBackExactly) {
  const auto files = Golden("event_");
  ASSERT_GE(files.size(), 6u);
  for (const auto& [name, event] : files) {
    ASSERT_TRUE(EventKindOf(event).has_value()) << name;
    const json payload = EventPayloadOf(event);
    EXPECT_FALSE(payload.contains("event"));
    EXPECT_EQ(RoundTripEvent(*EventKindOf(event), payload).dump(), payload.dump()) << name;
  }
}

// The verification trend (StateStore, verification_trend.json) holds one VerificationSummary
// per verification, as the daemon wrote them.
TEST(StatusGoldenTest, EveryVerificationSummaryOfTheTrendComesBackExactly) {
  const json trend = Load(kDataDir + "/trend_verification.json");
  ASSERT_TRUE(trend["verifications"].is_array());
  ASSERT_FALSE(trend["verifications"].empty());
  for (const auto& summary : trend["verifications"]) {
    EXPECT_EQ(RoundTrip<VerificationSummary>(summary).dump(), summary.dump());
    ExpectLenient("drift", "trend entry", summary);
  }
}

// Every optional member of the status, set as the daemon sets it (daemon/ StatusLocked: the
// camera's error and last frames, a capture error, an unsaved session, the uncertainty, the
// verification's progress, a failure, a verification that could not decide, the frames'
// latency) and the counters.
TEST(StatusGoldenTest, AStatusWithEveryOptionalMemberComesBackExactly) {
  const json status = json::parse(R"json({
    "state": "failed", "state_since": "2026-12-13T18:15:00.000Z",
    "camera": {"source": "aravis", "connected": false, "state": "disconnected", "frames": 10,
               "incomplete": 1, "skipped": 2, "underruns": 3, "unreadable": 4, "invalid": 5,
               "fps": 0.0, "error": "no camera", "last_unreadable": "frame1.png: empty",
               "last_invalid": "frame 9: empty image",
               "latency": {"samples": 300, "p50_ms": 7.5, "p99_ms": 31.0, "max_ms": 88.25,
                           "frames": 12000, "total_ms": 98765.5}},
    "capture": {"kept": 3, "target": 15, "coverage": 0.25, "border_coverage": 0.125,
                "ready": false, "missing": ["cell r0c0 (top-left corner)", "tilt left"],
                "rejected": {"blurred": 0, "moving": 12}, "frames_seen": 40,
                "next_pose": "move the board to the top-left corner",
                "uncertainty": {"views": 3, "focal_std_fraction": 0.02,
                                "principal_std_px": 4.5},
                "frames_wrong_size": 7, "error": "frames are 64x48 but ...",
                "session_save_error": "cannot rename: Is a directory"},
    "optimizer": {"method": "lm", "running": false, "phase": "", "iteration": 0,
                  "iterations": 0, "best_fitness": 0.0, "evaluations": 0},
    "result": {"rms_px": 0.5, "method": "lm", "termination": "converged",
               "finished_at": "2026-12-13T18:10:00.000Z", "views": 3, "verdict": "fail",
               "verdict_reasons": [{"figure": "num_views", "value": 3.0, "limit": 10.0,
                                    "rule": ">=", "passed": false, "message": "too few"},
                                   "an older reason"],
               "held_out_rms_px": 0.75,
               "intrinsics": {"fx": 1.0, "fy": 2.0, "skew": 0.0, "cx": 3.0, "cy": 4.0,
                              "k1": 0.1, "k2": 0.2, "p1": 0.3, "p2": 0.4, "k3": 0.5}},
    "active": {"id": "", "activated_at": "", "rms_px": 0.0},
    "history": 0,
    "verification": {"verdict": null, "error": "frames are 64x48 but the active ...",
                     "verified_at": "2026-12-13T18:00:00.000Z", "calibration_id": ""},
    "verification_progress": {"kept": 1, "target": 5},
    "failure": {"message": "no board in any view"},
    "counters": {"views_kept": 29, "views_rejected": {"moving": 400, "no_board": 0},
                 "calibrations": {"pass": 2, "cancelled": 1}, "activations": 2,
                 "verifications": {"ok": 5, "undecided": 1}}})json");
  EXPECT_EQ(RoundTrip<Status>(status).dump(), status.dump());
}

// ---- (b), (c) leniency ----

void ExpectLenient(const std::string& kind, const std::string& name, const json& payload) {
  int cases = 0;
  ForEachDamage(payload, NullablePaths(kind), [&](const Damage& d) {
    ++cases;
    json back;
    EXPECT_NO_THROW(back = RoundTripEvent(kind, d.damaged)) << name << " " << d.pointer;
    EXPECT_EQ(back.dump(), d.expected.dump())
        << name << ": " << d.pointer << " " << d.what << " must leave only it unset";
  });
  EXPECT_GT(cases, 0) << name;
}

TEST(StatusLeniencyTest, EveryMemberMissingNullOrOfAnotherTypeIsUnsetAndOnlyIt) {
  for (const auto& [name, status] : Golden("status_")) ExpectLenient("status", name, status);
}

TEST(StatusLeniencyTest, EveryEventPayloadMemberMissingNullOrOfAnotherTypeIsUnsetAndOnlyIt) {
  for (const auto& [name, event] : Golden("event_")) {
    ExpectLenient(EventKindOf(event).value_or("?"), name, EventPayloadOf(event));
  }
}

TEST(StatusLeniencyTest, AnythingAtAllParsesWithoutThrowing) {
  const std::vector<json> odd = {json(nullptr),
                                 json("text"),
                                 json(true),
                                 json(-1),
                                 json(1e308),
                                 json(-0.5),
                                 json::array(),
                                 json::array({1, "a", nullptr}),
                                 json::object(),
                                 json({{"k", {{"deep", 1}}}}),
                                 json(18446744073709551615ull)};
  for (const auto& v : odd) {
    for (const char* kind : {"state", "view", "progress", "result", "drift", "status"}) {
      EXPECT_NO_THROW(RoundTripEvent(kind, v)) << kind << " " << v.dump();
    }
    // Nothing is read from a value that is not an object: only the nullable members remain.
    EXPECT_EQ(RoundTrip<Status>(v).dump(), R"({"active":null,"result":null,"verification":null})");
    EXPECT_EQ(RoundTrip<ViewEvent>(v).dump(), "{}");
    EXPECT_NO_THROW(v.get<CalibrationView>());
    EXPECT_NO_THROW(v.get<ActiveReply>());
    EXPECT_NO_THROW(v.get<CommandReply>());
    EXPECT_NO_THROW(v.get<ErrorReplyView>());
    EXPECT_NO_THROW(ResultDocumentOf(v));
    EXPECT_NO_THROW(StatusObjectOf(v));
    EXPECT_NO_THROW(EventPayloadOf(v));
    EXPECT_FALSE(IsOkReply(v));
  }
}

TEST(StatusLeniencyTest, IntegersOutOfTheMembersRangeAreUnset) {
  CaptureStatus capture;
  from_json(json({{"kept", 4294967296LL}, {"frames_wrong_size", -1}, {"target", -3}}), capture);
  EXPECT_FALSE(capture.kept.has_value());
  EXPECT_FALSE(capture.frames_wrong_size.has_value());
  EXPECT_EQ(capture.target, -3);
  CameraStatus camera;
  from_json(json({{"frames", 18446744073709551615ull}, {"fps", 30}}), camera);
  EXPECT_EQ(camera.frames, 18446744073709551615ull);
  EXPECT_EQ(camera.fps, 30.0);  // a double member takes an integer
}

TEST(StatusLeniencyTest, ListsAndMapsKeepTheElementsOfTheirType) {
  CaptureStatus capture;
  from_json(json::parse(R"({"missing": ["a", 1, null, "b"], "rejected": {"moving": 3,
                            "blurred": "x", "duplicate": 1.5}})"),
            capture);
  EXPECT_EQ(capture.missing, (std::vector<std::string>{"a", "b"}));
  EXPECT_EQ(capture.rejected, (std::map<std::string, int>{{"moving", 3}}));
}

// ---- The envelope ----

TEST(StatusEnvelopeTest, EventKindAndPayload) {
  const json event = {{"event", "drift"}, {"verdict", "ok"}};
  EXPECT_EQ(EventKindOf(event), "drift");
  EXPECT_EQ(EventPayloadOf(event), json({{"verdict", "ok"}}));
  EXPECT_EQ(EventKindOf(json({{"event", 5}})), std::nullopt);
}

TEST(StatusEnvelopeTest, StatusObjectOfFindsTheStatusInAReply) {
  const json flat = {{"ok", true}, {"state", "idle"}};
  EXPECT_EQ(&StatusObjectOf(flat), &flat);
  const json nested = {{"ok", true}, {"status", {{"state", "idle"}}}};
  EXPECT_EQ(StatusObjectOf(nested), json({{"state", "idle"}}));
}

// ---- Reply views ----

TEST(RepliesTest, TheViewsReadWhatTheDaemonSends) {
  auto error = json::parse(R"({"id": 1, "ok": false, "error": {"code": "invalid_state",
                                                                 "message": "m"}})")
                   .get<ErrorReplyView>();
  ASSERT_TRUE(error.error.has_value());
  EXPECT_EQ(error.error->code, "invalid_state");
  EXPECT_EQ(error.error->message, "m");
  error = json::parse(R"({"ok": false, "error": "plain"})").get<ErrorReplyView>();
  EXPECT_FALSE(error.error.has_value());
  EXPECT_EQ(error.error_text, "plain");

  const auto save = json::parse(R"({"ok": true, "active": {"id": "X", "activated_at": "T",
                                                             "rms_px": 0.1}, "history": 2})")
                        .get<CommandReply>();
  EXPECT_EQ(save.active->id, "X");
  EXPECT_EQ(save.history, 2);
  const auto verify =
      json::parse(R"({"ok": true, "state": "verifying", "views": 5})").get<CommandReply>();
  EXPECT_EQ(verify.state, "verifying");
  EXPECT_EQ(verify.views, 5);

  const auto active = json::parse(R"({"ok": true,
      "result": {"id": "A", "activated_at": "T", "rms_px": 0.1},
      "history": [{"id": "A", "activated_at": "T", "rms_px": null, "verdict": "pass",
                   "active": true}, 5],
      "folder": "/var/lib/calibd/history/A"})")
                          .get<ActiveReply>();
  EXPECT_EQ(active.id, "A");
  ASSERT_EQ(active.history->size(), 1u);
  EXPECT_FALSE((*active.history)[0].rms_px.has_value());
  EXPECT_EQ((*active.history)[0].active, true);
  EXPECT_EQ(active.folder, "/var/lib/calibd/history/A");
}

TEST(RepliesTest, TheCalibrationViewReadsWhatCalibctlShows) {
  const auto v = json::parse(R"json({
    "method": "hybrid", "rms_px": 0.01, "num_corners": 1200, "usable": true,
    "termination": "converged", "verdict": "pass", "verdict_reasons": [],
    "views": [{"used": true}, {"used": false}, 7],
    "validation": {"held_out_rms_px": 0.02},
    "intrinsics": {"fx": 1.0, "fy": 2.0},
    "camera_matrix": [[1.0, 0.0, 3.0], [0, 2.0, "x"]], "distortion": [0.1, null],
    "uncertainty": {"std": {"fx": 0.5}, "estimated": ["fx", 3]}})json")
                     .get<CalibrationView>();
  EXPECT_EQ(v.method, "hybrid");
  EXPECT_EQ(v.num_corners, 1200);
  ASSERT_EQ(v.views->size(), 3u);
  EXPECT_EQ((*v.views)[0].used, true);
  EXPECT_FALSE((*v.views)[2].used.has_value());
  EXPECT_FALSE(v.view_count.has_value());
  EXPECT_EQ(v.held_out_rms_px, 0.02);
  EXPECT_EQ(v.intrinsics->fy, 2.0);
  ASSERT_EQ(v.camera_matrix.size(), 2u);
  EXPECT_EQ(v.camera_matrix[1][1], 2.0);
  EXPECT_FALSE(v.camera_matrix[1][2].has_value());
  EXPECT_EQ(v.distortion.size(), 2u);
  EXPECT_EQ(v.uncertainty->std->fx, 0.5);
  EXPECT_EQ(v.uncertainty->estimated, (std::vector<std::string>{"fx"}));
  const auto summary = json::parse(R"({"views": 15})").get<CalibrationView>();
  EXPECT_EQ(summary.view_count, 15);
  EXPECT_FALSE(summary.views.has_value());
}

TEST(RepliesTest, ResultDocumentOfAReply) {
  EXPECT_EQ(ResultDocumentOf(json({{"ok", true}, {"result", nullptr}})), json(nullptr));
  EXPECT_EQ(ResultDocumentOf(json({{"ok", true}, {"result", {{"a", 1}}}})), json({{"a", 1}}));
  EXPECT_EQ(ResultDocumentOf(json({{"id", 1}, {"ok", true}, {"a", 1}})), json({{"a", 1}}));
  EXPECT_EQ(ResultDocumentOf(json("x")), json(nullptr));
}

}  // namespace
}  // namespace calibd::protocol
