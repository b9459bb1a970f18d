#include "daemon/config.h"

#include "drivers/replay_source.h"

#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

namespace calibd {
namespace {

namespace fs = std::filesystem;
using ::testing::AllOf;
using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;

// A valid replay config with one part replaced.
std::string ReplayConfig(const std::string& camera = R"({"source": "replay", "path": "frames"})",
                         const std::string& extra = "") {
  return R"({"camera": )" + camera +
         R"(, "control": {"socket": "/run/calibd/t.sock"}, "state_dir": "/var/lib/calibd/t")" +
         extra + "}";
}

std::vector<std::string> Errors(const std::string& text) {
  return ParseConfig(text, "test.json", "").errors;
}

TEST(ConfigTest, ShippedManta) {
  const ConfigLoadResult r = LoadConfig(CALIBD_SOURCE_DIR "/config/manta_g201.json");
  ASSERT_THAT(r.errors, IsEmpty());
  const Config& c = r.config;
  EXPECT_EQ(c.camera.source, CameraConfig::Source::kAravis);
  EXPECT_EQ(c.camera.aravis.camera, "192.168.1.20");
  EXPECT_EQ(c.camera.aravis.width, 1624);
  EXPECT_EQ(c.camera.aravis.height, 1234);
  EXPECT_EQ(c.camera.aravis.pixel_format, "Mono8");
  EXPECT_EQ(c.camera.aravis.exposure_us, 10000.0);
  EXPECT_EQ(c.camera.aravis.gain_db, 0.0);
  EXPECT_EQ(c.camera.aravis.fps, 30.0);
  EXPECT_EQ(c.camera.aravis.packet_size_bytes, 1500);
  EXPECT_EQ(c.board.cols, 11);
  EXPECT_EQ(c.board.rows, 8);
  EXPECT_EQ(c.board.square_mm, 30.0);
  EXPECT_EQ(c.calibration.method, CalibrationMethod::kHybrid);
  EXPECT_EQ(c.calibration.qpso.num_particles, 50);
  EXPECT_EQ(c.calibration.qpso.max_iterations, 600);
  EXPECT_EQ(c.calibration.qpso.seed, 1u);
  EXPECT_EQ(c.control.socket, "/run/calibd/cam0.sock");
  EXPECT_EQ(c.state_dir, "/var/lib/calibd/cam0");
  EXPECT_EQ(c.log.level, "info");
  EXPECT_THAT(c.camera.aravis.Validate(), IsEmpty());
  EXPECT_THAT(c.calibration.Validate(), IsEmpty());
  EXPECT_EQ(ConfigExitStatus(r.errors), 0);
}

TEST(ConfigTest, ShippedReplayPointsAtTheBundledData) {
  const ConfigLoadResult r = LoadConfig(CALIBD_SOURCE_DIR "/config/replay.json");
  ASSERT_THAT(r.errors, IsEmpty());
  const Config& c = r.config;
  EXPECT_EQ(c.camera.source, CameraConfig::Source::kReplay);
  // Resolved against config/, so it names the bundled recording wherever the daemon runs.
  EXPECT_EQ(fs::path(c.camera.replay.path),
            fs::path(CALIBD_SOURCE_DIR "/replay_data/manta_seed15/stream.json").lexically_normal());
  EXPECT_TRUE(fs::is_regular_file(c.camera.replay.path));
  EXPECT_EQ(c.camera.replay.fps, 30.0);
  EXPECT_TRUE(c.camera.replay.loop);
  EXPECT_EQ(c.camera.replay.pacing, ReplaySourceOptions::Pacing::kFixedRate);
  EXPECT_THAT(c.camera.replay.Validate(), IsEmpty());
}

TEST(ConfigTest, ShippedReplayOpensAndDeliversTheBundledFrames) {
  const ConfigLoadResult r = LoadConfig(CALIBD_SOURCE_DIR "/config/replay.json");
  ASSERT_THAT(r.errors, IsEmpty());
  ReplaySource source(r.config.camera.replay);
  const Status opened = source.Open();
  ASSERT_TRUE(opened.ok()) << opened.error;
  // replay_data/manta_seed15/stream.json: the 15 views, each held for 8 frames.
  EXPECT_EQ(source.Files().size(), 15u * 8u);
  ASSERT_TRUE(source.Start().ok());
  Frame frame;
  ASSERT_EQ(source.WaitForFrame(std::chrono::milliseconds(2000), &frame), WaitStatus::kFrame);
  EXPECT_EQ(frame.image.cols, 1624);
  EXPECT_EQ(frame.image.rows, 1234);
  source.Stop();
}

TEST(ConfigTest, DefaultsWhenOptionalSectionsAreAbsent) {
  const ConfigLoadResult r = ParseConfig(ReplayConfig(), "t.json", "");
  ASSERT_THAT(r.errors, IsEmpty());
  const BoardSpec board;
  const CalibrationOptions calibration;
  EXPECT_EQ(r.config.board.cols, board.cols);
  EXPECT_EQ(r.config.calibration.qpso.max_iterations, calibration.qpso.max_iterations);
  EXPECT_EQ(r.config.camera.replay.pacing, ReplaySourceOptions::Pacing::kFixedRate);
  EXPECT_EQ(r.config.camera.replay.path, "frames");  // no base folder: as written
  EXPECT_TRUE(r.config.capture.is_object());
  EXPECT_TRUE(r.config.control.allow_uids.empty());
  EXPECT_EQ(r.config.log.level, "info");
}

TEST(ConfigTest, RelativePathsResolveAgainstTheConfigFolder) {
  const ConfigLoadResult r = ParseConfig(
      R"({"camera": {"source": "replay", "path": "../data/x"},
          "control": {"socket": "run/c.sock"}, "state_dir": "state"})",
      "t.json", "/etc/calibd");
  ASSERT_THAT(r.errors, IsEmpty());
  EXPECT_EQ(r.config.camera.replay.path, "/etc/data/x");
  EXPECT_EQ(r.config.control.socket, "/etc/calibd/run/c.sock");
  EXPECT_EQ(r.config.state_dir, "/etc/calibd/state");
}

