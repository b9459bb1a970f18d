// CalibrationService::Create on a hostile state directory: every file it reads is input. A
// file of valid JSON but the wrong type (or shape) is set aside with one log line naming the
// file and the field, and the service starts and answers; a damaged active calibration is
// replaced by the newest intact one in history; `get_active` serves the history from the
// index without reading the calibrations. In-process (no socket, no camera: Create does not
// open the source).
#include "daemon/calibration_service.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <spdlog/sinks/ostream_sink.h>
#include <spdlog/spdlog.h>

namespace calibd {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using ::testing::HasSubstr;
using ::testing::Not;

// A calibration document the codec accepts (the fields the daemon reads, nothing more).
json CalibrationDocument(const std::string& id, double rms_px) {
  json j = {{"schema", "calibd.calibration/1"},
            {"usable", true},
            {"method", "lm"},
            {"termination", "converged"},
            {"image_size", {1624, 1234}},
            {"board", {{"cols", 11}, {"rows", 8}, {"square_mm", 30.0}}},
            {"intrinsics", {{"fx", 1200.0}, {"fy", 1201.0}, {"cx", 812.0}, {"cy", 617.0}}},
            {"free_parameters", {"fx", "fy", "cx", "cy"}},
            {"rms_px", rms_px},
            {"verdict", "pass"},
            {"verdict_reasons", json::array()}};
  if (!id.empty()) {
    j["id"] = id;
    j["activated_at"] = "2026-12-13T18:15:00.000Z";
  }
  return j;
}

// A capture session as CaptureScheduler::SessionToJson writes it, with one view.
json SessionDocument() {
  json session = CaptureScheduler(BoardSpec{}, ImageSize{1624, 1234}, CaptureSchedulerOptions{})
                     .SessionToJson();
  json corners = json::array();
  for (int r = 0; r < 8; ++r) {
    for (int c = 0; c < 11; ++c) corners.push_back({400.0 + 40 * c, 300.0 + 40 * r});
  }
  session["views"].push_back({{"frame_id", 7},
                              {"timestamp_s", 1.5},
                              {"image", "session_images/frame7.png"},
                              {"corners_px", corners},
                              {"num_frames_averaged", 1},
                              {"averaged_frame_ids", {7}},
                              {"sharpness_per_px", 0.9},
                              {"motion_px_per_frame", 0.1},
                              {"reason", "first view"}});
  return session;
}

void Write(const std::string& path, const std::string& content) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << content;
}

// history/<id> as an activation leaves it, and optionally `active` naming it.
void MakeCalibrationFolder(const std::string& state, const std::string& id, double rms_px) {
  const std::string folder = state + "/history/" + id;
  fs::create_directories(folder);
  Write(folder + "/calibration.json", CalibrationDocument(id, rms_px).dump(2));
  Write(folder + "/calibration.yaml",
        "%YAML:1.0\n---\nimage_width: 1624\n# calibd calibration id: " + id + "\n");
  Write(folder + "/complete", id + "\n");
}

void PointActiveAt(const std::string& state, const std::string& id) {
  fs::remove(state + "/active");
  fs::create_symlink("history/" + id, state + "/active");
}

std::vector<std::string> NamesStartingWith(const std::string& dir, const std::string& prefix) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) {
    const std::string name = e.path().filename().string();
    if (name.rfind(prefix, 0) == 0) names.push_back(name);
  }
  return names;
}

ControlRequest Request(ControlCommand command) {
  ControlRequest r;
  r.id = 1;
  r.command = command;
  return r;
}

class CalibrationServiceStateTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/calibd_service_state_test_XXXXXX";
    ASSERT_NE(::mkdtemp(tmpl), nullptr) << std::strerror(errno);
    root_ = tmpl;
    state_ = root_ + "/state";
    fs::create_directories(state_ + "/history");
    previous_logger_ = spdlog::default_logger();
    auto sink = std::make_shared<spdlog::sinks::ostream_sink_mt>(log_);
    spdlog::set_default_logger(std::make_shared<spdlog::logger>("test", sink));
  }
  void TearDown() override {
    spdlog::set_default_logger(previous_logger_);
    std::error_code ec;
    fs::remove_all(root_, ec);
  }

  // Create() on the state directory: it must start whatever the files hold.
  std::unique_ptr<CalibrationService> Start() {
    Config config;
    config.state_dir = state_;
    std::string error;
    std::unique_ptr<CalibrationService> service =
        CalibrationService::Create(config, nullptr, nullptr, &error);
    EXPECT_TRUE(service) << error;
    return service;
  }

  // The service answers every read-only request with a reply (never throws).
  void ExpectItAnswers(CalibrationService& service) {
    const json status = service.Status();
    EXPECT_EQ(status["state"], "idle");
    for (ControlCommand c :
         {ControlCommand::kStatus, ControlCommand::kGetResult, ControlCommand::kGetActive}) {
      const json reply = service.HandleRequest(Request(c));
      EXPECT_TRUE(reply.contains("ok")) << reply.dump();
    }
  }

  // The log lines that contain `text`.
  std::vector<std::string> LogLinesWith(const std::string& text) const {
    std::vector<std::string> lines;
    std::istringstream in(log_.str());
    for (std::string line; std::getline(in, line);) {
      if (line.find(text) != std::string::npos) lines.push_back(line);
    }
    return lines;
  }

  std::string root_;
  std::string state_;
  std::ostringstream log_;
  std::shared_ptr<spdlog::logger> previous_logger_;
};

struct WrongFile {
  std::string name;     // under the state dir
  std::string content;  // valid JSON of the wrong type or shape
  std::string field;    // what the log line must name
};

std::vector<WrongFile> WrongFiles() {
  json bad_rms = CalibrationDocument("", 0.2);
  bad_rms["rms_px"] = "bad";
  json bad_views = CalibrationDocument("", 0.2);
  bad_views["views"] = {{{"image", 5}, {"used", true}}};
  json bad_corner = SessionDocument();
  bad_corner["views"][0]["corners_px"][3][1] = "x";
  json huge_count = SessionDocument();
  huge_count["frames_seen"] = 1e300;
  json bad_options = SessionDocument();
  bad_options["options"]["min_views"] = "ten";
  return {
      {"candidate.json", R"({"rms_px":"bad"})", "schema: missing"},
      {"candidate.json", bad_rms.dump(), "rms_px: expected a number, got \"bad\""},
      {"candidate.json", "[1,2,3]", "document: expected a JSON object"},
      {"candidate.json", bad_views.dump(), "views[0].image: expected a string, got 5"},
      {"session.json", "[1,2,3]", "expected a JSON object, got an array of 3"},
      {"session.json", R"({"schema":"calibd.capture_session/1","board":5})",
       "board: expected an object, got 5"},
      {"session.json", bad_corner.dump(), "views[0].corners_px[3][1]: expected a number"},
      {"session.json", huge_count.dump(), "frames_seen: expected an integer"},
      {"session.json", bad_options.dump(), "options.min_views: expected an integer"},
      {"verification_trend.json", R"({"verifications":[5]})", "schema"},
      {"verification_trend.json", R"({"schema":"calibd.verification_trend/1","verifications":[5]})",
       "verifications[0]: expected an object, got 5"},
      {"verification_trend.json",
       R"({"schema":"calibd.verification_trend/1","verifications":[{"verified_at":7}]})",
       "verifications[0].verified_at: expected a string, got 7"},
  };
}

TEST_F(CalibrationServiceStateTest, WrongTypedFileIsSetAsideNamedAndTheServiceStarts) {
  for (const WrongFile& w : WrongFiles()) {
    SCOPED_TRACE(w.name + " = " + w.content.substr(0, 120));
    log_.str("");
    const std::string path = state_ + "/" + w.name;
    Write(path, w.content);
    {
      std::unique_ptr<CalibrationService> service = Start();
      ASSERT_TRUE(service);
      ExpectItAnswers(*service);
    }
    // One line names the file and the field; the file went aside, nothing was deleted.
    const std::vector<std::string> lines = LogLinesWith("'" + path + "'");
    ASSERT_EQ(lines.size(), 1u) << log_.str();
    EXPECT_THAT(lines[0], HasSubstr(w.field));
    EXPECT_THAT(lines[0], HasSubstr("moved aside to '" + path + ".corrupt-"));
    EXPECT_FALSE(fs::exists(path));
    const std::vector<std::string> aside = NamesStartingWith(state_, w.name + ".corrupt-");
    ASSERT_EQ(aside.size(), 1u);
    std::ifstream in(state_ + "/" + aside[0], std::ios::binary);
    EXPECT_EQ(std::string(std::istreambuf_iterator<char>(in), {}), w.content);
    fs::remove(state_ + "/" + aside[0]);
  }
}

