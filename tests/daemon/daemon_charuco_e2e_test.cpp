// End to end with a ChArUco target (issue 16): the real `calibd run`, configured with the
// board of replay_data/charuco_seed1 (a 12 x 9 ChArUco board held at the image centre, then
// pushed past each image corner), driven only through its control socket.
//
// The recording is played in two parts, each once (no looping), so that every frame is seen in
// the recording's order and the kept views can be compared with the offline capture path
// (`calibd calibrate --replay --target charuco`, the same scheduler options) frame for frame:
// the camera's folder does not exist when the daemon starts (a missing camera is retried
// every second), start_capture comes first, and the folder is then renamed into place.
//   1. frames 0-7 (the whole board at the centre): one view kept; the guidance, stable once
//      the part has ended, asks to push the board past the top-left corner of the image.
//   2. a restart resumes the ChArUco session (kept view, ids); frames 7-38: the partial views
//      at the four image corners are kept, each kept view's `missing` stops naming the corner
//      it covered, and the guidance at the end names no image corner.
//   3. calibrate: the result carries board.type charuco and the views' corner_ids; it fails
//      its gate (5 views, 10 wanted), so `save` refuses it and `save force` activates it; the
//      active calibration.json loads through core's codec.
//   4. a restart on the looping recording verifies the active calibration on fresh ChArUco
//      views (a drift event).
//   5. a restart configured with a chessboard does not resume the ChArUco session: it is set
//      aside, named in the log, and a new session starts; the active calibration still loads.
// No timing is asserted: every wait is on the daemon's status or events, with generous
// timeouts that only bound a failure.
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "core/calibration_document.h"
#include "tests/daemon/daemon_events.h"
#include "tests/daemon/daemon_harness.h"