TEST(ConfigTest, VerifySection) {
  const ConfigLoadResult ok =
      ParseConfig(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                               R"(, "verify": {"every_s": 600, "views": 6})"),
                  "t.json", "");
  ASSERT_THAT(ok.errors, IsEmpty());
  EXPECT_EQ(ok.config.verify.every_s, 600.0);
  EXPECT_EQ(ok.config.verify.views, 6);
  EXPECT_EQ(ConfigToJson(ok.config)["verify"]["views"], 6);
  const ConfigLoadResult defaults = ParseConfig(ReplayConfig(), "t.json", "");
  EXPECT_EQ(defaults.config.verify.every_s, 0.0) << "no periodic verification by default";
  EXPECT_EQ(defaults.config.verify.views, 5);
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                                  R"(, "verify": {"every_s": -1, "views": 0, "often": true})")),
              ElementsAre(HasSubstr("verify.often: unknown key"),
                          "verify.every_s = -1: must be in [0.1, 10000000] s, or 0 (no periodic "
                          "verification)",
                          HasSubstr("verify.views = 0: must be in [1, 50]")));
}

TEST(ConfigTest, StateSectionBoundsTheRetention) {
  const ConfigLoadResult ok = ParseConfig(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                                                       R"(, "state": {"history_keep": 7})"),
                                          "t.json", "");
  ASSERT_THAT(ok.errors, IsEmpty());
  EXPECT_EQ(ok.config.state.history_keep, 7);
  EXPECT_EQ(ConfigToJson(ok.config)["state"]["history_keep"], 7);
  EXPECT_EQ(ParseConfig(ReplayConfig(), "t.json", "").config.state.history_keep, 100);
  for (const char* bad : {"0", "10001", "-3"}) {
    EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                                    std::string(R"(, "state": {"history_keep": )") + bad + "}")),
                ElementsAre("state.history_keep = " + std::string(bad) +
                            ": must be in [1, 10000] (calibrations kept in history)"));
  }
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                                  R"(, "state": {"history_keep": 2.5, "keep": 1})")),
              ElementsAre(HasSubstr("state.keep: unknown key"),
                          HasSubstr("state.history_keep: expected an integer")));
}

TEST(ConfigTest, AllowLists) {
  const ConfigLoadResult r = ParseConfig(
      R"({"camera": {"source": "replay", "path": "p"}, "state_dir": "/s",
          "control": {"socket": "/s.sock", "allow_uids": [0, 1000, 4294967294],
                      "allow_gids": [27]}})",
      "t.json", "");
  ASSERT_THAT(r.errors, IsEmpty());
  EXPECT_THAT(r.config.control.allow_uids, ElementsAre(0u, 1000u, 4294967294u));
  EXPECT_THAT(r.config.control.allow_gids, ElementsAre(27u));
}

// Issue #12 item 4: the connection limits are configurable, bounded, and default to what the
// server's own defaults are.
TEST(ConfigTest, ControlConnectionLimits) {
  const ConfigLoadResult defaults = ParseConfig(ReplayConfig(), "t.json", "");
  ASSERT_THAT(defaults.errors, IsEmpty());
  EXPECT_EQ(defaults.config.control.max_clients, 128);
  EXPECT_EQ(defaults.config.control.max_clients_per_uid, 32);
  EXPECT_EQ(defaults.config.control.reserved_privileged, 8);
  EXPECT_EQ(defaults.config.control.idle_timeout_s, 60.0);
  const ConfigLoadResult r = ParseConfig(
      R"({"camera": {"source": "replay", "path": "p"}, "state_dir": "/s",
          "control": {"socket": "/s.sock", "max_clients": 10, "max_clients_per_uid": 3,
                      "reserved_privileged": 9, "idle_timeout_s": 0.5}})",
      "t.json", "");
  ASSERT_THAT(r.errors, IsEmpty());
  EXPECT_EQ(r.config.control.max_clients, 10);
  EXPECT_EQ(r.config.control.max_clients_per_uid, 3);
  EXPECT_EQ(r.config.control.reserved_privileged, 9);
  EXPECT_EQ(r.config.control.idle_timeout_s, 0.5);
  const nlohmann::json written = ConfigToJson(r.config)["control"];
  EXPECT_EQ(written["max_clients"], 10);
  EXPECT_EQ(written["max_clients_per_uid"], 3);
  EXPECT_EQ(written["reserved_privileged"], 9);
  EXPECT_EQ(written["idle_timeout_s"], 0.5);
  EXPECT_THAT(Errors(R"({"camera": {"source": "replay", "path": "p"}, "state_dir": "/s",
                         "control": {"socket": "/c", "max_clients": 0, "max_clients_per_uid": 5000,
                                     "reserved_privileged": 1, "idle_timeout_s": -1}})"),
              ElementsAre("control.max_clients = 0: must be in [1, 4096]",
                          "control.max_clients_per_uid = 5000: must be in [1, 4096]",
                          "control.idle_timeout_s = -1: must be in [0, 86400] (0 = never)"));
  EXPECT_THAT(Errors(R"({"camera": {"source": "replay", "path": "p"}, "state_dir": "/s",
                         "control": {"socket": "/c", "max_clients": 4, "reserved_privileged": 4,
                                     "idle_timeout_s": 1e6}})"),
              ElementsAre("control.reserved_privileged = 4: must be in [0, control.max_clients - "
                          "1 = 3]: at least one connection must stay open to unprivileged peers",
                          "control.idle_timeout_s = 1000000.0: must be in [0, 86400] (0 = never)"));
  EXPECT_THAT(Errors(R"({"camera": {"source": "replay", "path": "p"}, "state_dir": "/s",
                         "control": {"socket": "/c", "reserved_privileged": -1,
                                     "max_clients": "many"}})"),
              ElementsAre("control.max_clients: expected an integer, got string",
                          "control.reserved_privileged = -1: must be in [0, 4095]"));
  // The default reserve (8) does not fit a smaller max_clients: said so, not clamped.
  EXPECT_THAT(Errors(R"({"camera": {"source": "replay", "path": "p"}, "state_dir": "/s",
                         "control": {"socket": "/c", "max_clients": 4}})"),
              ElementsAre(HasSubstr("control.max_clients = 4: the default")));
}