TEST_F(CalibrationServiceStateTest, ValidFilesAreRestored) {
  Write(state_ + "/candidate.json", CalibrationDocument("", 0.25).dump());
  Write(state_ + "/session.json", SessionDocument().dump());
  Write(state_ + "/verification_trend.json",
        json({{"schema", "calibd.verification_trend/1"},
              {"verifications",
               {{{"verdict", "ok"}, {"verified_at", "2026-12-13T18:15:00.000Z"}, {"views", 5}}}}})
            .dump());
  std::unique_ptr<CalibrationService> service = Start();
  ASSERT_TRUE(service);
  const json status = service->Status();
  EXPECT_EQ(status["capture"]["kept"], 1);
  EXPECT_EQ(status["result"]["rms_px"], 0.25);
  EXPECT_EQ(status["verification"]["verdict"], "ok");
  EXPECT_TRUE(LogLinesWith("moved aside").empty()) << log_.str();
}

// How the active calibration is damaged; `set_aside`: its folder remains to be set aside.
struct Damage {
  std::string name;
  std::function<void(const std::string& folder)> apply;
  bool set_aside;
};

std::vector<Damage> Damages() {
  return {
      {"truncated JSON",
       [](const std::string& f) { fs::resize_file(f + "/calibration.json", 100); }, true},
      {"garbage JSON",
       [](const std::string& f) { Write(f + "/calibration.json", "\x01\x02\xff garbage {"); },
       true},
      {"wrong-typed JSON",
       [](const std::string& f) {
         json j = CalibrationDocument(fs::path(f).filename().string(), 0.1);
         j["rms_px"] = "bad";
         Write(f + "/calibration.json", j.dump());
       },
       true},
      {"JSON of another id",
       [](const std::string& f) {
         Write(f + "/calibration.json", CalibrationDocument("20261213T181500.000Z", 0.1).dump());
       },
       true},
      {"marker removed", [](const std::string& f) { fs::remove(f + "/complete"); }, true},
      {"JSON removed", [](const std::string& f) { fs::remove(f + "/calibration.json"); }, true},
      {"YAML removed", [](const std::string& f) { fs::remove(f + "/calibration.yaml"); }, true},
      {"YAML truncated", [](const std::string& f) { fs::resize_file(f + "/calibration.yaml", 10); },
       true},
      {"folder removed", [](const std::string& f) { fs::remove_all(f); }, false},
  };
}

TEST_F(CalibrationServiceStateTest, DamagedActiveIsReplacedByTheNewestIntactOne) {
  const std::string older = "20261213T181500.000Z", newer = "20261213T181600.000Z",
                    newest = "20261213T181700.000Z";
  for (const Damage& d : Damages()) {
    SCOPED_TRACE(d.name);
    log_.str("");
    fs::remove_all(state_);
    fs::create_directories(state_ + "/history");
    MakeCalibrationFolder(state_, older, 0.31);
    MakeCalibrationFolder(state_, newer, 0.32);
    MakeCalibrationFolder(state_, newest, 0.33);
    PointActiveAt(state_, newest);
    d.apply(state_ + "/history/" + newest);
    {
      std::unique_ptr<CalibrationService> service = Start();
      ASSERT_TRUE(service);
      ExpectItAnswers(*service);
      const json status = service->Status();
      ASSERT_TRUE(status["active"].is_object()) << status.dump();
      EXPECT_EQ(status["active"]["id"], newer);
      EXPECT_EQ(status["active"]["rms_px"], 0.32);
      EXPECT_EQ(status["history"], 2);  // intact entries only
      const json reply = service->HandleRequest(Request(ControlCommand::kGetActive));
      ASSERT_EQ(reply["ok"], true) << reply.dump();
      EXPECT_EQ(reply["result"]["id"], newer);
      EXPECT_EQ(reply["history"].size(), 2u);
    }
    EXPECT_EQ(fs::read_symlink(state_ + "/active").string(), "history/" + newer);
    EXPECT_THAT(LogLinesWith(newest), Not(::testing::IsEmpty())) << log_.str();
    EXPECT_THAT(log_.str(), HasSubstr(newer + ", is active instead"));
    // Never deleted: set aside under a name that is not an id.
    EXPECT_EQ(NamesStartingWith(state_ + "/history", newest + ".damaged-").size(),
              d.set_aside ? 1u : 0u);
    // No raw garbage in the log.
    for (char c : log_.str()) {
      EXPECT_TRUE(c == '\n' || (c >= 0x20 && c < 0x7f)) << "byte " << int(c) << " in the log";
    }
  }
}