namespace calibd {
namespace {

using nlohmann::json;
using testing::Call;
using testing::DaemonProcess;
using testing::ExitCode;
using testing::TempDir;
using testing::WaitForEvent;
using testing::WaitForStatus;
using namespace std::chrono_literals;
namespace fs = std::filesystem;

const fs::path kRecording = fs::path(CALIBD_SOURCE_DIR) / "replay_data/charuco_seed1";

json CharucoBoard() {
  return {{"type", "charuco"}, {"squares_x", 12}, {"squares_y", 9},
          {"square_mm", 30},   {"marker_mm", 22}, {"dictionary", "DICT_5X5_1000"}};
}

// A manifest folder `folder` playing the recording's frames [first, last] with their own frame
// ids (the offline path numbers them so), the images named by absolute path.
void WriteManifest(const fs::path& folder, int first, int last) {
  fs::create_directories(folder);
  json frames = json::array();
  for (int i = first; i <= last; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "frame%06d.png", i);
    frames.push_back({{"file", (kRecording / name).string()}, {"frame_id", i}});
  }
  std::ofstream(folder / "manifest.json") << json{{"frames", frames}}.dump() << "\n";
}

// The kept (capture) views' frame ids among `events`, in order, and their `missing` lists.
std::vector<std::pair<int, std::vector<std::string>>> KeptViews(const std::vector<json>& events) {
  std::vector<std::pair<int, std::vector<std::string>>> kept;
  for (const json& e : events) {
    if (e.value("event", "") != "view" || !e.value("kept", false) ||
        e.value("verification", false)) {
      continue;
    }
    kept.emplace_back(e["frame"].get<int>(), e.value("missing", std::vector<std::string>{}));
  }
  return kept;
}

// Which of the image's corners a `missing` list (or a guidance text) still names.
std::set<std::string> CornersNamed(const std::vector<std::string>& lines) {
  std::set<std::string> named;
  for (const char* c : {"top-left", "top-right", "bottom-left", "bottom-right"}) {
    for (const auto& line : lines) {
      if (line.find(std::string(c) + " corner") != std::string::npos) named.insert(c);
    }
  }
  return named;
}

// The frames the offline capture path keeps of the whole recording (the daemon's scheduler
// options are the same: the defaults), from its result document.
std::vector<int> OfflineKeptFrames(const TempDir& dir) {
  const std::string out = dir / "offline.json";
  const auto run = testing::RunShell(
      std::string(CALIBD_BINARY_DIR) + "/bin/calibd calibrate --replay " + kRecording.string() +
      " --target charuco --squares 12x9 --square-mm 30 --marker-mm 22 --dictionary "
      "DICT_5X5_1000 --fps 20 --method lm --quiet --out " +
      out);
  EXPECT_TRUE(run.exit_code == 0 || run.exit_code == 12) << run.output;
  std::ifstream in(out);
  std::vector<int> frames;
  if (!in) return frames;
  const json doc = json::parse(in);
  for (const auto& v : doc["views"]) frames.push_back(v["frame"].get<int>());
  return frames;
}

TEST(DaemonCharucoE2E, CapturesPartialViewsResumesCalibratesSavesAndVerifies) {
  TempDir dir("e2e-charuco");
  json config = testing::ReplayConfig(dir.path());
  const fs::path camera = dir / "recording";
  config["camera"] = {{"source", "replay"},
                      {"path", camera.string()},
                      {"fps", 20},
                      {"loop", false},
                      {"pacing", "fixed"}};
  config["board"] = CharucoBoard();
  config["calibration"] = {{"method", "lm"}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  const std::string socket = config["control"]["socket"];
  const std::vector<int> offline = OfflineKeptFrames(dir);
  ASSERT_GE(offline.size(), 5u) << "the offline path keeps one view per hold";
  std::string error;

  // 1. Frames 0-7: the whole board at the image centre.
  WriteManifest(dir / "part1", 0, 7);
  WriteManifest(dir / "part2", 7, 38);  // from the move before hold 1, as the recording has it
  std::vector<json> seen;
  {
    DaemonProcess daemon(config_path, dir / "daemon1.log");
    auto client = daemon.Connect(socket, 20s, &error);
    ASSERT_TRUE(client) << error << "\n" << daemon.Log();
    auto events = daemon.Connect(socket, 10s, &error);
    ASSERT_TRUE(events) << error;
    ASSERT_TRUE(Call(*events, "subscribe")["ok"]);
    json status = Call(*client, "status");
    EXPECT_FALSE(status["camera"]["connected"].get<bool>()) << status.dump(2);
    ASSERT_TRUE(Call(*client, "start_capture")["ok"]) << daemon.Log();
    fs::rename(dir / "part1", camera);
    status = WaitForStatus(
        *client,
        [](const json& s) {
          return s["camera"]["state"] == "ended" && s["capture"]["frames_seen"].get<int>() >= 8;
        },
        120s);
    ASSERT_EQ(status["capture"]["frames_seen"], 8) << status.dump(2) << daemon.Log();
    ASSERT_EQ(status["capture"]["kept"], 1) << status.dump(2);
    // The recording has ended: the guidance is stable, and asks for the first image corner.
    ASSERT_TRUE(status["capture"].contains("next_pose")) << status.dump(2);
    std::printf("guidance after the first view: %s\n",
                status["capture"]["next_pose"].get<std::string>().c_str());
    EXPECT_THAT(status["capture"]["next_pose"].get<std::string>(),
                ::testing::HasSubstr("push the board past the top-left corner of the image"));
    EXPECT_EQ(CornersNamed(status["capture"]["missing"].get<std::vector<std::string>>()).size(), 4u)
        << status["capture"]["missing"].dump();
    // calibctl: the guidance in its JSON, the corners still missing in its text.
    const std::string calibctl =
        std::string(CALIBD_BINARY_DIR) + "/bin/calibctl --socket " + socket;
    const auto ctl_json = testing::RunShell(calibctl + " --json status");
    EXPECT_EQ(ctl_json.exit_code, 0) << ctl_json.output;
    EXPECT_THAT(ctl_json.output,
                ::testing::HasSubstr("push the board past the top-left corner of the image"));
    const auto ctl = testing::RunShell(calibctl + " status");
    EXPECT_EQ(ctl.exit_code, 0) << ctl.output;
    EXPECT_THAT(ctl.output, ::testing::HasSubstr("(top-left corner)")) << ctl.output;
    // The session carries the ChArUco definition and each view's ids.
    WaitForEvent(
        *events, [](const json& e) { return e["event"] == "view" && e["kept"] == true; }, 30s,
        &seen);
    {
      json session;
      ASSERT_TRUE(WaitForStatus(
                      *client,
                      [&](const json&) {
                        std::ifstream in(dir / "state/session.json");
                        if (!in) return false;
                        session = json::parse(in, nullptr, false);
                        return session.is_object() && session["views"].size() == 1;
                      },
                      60s)
                      .is_object());
      ASSERT_TRUE(session.is_object());
      EXPECT_EQ(session["charuco"]["squares_x"], 12);
      EXPECT_EQ(session["charuco"]["dictionary"], "DICT_5X5_1000");
      ASSERT_EQ(session["views"].size(), 1u);
      EXPECT_EQ(session["views"][0]["corner_ids"].size(), session["views"][0]["corners_px"].size());
    }
    daemon.Signal(SIGTERM);
    ASSERT_EQ(ExitCode(daemon.Wait(60s)), 0) << daemon.Log();
  }
  fs::remove_all(camera);

  // 2. A restart resumes the ChArUco session; frames 7-38: the four image corners.
  {
    DaemonProcess daemon(config_path, dir / "daemon2.log");
    auto client = daemon.Connect(socket, 20s, &error);
    ASSERT_TRUE(client) << error << "\n" << daemon.Log();
    json status = Call(*client, "status");
    EXPECT_EQ(status["capture"]["kept"], 1) << status.dump(2) << daemon.Log();
    EXPECT_THAT(daemon.Log(), ::testing::HasSubstr("resumed the capture session: 1 kept views of "
                                                   "the charuco 12x9 squares"));
    auto events = daemon.Connect(socket, 10s, &error);
    ASSERT_TRUE(events) << error;
    ASSERT_TRUE(Call(*events, "subscribe")["ok"]);
    ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
    fs::rename(dir / "part2", camera);
    status = WaitForStatus(
        *client,
        [](const json& s) {
          return s["camera"]["state"] == "ended" && s["capture"]["frames_seen"].get<int>() >= 40;
        },
        180s);
    ASSERT_EQ(status["capture"]["frames_seen"], 40) << status.dump(2) << daemon.Log();
    // Every view event of the part has been published by the time the status says so.
    WaitForEvent(
        *events,
        [&](const json& e) {
          return e["event"] == "view" && e["kept"] == true &&
                 e["kept_count"] == status["capture"]["kept"];
        },
        60s, &seen);

    // The same frames as the offline capture path keeps (one per hold).
    std::vector<int> kept_frames;
    const auto kept = KeptViews(seen);
    for (const auto& [frame, missing] : kept) kept_frames.push_back(frame);
    EXPECT_EQ(kept_frames, offline);
    EXPECT_EQ(status["capture"]["kept"].get<size_t>(), offline.size());
    // Each kept view's `missing` names no image corner a kept view has covered: holds 1-4
    // (frames 8-14, 16-22, 24-30, 32-38) are pushed past the top-left, top-right, bottom-left
    // and bottom-right corners.
    const char* corner_of_hold[] = {"", "top-left", "top-right", "bottom-left", "bottom-right"};
    std::set<std::string> covered;
    std::set<std::string> previous = {"top-left", "top-right", "bottom-left", "bottom-right"};
    for (const auto& [frame, missing] : kept) {
      const int hold = frame / 8;
      if (hold >= 1 && hold <= 4) covered.insert(corner_of_hold[hold]);
      const std::set<std::string> named = CornersNamed(missing);
      for (const auto& c : covered) EXPECT_EQ(named.count(c), 0u) << frame << ": " << c;
      if (hold >= 1) {
        EXPECT_LT(named.size(), previous.size()) << "frame " << frame;
      }
      std::printf("kept frame %d (hold %d): image corners still missing: %zu\n", frame, hold,
                  named.size());
      previous = named;
    }
    EXPECT_EQ(covered.size(), 4u);
    // The guidance changed with them: it now names no image corner.
    ASSERT_TRUE(status["capture"].contains("next_pose")) << status.dump(2);
    const std::string guidance = status["capture"]["next_pose"];
    std::printf("guidance once the corners are covered: %s\n", guidance.c_str());
    EXPECT_TRUE(CornersNamed({guidance}).empty()) << guidance;
    EXPECT_TRUE(CornersNamed(status["capture"]["missing"].get<std::vector<std::string>>()).empty())
        << status["capture"]["missing"].dump();

    // 3. Calibrate, save, and the saved calibration loads.
    std::vector<json> calibration_events;
    ASSERT_TRUE(Call(*client, "calibrate")["ok"]);
    const json done = WaitForEvent(
        *events,
        [](const json& e) {
          return e["event"] == "state" && (e["state"] == "done" || e["state"] == "failed");
        },
        300s, &calibration_events);
    ASSERT_FALSE(done.is_null()) << daemon.Log();
    ASSERT_EQ(done["state"], "done") << done.dump(2);
    const json result = Call(*client, "get_result");
    ASSERT_TRUE(result["ok"]) << result.dump();
    const json& doc = result["result"];
    EXPECT_EQ(doc["board"]["type"], "charuco");
    EXPECT_EQ(doc["board"]["dictionary"], "DICT_5X5_1000");
    EXPECT_EQ(doc["board"]["squares_x"], 12);
    ASSERT_EQ(doc["views"].size(), offline.size());
    int partial = 0;
    for (const auto& v : doc["views"]) {
      ASSERT_TRUE(v.contains("corner_ids")) << v.dump();
      EXPECT_EQ(v["corner_ids"].size(), v["corners_px"].size());
      partial += v["corner_ids"].size() < 88u;
    }
    EXPECT_GE(partial, 4);
    // Five views are too few for the quality gate (it wants 10): a failing candidate is not
    // activated unless forced.
    EXPECT_EQ(doc["verdict"], "fail") << doc["verdict_reasons"].dump();
    const json refused = Call(*client, "save");
    EXPECT_FALSE(refused["ok"].get<bool>()) << refused.dump();
    const json saved = Call(*client, "save", {{"force", true}});
    ASSERT_TRUE(saved["ok"]) << saved.dump();
    std::ifstream in(dir / "state/active/calibration.json");
    ASSERT_TRUE(in);
    CalibrationDocument active;
    ASSERT_TRUE(CalibrationDocumentFromJson(json::parse(in), &active, &error)) << error;
    ASSERT_TRUE(active.charuco.has_value());
    EXPECT_EQ(active.charuco->squares_x, 12);
    EXPECT_EQ(active.board.cols, 11);
    ASSERT_EQ(active.views.size(), offline.size());
    for (const auto& v : active.views) EXPECT_FALSE(v.corner_ids.empty()) << v.name;
    EXPECT_TRUE(active.forced);
    daemon.Signal(SIGTERM);
    ASSERT_EQ(ExitCode(daemon.Wait(60s)), 0) << daemon.Log();
  }

  // 4. The looping recording: `verify` on fresh ChArUco views of it.
  fs::remove_all(camera);
  json looping = config;
  looping["camera"]["path"] = kRecording.string();
  looping["camera"]["loop"] = true;
  const std::string looping_path = dir / "looping.json";
  std::ofstream(looping_path) << looping.dump(2) << "\n";
  {
    DaemonProcess daemon(looping_path, dir / "daemon3.log");
    auto client = daemon.Connect(socket, 20s, &error);
    ASSERT_TRUE(client) << error << "\n" << daemon.Log();
    auto events = daemon.Connect(socket, 10s, &error);
    ASSERT_TRUE(events) << error;
    ASSERT_TRUE(Call(*events, "subscribe")["ok"]);
    const json verify = Call(*client, "verify");
    ASSERT_TRUE(verify["ok"]) << verify.dump() << daemon.Log();
    std::vector<json> verify_events;
    const json drift = WaitForEvent(
        *events, [](const json& e) { return e["event"] == "drift"; }, 300s, &verify_events);
    ASSERT_FALSE(drift.is_null()) << daemon.Log();
    EXPECT_TRUE(drift.contains("verdict")) << drift.dump(2);
    std::printf("verification on fresh ChArUco views: %s\n", drift.value("verdict", "-").c_str());
    EXPECT_EQ(drift["views"], 5) << drift.dump(2);
    int fresh = 0;
    for (const json& e : verify_events)
      fresh += e["event"] == "view" && e.value("verification", false);
    EXPECT_EQ(fresh, 5);
    daemon.Signal(SIGTERM);
    ASSERT_EQ(ExitCode(daemon.Wait(60s)), 0) << daemon.Log();
  }

  // 5. A chessboard configuration on the same state: the ChArUco session is set aside.
  json chessboard = config;
  chessboard["board"] = {{"cols", 11}, {"rows", 8}, {"square_mm", 30}};
  const std::string chessboard_path = dir / "chessboard.json";
  std::ofstream(chessboard_path) << chessboard.dump(2) << "\n";
  {
    DaemonProcess daemon(chessboard_path, dir / "daemon4.log");
    auto client = daemon.Connect(socket, 20s, &error);
    ASSERT_TRUE(client) << error << "\n" << daemon.Log();
    const json status = Call(*client, "status");
    EXPECT_EQ(status["capture"]["kept"], 0) << status.dump(2);
    EXPECT_THAT(daemon.Log(),
                ::testing::HasSubstr("is not resumed: the session is of the charuco 12x9 squares "
                                     "of 30 mm, markers 22 mm, DICT_5X5_1000 (OpenCV 4.6 layout), "
                                     "the configuration's board is the chessboard 11x8 inner "
                                     "corners of 30 mm"));
    EXPECT_FALSE(fs::exists(dir / "state/session.json"));
    int aside = 0;
    for (const auto& e : fs::directory_iterator(dir.path() + "/state")) {
      const std::string name = e.path().filename().string();
      aside += name.rfind("session.json.other-board-", 0) == 0 ||
               name.rfind("session_images.other-board-", 0) == 0;
    }
    EXPECT_EQ(aside, 2) << "the session and its images, never deleted";
    // The active (ChArUco) calibration is still the active one.
    const json active = Call(*client, "get_active");
    ASSERT_TRUE(active["ok"]) << active.dump();
    daemon.Signal(SIGTERM);
    ASSERT_EQ(ExitCode(daemon.Wait(60s)), 0) << daemon.Log();
  }
}

}  // namespace
}  // namespace calibd