TEST(ConfigTest, OutOfRangeNamesKeyValueAndRule) {
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p", "fps": -3})")),
              ElementsAre("camera.fps = -3: must be in [0.01, 10000] Hz"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "aravis", "id": "cam", "fps": -3})")),
              ElementsAre("camera.fps = -3: must be in [0.01, 10000] Hz"));
  // Through BoardSpec::Validate(), with the value as written in the file.
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p"})",
                                  R"(, "board": {"cols": 2, "square_mm": 0})")),
              ElementsAre("board.cols = 2: must be >= 3", "board.square_mm = 0: must be > 0"));
  // Through AravisSourceOptions::Validate(), whose fields carry no prefix of their own.
  EXPECT_THAT(
      Errors(ReplayConfig(
          R"({"source": "aravis", "id": "cam", "queue_depth": 0, "packet_size_bytes": 100})")),
      ElementsAre("camera.packet_size_bytes = 100: must be 0 (auto) or 576..16384",
                  "camera.queue_depth = 0: must be >= 1"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "aravis", "id": ""})")),
              ElementsAre("camera.id = \"\": must name a camera (IPv4 address, serial number or "
                          "device id)"));
  // Through CalibrationOptions::Validate() and LmOptions::Validate().
  EXPECT_THAT(
      Errors(ReplayConfig(R"({"source": "replay", "path": "p"})",
                          R"(, "calibration": {"particles": 0, "lm": {"max_iterations": 0}})")),
      ElementsAre("calibration.particles = 0: must be in [1, 100000]",
                  "calibration.lm.max_iterations = 0: must be > 0"));
  EXPECT_THAT(
      Errors(ReplayConfig(R"({"source": "replay", "path": "p"})",
                          R"(, "calibration": {"lm": {"rational_regularization_px": -1}})")),
      ElementsAre("calibration.lm.rational_regularization_px = -1: must be finite "
                  "and >= 0"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p"})",
                                  R"(, "calibration": {"seed": -1})")),
              ElementsAre("calibration.seed = -1: must be >= 0"));
  EXPECT_THAT(
      Errors(ReplayConfig(R"({"source": "replay", "path": "p"})", R"(, "log": {"level": "loud"})")),
      ElementsAre("log.level = \"loud\": must be one of trace, debug, info, warn, error, "
                  "critical, off"));
  EXPECT_THAT(
      Errors(ReplayConfig(R"({"source": "aravis", "id": "c", "pixel_format": "RGB8"})")),
      ElementsAre(HasSubstr("camera.pixel_format = \"RGB8\": unknown; allowed: Mono8, Mono12")));
}

// Every rate and duration is bounded on both sides, to what the code can represent (a 1 / fps
// interval or a std::chrono duration in int64 nanoseconds) and what makes sense for a camera;
// the value just inside each bound is accepted, the one just outside is refused, naming the
// key, the value as written and the rule.
TEST(ConfigTest, RatesAndDurationsAreBoundedOnBothSides) {
  struct Case {
    std::string camera;   // the camera object's source and required key, without braces
    std::string section;  // "camera", "verify" or "capture"
    std::string key;
    std::vector<std::string> accepted, refused;
    std::string rule;
  };
  const std::string replay = R"("source": "replay", "path": "p")";
  const std::string aravis = R"("source": "aravis", "id": "cam")";
  const std::vector<Case> cases = {
      // 1e-10 Hz is the issue's: 1e9 / fps overflows int64 nanoseconds in the replay pacing.
      {replay,
       "camera",
       "fps",
       {"0.01", "10000"},
       {"1e-10", "0.0099", "10000.5", "1e+300"},
       "must be in [0.01, 10000] Hz"},
      {aravis,
       "camera",
       "fps",
       {"0.01", "10000"},
       {"1e-10", "0.0099", "10001"},
       "must be in [0.01, 10000] Hz"},
      {aravis,
       "camera",
       "exposure_us",
       {"1e-3", "100000000"},
       {"0", "-1", "100000001"},
       "must be in (0, 100000000] us"},
      {aravis,
       "camera",
       "frame_timeout_s",
       {"0.01", "3600"},
       {"0.009", "0", "3601", "1e+30"},
       "must be in [0.01, 3600] s"},
      {aravis,
       "camera",
       "reconnect_initial_backoff_s",
       {"0.001", "1"},
       {"0.0009", "3601"},
       "must be in [0.001, 3600] s"},
      {aravis,
       "camera",
       "reconnect_max_backoff_s",
       {"4", "3600"},
       {"3600.5", "1e+20"},
       "must be in [0.001, 3600] s"},
      {replay,
       "verify",
       "every_s",
       {"0", "0.1", "10000000"},
       {"1e-09", "0.09", "10000001", "-1"},
       "must be in [0.1, 10000000] s, or 0 (no periodic verification)"},
      {replay,
       "capture",
       "nominal_fps",
       {"0.01", "10000"},
       {"1e-10", "20000"},
       "must be in [0.01, 10000] Hz"},
      {replay, "capture", "still_window_s", {"0", "60"}, {"61", "1e+300"}, "must be in [0, 60] s"},
      {replay, "capture", "max_gap_s", {"0.001", "60"}, {"60.5", "1e+300"}, "must be in (0, 60] s"},
  };
  for (const Case& c : cases) {
    auto config = [&](const std::string& value) {
      const std::string entry = "\"" + c.key + "\": " + value;
      if (c.section == "camera") return ReplayConfig("{" + c.camera + ", " + entry + "}");
      return ReplayConfig("{" + c.camera + "}", ", \"" + c.section + "\": {" + entry + "}");
    };
    for (const auto& v : c.accepted) {
      EXPECT_THAT(Errors(config(v)), IsEmpty()) << c.section << "." << c.key << " = " << v;
    }
    for (const auto& v : c.refused) {
      EXPECT_THAT(Errors(config(v)),
                  ElementsAre(c.section + "." + c.key + " = " + v + ": " + c.rule))
          << c.section << "." << c.key << " = " << v;
    }
  }
}