TEST_F(CalibrationServiceStateTest, NoIntactCalibrationLeftMeansNothingActive) {
  const std::string id = "20261213T181500.000Z";
  MakeCalibrationFolder(state_, id, 0.3);
  PointActiveAt(state_, id);
  Write(state_ + "/history/" + id + "/calibration.json", R"({"rms_px": "bad"})");
  std::unique_ptr<CalibrationService> service = Start();
  ASSERT_TRUE(service);
  ExpectItAnswers(*service);
  const json status = service->Status();
  EXPECT_TRUE(status["active"].is_null()) << status.dump();
  EXPECT_EQ(status["history"], 0);
  EXPECT_THAT(log_.str(), HasSubstr("history holds no intact one"));
  EXPECT_EQ(NamesStartingWith(state_ + "/history", id + ".damaged-").size(), 1u);
}

TEST_F(CalibrationServiceStateTest, GetActiveServesTheHistoryWithoutReadingTheCalibrations) {
  // 310 activations, made by hand (an Activate is seven fsyncs).
  std::vector<std::string> ids;
  for (int i = 0; i < 310; ++i) {
    char id[32];
    std::snprintf(id, sizeof id, "20261213T18%02d%02d.000Z", i / 60, i % 60);
    ids.push_back(id);
    MakeCalibrationFolder(state_, id, 0.001 * (i + 1));
  }
  PointActiveAt(state_, ids.back());
  Config config;
  config.state_dir = state_;
  config.state.history_keep = 1000;
  std::string error;
  std::unique_ptr<CalibrationService> service =
      CalibrationService::Create(config, nullptr, nullptr, &error);
  ASSERT_TRUE(service) << error;
  // Every calibration but the active one is gone from under the daemon: a get_active that
  // read them would lose them.
  for (size_t i = 0; i + 1 < ids.size(); ++i) {
    fs::remove(state_ + "/history/" + ids[i] + "/calibration.json");
  }
  const json reply = service->HandleRequest(Request(ControlCommand::kGetActive));
  ASSERT_EQ(reply["ok"], true) << reply.dump().substr(0, 500);
  ASSERT_EQ(reply["history"].size(), ids.size());
  EXPECT_EQ(reply["history"][0]["id"], ids.back());
  EXPECT_EQ(reply["history"][0]["active"], true);
  EXPECT_EQ(reply["history"][309]["id"], ids.front());
  EXPECT_DOUBLE_EQ(reply["history"][309]["rms_px"].get<double>(), 0.001);
  EXPECT_EQ(service->Status()["history"], 310);
}

TEST_F(CalibrationServiceStateTest, RetentionAtStartKeepsTheNewestAndTheActive) {
  std::vector<std::string> ids;
  for (int i = 0; i < 12; ++i) {
    char id[32];
    std::snprintf(id, sizeof id, "20261213T1815%02d.000Z", i);
    ids.push_back(id);
    MakeCalibrationFolder(state_, id, 0.1);
  }
  PointActiveAt(state_, ids.back());
  Config config;
  config.state_dir = state_;
  config.state.history_keep = 5;
  std::string error;
  std::unique_ptr<CalibrationService> service =
      CalibrationService::Create(config, nullptr, nullptr, &error);
  ASSERT_TRUE(service) << error;
  EXPECT_EQ(service->Status()["history"], 5);
  EXPECT_EQ(service->Status()["active"]["id"], ids.back());
  for (int i = 0; i < 12; ++i) EXPECT_EQ(fs::exists(state_ + "/history/" + ids[i]), i >= 7) << i;
  EXPECT_THAT(log_.str(), HasSubstr("removed 7 calibrations beyond state.history_keep = 5"));
}

}  // namespace
}  // namespace calibd