TEST(ConfigTest, UnknownKeysListTheAllowedOnes) {
  EXPECT_THAT(
      Errors(ReplayConfig(R"({"source": "aravis", "id": "c", "exposure": 100})")),
      ElementsAre("camera.exposure: unknown key (allowed: source, id, width, height, offset_x, "
                  "offset_y, pixel_format, exposure_us, gain_db, fps, trigger, bayer_output, "
                  "packet_size_bytes, num_buffers, queue_depth, socket_buffer_bytes, "
                  "use_packet_socket, request_resend, frame_timeout_s, "
                  "reconnect_initial_backoff_s, reconnect_max_backoff_s)"));
  // The allowed keys depend on the source: "id" is the Aravis camera's.
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p", "id": "x"})")),
              ElementsAre("camera.id: unknown key (allowed: source, path, fps, loop, pacing, "
                          "bayer_output)"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p"})", R"(, "stat_dir": 1)")),
              ElementsAre("stat_dir: unknown key (allowed: camera, board, capture, calibration, "
                          "control, state_dir, state, log, verify, http, mqtt)"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p"})",
                                  R"(, "calibration": {"paper_box": {"skew": 1}})")),
              ElementsAre("calibration.paper_box.skew: unknown key (allowed: focal_fraction, "
                          "skew_px, principal_px, radial, tangential)"));
}

TEST(ConfigTest, WrongTypes) {
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p"})",
                                  R"(, "board": {"cols": "11", "rows": 8.5, "square_mm": true})")),
              ElementsAre("board.cols: expected an integer, got string",
                          "board.rows: expected an integer, got number 8.5",
                          "board.square_mm: expected a number, got boolean"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p", "loop": "yes"})")),
              ElementsAre("camera.loop: expected a boolean, got string"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p"})", R"(, "capture": [])")),
              ElementsAre("capture: expected an object, got array"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p"})",
                                  R"(, "board": {"cols": 99999999999})")),
              ElementsAre("board.cols: expected an integer in the 32-bit range, got number"));
  EXPECT_THAT(Errors(R"({"camera": {"source": "replay", "path": "p"}, "state_dir": "/s",
                         "control": {"socket": "/c", "allow_uids": [1, "root", -1, 4294967295]}})"),
              ElementsAre("control.allow_uids[1]: expected an integer, got string",
                          "control.allow_uids[2] = -1: must be in [0, 4294967294]",
                          "control.allow_uids[3] = 4294967295: must be in [0, 4294967294]"));
  EXPECT_THAT(Errors("[1, 2]"), ElementsAre("test.json: expected a JSON object at the top level, "
                                            "got array"));
}

TEST(ConfigTest, MissingRequiredKeys) {
  EXPECT_THAT(Errors("{}"),
              ElementsAre("camera: required key missing", "control: required key missing",
                          "state_dir: required key missing"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"path": "p"})")),
              ElementsAre("camera.source: required key missing"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "gige"})")),
              ElementsAre("camera.source = \"gige\": must be one of aravis, replay"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "aravis"})")),
              ElementsAre("camera.id: required key missing"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay"})")),
              ElementsAre("camera.path: required key missing"));
}

TEST(ConfigTest, EveryProblemReportedAtOnce) {
  const auto errors = Errors(R"({"camera": {"source": "replay", "path": "p", "fps": 0,
                                            "colour": 1},
                                 "board": {"cols": "x", "rows": 1},
                                 "calibration": {"method": "newton", "iterations": 0},
                                 "control": {"socket": ""}, "log": {"level": 3}})");
  EXPECT_THAT(
      errors,
      ElementsAre("camera.colour: unknown key (allowed: source, path, fps, loop, "
                  "pacing, bayer_output)",
                  "camera.fps = 0: must be in [0.01, 10000] Hz",
                  "board.cols: expected an integer, got string", "board.rows = 1: must be >= 3",
                  "calibration.method = \"newton\": must be one of paper, qpso, "
                  "lm, hybrid",
                  "calibration.iterations = 0: must be in [1, 100000]",
                  "control.socket = \"\": must name a socket path",
                  "state_dir: required key missing", "log.level: expected a string, got number"));
  EXPECT_EQ(ConfigExitStatus(errors), 78);
}

TEST(ConfigTest, DuplicateKeysAreRefused) {
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p", "fps": 10, "fps": 20})")),
              ElementsAre("camera.fps: duplicate key (each key may appear once)"));
}

TEST(ConfigTest, SocketPathLongerThanSunPath) {
  const std::string socket(120, 'a');
  EXPECT_THAT(Errors(R"({"camera": {"source": "replay", "path": "p"}, "state_dir": "/s",
                         "control": {"socket": "/)" +
                     socket + R"("}})"),
              ElementsAre(HasSubstr("121 bytes (resolved), must be at most 107")));
}

TEST(ConfigTest, InvalidJsonNamesLineAndColumn) {
  EXPECT_THAT(Errors("{\n  \"camera\": {\n    \"source\": \"replay\",,\n"),
              ElementsAre(HasSubstr("test.json:3:24: invalid JSON: syntax error")));
  EXPECT_THAT(Errors(""), ElementsAre(HasSubstr("test.json:1:1: invalid JSON:")));
}

TEST(ConfigTest, NumberBeyondADoubleIsInvalidJson) {
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "p", "fps": 1e400})")),
              ElementsAre("test.json: invalid JSON: number overflow parsing '1e400'"));
}

TEST(ConfigTest, UnreadableFile) {
  const ConfigLoadResult r = LoadConfig("/nonexistent/calibd.json");
  EXPECT_THAT(r.errors, ElementsAre("/nonexistent/calibd.json: cannot read the configuration: "
                                    "No such file or directory"));
  EXPECT_EQ(ConfigExitStatus(r.errors), kExitConfigError);
}

// The daemon reads its configuration on its main thread, at start and on SIGHUP: a FIFO
// must be refused rather than waited on, and a huge file refused unread.
TEST(ConfigTest, OnlyARegularFileOfSaneSizeIsRead) {
  const fs::path dir = fs::temp_directory_path() / ("calibd_config_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const std::string fifo = (dir / "fifo.json").string();
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  EXPECT_THAT(LoadConfig(fifo).errors,
              ElementsAre(fifo + ": cannot read the configuration: not a regular file"));
  EXPECT_THAT(LoadConfig(dir.string()).errors,
              ElementsAre(dir.string() + ": cannot read the configuration: not a regular file"));
  const std::string big = (dir / "big.json").string();
  std::ofstream(big) << std::string(kMaxConfigBytes + 1, ' ');
  EXPECT_THAT(LoadConfig(big).errors,
              ElementsAre(big + ": cannot read the configuration: 1048577 bytes, at most "
                                "1048576 allowed"));
  fs::remove_all(dir);
}

TEST(ConfigTest, ToJsonParsesBackToTheSameConfig) {
  for (const char* file : {"manta_g201.json", "replay.json", "replay_charuco.json"}) {
    const ConfigLoadResult a = LoadConfig(std::string(CALIBD_SOURCE_DIR "/config/") + file);
    ASSERT_THAT(a.errors, IsEmpty());
    const nlohmann::json j = ConfigToJson(a.config);
    const ConfigLoadResult b = ParseConfig(j.dump(), "round-trip", "");
    ASSERT_THAT(b.errors, IsEmpty()) << file;
    EXPECT_EQ(ConfigToJson(b.config), j) << file;
  }
}

// The ChArUco target of issue 16 (`board.type`): every key, each refusal naming its key,
// the value and the rule; the chessboard stays the default.
std::vector<std::string> BoardErrors(const std::string& board) {
  return Errors(ReplayConfig(R"({"source": "replay", "path": "p"})", ", \"board\": " + board));
}
constexpr const char* kCharuco12x9 =
    R"("type": "charuco", "squares_x": 12, "squares_y": 9, "square_mm": 30, "marker_mm": 22)";

TEST(ConfigTest, ShippedReplayCharucoPointsAtTheBundledChArUcoRecording) {
  const ConfigLoadResult r = LoadConfig(CALIBD_SOURCE_DIR "/config/replay_charuco.json");
  ASSERT_THAT(r.errors, IsEmpty());
  const Config& c = r.config;
  ASSERT_TRUE(c.charuco.has_value());
  EXPECT_STREQ(BoardTypeName(c), "charuco");
  EXPECT_EQ(c.charuco->squares_x, 12);
  EXPECT_EQ(c.charuco->squares_y, 9);
  EXPECT_EQ(c.charuco->square_mm, 30.0);
  EXPECT_EQ(c.charuco->marker_mm, 22.0);
  EXPECT_EQ(c.charuco->dictionary, "DICT_5X5_1000");
  EXPECT_EQ(c.charuco->layout, "opencv_4.6");
  EXPECT_TRUE(fs::is_directory(c.camera.replay.path)) << c.camera.replay.path;
  EXPECT_TRUE(fs::exists(c.camera.replay.path + "/frame000000.png"));
}

TEST(ConfigTest, CharucoBoardIsReadWithItsChessboardGrid) {
  const ConfigLoadResult r =
      ParseConfig(ReplayConfig(R"({"source": "replay", "path": "p"})",
                               std::string(R"(, "board": {)") + kCharuco12x9 +
                                   R"(, "dictionary": "DICT_4X4_100", "layout": "legacy"})"),
                  "t.json", "");
  ASSERT_THAT(r.errors, IsEmpty());
  ASSERT_TRUE(r.config.charuco.has_value());
  EXPECT_EQ(r.config.charuco->dictionary, "DICT_4X4_100");
  EXPECT_EQ(r.config.charuco->layout, "legacy");  // an odd squares_y: the same board
  // The corners' grid, which the scheduler's coverage and the calibration use.
  EXPECT_EQ(r.config.board.cols, 11);
  EXPECT_EQ(r.config.board.rows, 8);
  EXPECT_EQ(r.config.board.square_mm, 30.0);
  // The form it is written in, and read back the same.
  const nlohmann::json j = ConfigToJson(r.config);
  EXPECT_EQ(j["board"]["type"], "charuco");
  EXPECT_EQ(j["board"]["squares_x"], 12);
  EXPECT_EQ(j["board"]["marker_mm"], 22.0);
  EXPECT_EQ(j["board"]["layout"], "legacy");
  const ConfigLoadResult back = ParseConfig(j.dump(), "round-trip", "");
  ASSERT_THAT(back.errors, IsEmpty());
  EXPECT_EQ(ConfigToJson(back.config), j);
}

TEST(ConfigTest, ChessboardStaysTheDefaultAndMayBeNamed) {
  const ConfigLoadResult absent = ParseConfig(ReplayConfig(), "t.json", "");
  ASSERT_THAT(absent.errors, IsEmpty());
  EXPECT_FALSE(absent.config.charuco.has_value());
  EXPECT_STREQ(BoardTypeName(absent.config), "chessboard");
  const ConfigLoadResult named =
      ParseConfig(ReplayConfig(R"({"source": "replay", "path": "p"})",
                               R"(, "board": {"type": "chessboard", "cols": 9, "rows": 6})"),
                  "t.json", "");
  ASSERT_THAT(named.errors, IsEmpty());
  EXPECT_FALSE(named.config.charuco.has_value());
  EXPECT_EQ(named.config.board.cols, 9);
  EXPECT_EQ(named.config.board.rows, 6);
  // Written as before (no type): a chessboard config's JSON does not change.
  EXPECT_FALSE(ConfigToJson(named.config)["board"].contains("type"));
  // A chessboard takes no ChArUco key, and the reverse.
  EXPECT_THAT(BoardErrors(R"({"type": "chessboard", "squares_x": 12})"),
              ElementsAre("board.squares_x: unknown key (allowed: type, cols, rows, square_mm)"));
  EXPECT_THAT(BoardErrors(std::string("{") + kCharuco12x9 +
                          R"(, "dictionary": "DICT_5X5_1000", "cols": 11})"),
              ElementsAre("board.cols: unknown key (allowed: type, squares_x, squares_y, "
                          "square_mm, marker_mm, dictionary, layout)"));
}

TEST(ConfigTest, CharucoBoardRefusalsNameTheKeyTheValueAndTheRule) {
  EXPECT_THAT(BoardErrors(R"({"type": "aruco", "squares_x": 12})"),
              ElementsAre("board.type = \"aruco\": must be one of chessboard, charuco"));
  EXPECT_THAT(BoardErrors(R"({"type": 3})"),
              ElementsAre("board.type: expected a string, got number"));
  // Every key but layout is required: nothing about a printed board is assumed.
  EXPECT_THAT(
      BoardErrors(R"({"type": "charuco", "squares_x": 12, "squares_y": 9})"),
      ElementsAre("board.square_mm: required key missing", "board.marker_mm: required key missing",
                  "board.dictionary: required key missing"));
  // An unknown dictionary: named (escaped), with the ones OpenCV 4.6 has.
  EXPECT_THAT(BoardErrors(std::string("{") + kCharuco12x9 + R"(, "dictionary": "DICT_5X5_9\n"})"),
              ElementsAre(AllOf(HasSubstr("board.dictionary = 'DICT_5X5_9\\x0a': not one of "
                                          "OpenCV 4.6's dictionaries; one of DICT_4X4_50, "),
                                HasSubstr("DICT_APRILTAG_36h11"))));
  // A marker must fit inside its square.
  EXPECT_THAT(BoardErrors(R"({"type": "charuco", "squares_x": 12, "squares_y": 9, "square_mm": 30,
                              "marker_mm": 30, "dictionary": "DICT_5X5_1000"})"),
              ElementsAre("board.marker_mm = 30: must be < board.square_mm = 30 (a marker sits "
                          "inside a white square)"));
  // Too few markers in the dictionary for the board.
  EXPECT_THAT(BoardErrors(std::string("{") + kCharuco12x9 + R"(, "dictionary": "DICT_4X4_50"})"),
              ElementsAre(HasSubstr("board.dictionary = DICT_4X4_50 has 50 markers: a 12x9 board "
                                    "needs 54")));
  // A layout OpenCV 4.6 cannot read: the legacy layout of an even number of rows.
  EXPECT_THAT(BoardErrors(R"({"type": "charuco", "squares_x": 12, "squares_y": 8, "square_mm": 30,
                              "marker_mm": 22, "dictionary": "DICT_5X5_1000", "layout": "legacy"})"),
              ElementsAre(HasSubstr("board.layout = legacy with board.squares_y = 8 (even): "
                                    "OpenCV 4.6 does not read")));
  EXPECT_THAT(BoardErrors(std::string("{") + kCharuco12x9 +
                          R"(, "dictionary": "DICT_5X5_1000", "layout": "calib.io"})"),
              ElementsAre("board.layout = 'calib.io': must be \"opencv_4.6\" or \"legacy\""));
  EXPECT_THAT(BoardErrors(R"({"type": "charuco", "squares_x": 2, "squares_y": 101, "square_mm": -1,
                              "marker_mm": 22, "dictionary": "DICT_5X5_1000"})"),
              ElementsAre("board.squares_x = 2: must be in [3, 100]",
                          "board.squares_y = 101: must be in [3, 100]",
                          "board.square_mm = -1: must be > 0"));
  // Wrong types, each once (no range complaint about the default it left in place).
  EXPECT_THAT(BoardErrors(R"({"type": "charuco", "squares_x": 12.5, "squares_y": "9",
                              "square_mm": 30, "marker_mm": 22, "dictionary": 5})"),
              ElementsAre("board.squares_x: expected an integer, got number 12.5",
                          "board.squares_y: expected an integer, got string",
                          "board.dictionary: expected a string, got number"));
  EXPECT_THAT(BoardErrors(R"("charuco")"), ElementsAre("board: expected an object, got string"));
  // Refused with the rest of the file, exit 78.
  EXPECT_EQ(ConfigExitStatus(BoardErrors(R"({"type": "charuco"})")), kExitConfigError);
}

TEST(ConfigTest, HttpIsOffUnlessListenIsGivenAndEveryKeyIsChecked) {
  ConfigLoadResult r = ParseConfig(ReplayConfig(), "t.json", "");
  ASSERT_THAT(r.errors, IsEmpty());
  EXPECT_TRUE(r.config.http.listen.empty());
  EXPECT_FALSE(ConfigToJson(r.config).contains("http"));

  r = ParseConfig(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                               R"(, "http": {"listen": "[::1]:8090", "max_subscribers": 4})"),
                  "t.json", "");
  ASSERT_THAT(r.errors, IsEmpty());
  EXPECT_EQ(r.config.http.listen, "[::1]:8090");
  EXPECT_EQ(r.config.http.max_subscribers, 4);
  EXPECT_EQ(r.config.http.max_connections, 64);
  const nlohmann::json j = ConfigToJson(r.config);
  EXPECT_EQ(j["http"]["listen"], "[::1]:8090");
  EXPECT_EQ(ConfigToJson(ParseConfig(j.dump(), "round-trip", "").config), j);

  EXPECT_THAT(
      Errors(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                          R"(, "http": {"listen": "localhost:80", "max_connections": 0,
                                        "max_connections_per_address": 100,
                                        "max_subscribers": 1000, "connection_timeout_s": 0,
                                        "port": 1})")),
      ElementsAre("http.port: unknown key (allowed: listen, max_connections, "
                  "max_connections_per_address, max_subscribers, connection_timeout_s)",
                  "http.listen = 'localhost:80': 'localhost' is not an IPv4 address (names are "
                  "not resolved)",
                  "http.max_connections = 0: must be in [1, 1024]",
                  "http.max_connections_per_address = 100: must be in [1, "
                  "http.max_connections = 64]",
                  "http.max_subscribers = 1000: must be in [1, 256]",
                  "http.connection_timeout_s = 0: must be in [1, 3600]"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                                  R"(, "http": {"max_subscribers": 2})")),
              ElementsAre("http.listen: required key missing"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                                  R"(, "http": {"listen": "127.0.0.1:99999"})")),
              ElementsAre("http.listen = '127.0.0.1:99999': port '99999' must be in [0, 65535]"));
}

TEST(ConfigTest, MqttIsOffUnlessHostIsGivenAndNamesTheInstance) {
  ConfigLoadResult r = ParseConfig(ReplayConfig(), "/etc/calibd/cam0.json", "");
  ASSERT_THAT(r.errors, IsEmpty());
  EXPECT_TRUE(r.config.mqtt.host.empty());
  EXPECT_FALSE(ConfigToJson(r.config).contains("mqtt"));
  EXPECT_EQ(r.config.instance, "cam0");

  r = ParseConfig(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                               R"(, "mqtt": {"host": "broker.plant", "qos": 0,
                                             "username": "line3", "password_file": "pw",
                                             "tls": {"ca_file": "ca.pem"}})"),
                  "/etc/calibd/cam#1.json", "/etc/calibd");
  ASSERT_THAT(r.errors, IsEmpty());
  const MqttConfig& m = r.config.mqtt;
  EXPECT_EQ(m.host, "broker.plant");
  EXPECT_EQ(m.port, 1883);
  EXPECT_EQ(m.qos, 0);
  EXPECT_EQ(m.keepalive_s, 30);
  EXPECT_FALSE(m.commands);
  // The defaults name the instance, with MQTT's wildcards made harmless.
  EXPECT_EQ(r.config.instance, "cam_1");
  EXPECT_EQ(m.client_id, "calibd-cam_1");
  EXPECT_EQ(m.topic_prefix, "calibd/cam_1");
  EXPECT_EQ(m.password_file, "/etc/calibd/pw");
  EXPECT_EQ(m.tls.ca_file, "/etc/calibd/ca.pem");
  const nlohmann::json j = ConfigToJson(r.config);
  EXPECT_EQ(j["mqtt"]["host"], "broker.plant");
  EXPECT_EQ(j["mqtt"]["tls"]["ca_file"], "/etc/calibd/ca.pem");
  EXPECT_EQ(ConfigToJson(ParseConfig(j.dump(), "/etc/calibd/cam#1.json", "").config), j);

  EXPECT_THAT(
      Errors(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                          R"(, "mqtt": {"host": "tcp://b:1883", "port": 70000, "qos": 3,
                                        "keepalive_s": 1, "status_every_s": 0,
                                        "topic_prefix": "plant/+/cam", "client_id": "",
                                        "retain": true, "tls": {"cert_file": "c.pem"},
                                        "username": "u"})")),
      ElementsAre("mqtt.retain: unknown key (allowed: host, port, client_id, topic_prefix, "
                  "username, password_file, tls, keepalive_s, qos, status_every_s, commands)",
                  "mqtt.host = \"tcp://b:1883\": must be a host name or an IPv4 address, without "
                  "a scheme or port",
                  "mqtt.port = 70000: must be in [1, 65535]",
                  "mqtt.client_id = \"\": must be 1 to 128 printable characters",
                  "mqtt.topic_prefix = \"plant/+/cam\": must not hold the wildcards '+' or '#'",
                  "mqtt.tls.ca_file: required key missing (TLS needs the broker's certificate "
                  "authority)",
                  "mqtt.tls.key_file: required with mqtt.tls.cert_file (a client certificate "
                  "and its key go together)",
                  "mqtt.keepalive_s = 1: must be in [5, 3600]", "mqtt.qos = 3: must be 0, 1 or 2",
                  "mqtt.status_every_s = 0: must be in [1, 3600]",
                  "mqtt.password_file: required with mqtt.username"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                                  R"(, "mqtt": {"port": 1883})")),
              ElementsAre("mqtt.host: required key missing"));
  EXPECT_THAT(Errors(ReplayConfig(R"({"source": "replay", "path": "frames"})",
                                  R"(, "mqtt": {"host": "b", "tls": {"ca_file": "a", "x": 1}})")),
              ElementsAre("mqtt.tls.x: unknown key (allowed: ca_file, cert_file, key_file)"));
  EXPECT_EQ(MqttTopicPrefixProblem("calibd/cam0"), "");
  EXPECT_NE(MqttTopicPrefixProblem("/calibd"), "");
  EXPECT_NE(MqttTopicPrefixProblem("calibd/"), "");
  EXPECT_NE(MqttTopicPrefixProblem("a//b"), "");
  EXPECT_NE(MqttTopicPrefixProblem("$SYS/x"), "");
  EXPECT_NE(MqttTopicPrefixProblem("a#"), "");
  EXPECT_NE(MqttTopicPrefixProblem(std::string("a\nb")), "");
}

TEST(ConfigTest, CalibrationOutliersAndGate) {
  const std::string camera = R"({"source": "replay", "path": "p"})";
  const ConfigLoadResult r =
      ParseConfig(ReplayConfig(camera, R"(, "calibration": {"outliers": {"enabled": false,
          "corner_k_sigma": 4, "max_rounds": 5, "reject_views": false},
          "gate": {"min_views": 12, "min_coverage": 0.7, "max_held_out_rms_px": 0.5,
                   "max_outlier_corner_fraction": 0.05}})"),
                  "test.json", "");
  ASSERT_THAT(r.errors, IsEmpty());
  const CalibrationOptions& c = r.config.calibration;
  EXPECT_FALSE(c.outliers.enabled);
  EXPECT_EQ(c.outliers.corner_k_sigma, 4.0);
  EXPECT_EQ(c.outliers.max_rounds, 5);
  EXPECT_FALSE(c.outliers.reject_views);
  EXPECT_TRUE(c.outliers.reject_corners);  // default kept
  EXPECT_EQ(c.gate.min_views, 12);
  EXPECT_EQ(c.gate.min_coverage, 0.7);
  EXPECT_EQ(c.gate.max_held_out_rms_px, 0.5);
  EXPECT_EQ(c.gate.max_outlier_corner_fraction, 0.05);
  EXPECT_EQ(c.gate.max_held_out_over_training, QualityGateOptions{}.max_held_out_over_training);
  // Written back and read again.
  const nlohmann::json j = ConfigToJson(r.config);
  EXPECT_EQ(j["calibration"]["outliers"]["corner_k_sigma"], 4.0);
  EXPECT_EQ(j["calibration"]["gate"]["min_views"], 12);
  const ConfigLoadResult b = ParseConfig(j.dump(), "round-trip", "");
  ASSERT_THAT(b.errors, IsEmpty());
  EXPECT_EQ(ConfigToJson(b.config), j);
  // Defaults when absent.
  const ConfigLoadResult d = ParseConfig(ReplayConfig(camera), "test.json", "");
  EXPECT_TRUE(d.config.calibration.outliers.enabled);
  EXPECT_EQ(d.config.calibration.gate.min_views, QualityGateOptions{}.min_views);
}

TEST(ConfigTest, CalibrationOutliersAndGateAreStrict) {
  const std::string camera = R"({"source": "replay", "path": "p"})";
  EXPECT_THAT(Errors(ReplayConfig(camera, R"(, "calibration": {"outliers": {"k": 4}})")),
              ElementsAre("calibration.outliers.k: unknown key (allowed: enabled, reject_corners, "
                          "corner_k_sigma, corner_min_threshold_px, reject_views, view_k_mad, "
                          "view_min_excess_px, view_min_ratio, "
                          "view_max_rejected_corner_fraction, max_rejected_view_fraction, "
                          "max_rounds)"));
  EXPECT_THAT(Errors(ReplayConfig(camera, R"(, "calibration": {"gate": {"min_view": 4}})")),
              ElementsAre("calibration.gate.min_view: unknown key (allowed: min_views, "
                          "min_coverage, coverage_cols, coverage_rows, max_held_out_rms_px, "
                          "max_held_out_over_training, max_corner_projection_std_px, "
                          "max_outlier_corner_fraction, max_rejected_view_fraction)"));
  EXPECT_THAT(Errors(ReplayConfig(camera, R"(, "calibration": {"gate": {"min_views": "ten"},
                                                               "outliers": {"enabled": 1}})")),
              ElementsAre("calibration.outliers.enabled: expected a boolean, got number",
                          "calibration.gate.min_views: expected an integer, got string"));
  EXPECT_THAT(Errors(ReplayConfig(camera, R"(, "calibration": {"gate": []})")),
              ElementsAre("calibration.gate: expected an object, got array"));
  // Range rules, through the options' Validate(), with the value as written.
  EXPECT_THAT(Errors(ReplayConfig(camera, R"(, "calibration": {"outliers": {"corner_k_sigma": 1.5},
                                                               "gate": {"min_coverage": 2,
                                                                        "coverage_rows": 0}})")),
              ElementsAre("calibration.outliers.corner_k_sigma = 1.5: must be in [2, 100]",
                          "calibration.gate.min_coverage = 2: must be in [0, 1]",
                          "calibration.gate.coverage_rows = 0: must be in [1, 64]"));
}

// calibration.model: "auto" by default (the model chosen by evidence), a model's name fits it;
// the paper method fits opencv5 without a model and refuses "auto"; anything else names the
// key and the choices. The written form reads back the same.
TEST(ConfigTest, CalibrationModelIsAutoByDefault) {
  const std::string camera = R"({"source": "replay", "path": "p"})";
  const ConfigLoadResult defaults = ParseConfig(ReplayConfig(camera), "t.json", "");
  ASSERT_THAT(defaults.errors, IsEmpty());
  EXPECT_TRUE(defaults.config.select_model);
  EXPECT_EQ(ConfigToJson(defaults.config)["calibration"]["model"], "auto");

  const ConfigLoadResult rational =
      ParseConfig(ReplayConfig(camera, R"(, "calibration": {"model": "rational"})"), "t.json", "");
  ASSERT_THAT(rational.errors, IsEmpty());
  EXPECT_FALSE(rational.config.select_model);
  EXPECT_EQ(rational.config.calibration.model, LensModel::kRational);
  EXPECT_EQ(ConfigToJson(rational.config)["calibration"]["model"], "rational");

  const ConfigLoadResult automatic =
      ParseConfig(ReplayConfig(camera, R"(, "calibration": {"model": "auto"})"), "t.json", "");
  ASSERT_THAT(automatic.errors, IsEmpty());
  EXPECT_TRUE(automatic.config.select_model);
  const ConfigLoadResult again = ParseConfig(ConfigToJson(automatic.config).dump(), "t.json", "");
  ASSERT_THAT(again.errors, IsEmpty());
  EXPECT_TRUE(again.config.select_model);

  const ConfigLoadResult paper =
      ParseConfig(ReplayConfig(camera, R"(, "calibration": {"method": "paper"})"), "t.json", "");
  ASSERT_THAT(paper.errors, IsEmpty());
  EXPECT_FALSE(paper.config.select_model);
  EXPECT_EQ(paper.config.calibration.model, LensModel::kOpenCv5);

  EXPECT_THAT(
      Errors(ReplayConfig(camera, R"(, "calibration": {"method": "paper", "model": "auto"})")),
      ElementsAre("calibration.model = \"auto\": the paper method fits the seed's opencv5 "
                  "only; choose lm, qpso or hybrid to select a model"));
  EXPECT_THAT(Errors(ReplayConfig(camera, R"(, "calibration": {"model": "pinhole"})")),
              ElementsAre("calibration.model = \"pinhole\": must be one of auto, opencv5, "
                          "rational, thin_prism, fisheye"));
  EXPECT_THAT(Errors(ReplayConfig(camera, R"(, "calibration": {"model": 5})")),
              ElementsAre("calibration.model = 5: must be one of auto, opencv5, rational, "
                          "thin_prism, fisheye"));
}

}  // namespace
}  // namespace calibd
