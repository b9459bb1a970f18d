// End to end: the real `calibd run` on the bundled replay stream, driven only through its
// control socket: capture, calibrate with progress events, save, restart, and the active
// calibration, its history and the session are still there. Plus SIGTERM during a
// calibration, bad requests on a live daemon, and a configuration it refuses.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "core/board_detector.h"
#include "tests/daemon/daemon_events.h"
#include "tests/daemon/daemon_harness.h"
#include "tests/support/http_client.h"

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

TEST(DaemonE2E, CaptureCalibrateSaveRestartKeepsActiveAndHistory) {
  TempDir dir("e2e");
  const json config = testing::ReplayConfig(dir.path());
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  const std::string socket = config["control"]["socket"];
  std::string error;
  std::string first_id;
  size_t kept_before_restart = 0;
  {
    DaemonProcess daemon(config_path, dir / "daemon1.log");
    auto client = daemon.Connect(socket, 10s, &error);
    ASSERT_TRUE(client) << error << "\n" << daemon.Log();
    EXPECT_EQ(client->greeting()["protocol"], "calibd.control");
    struct stat st {};
    ASSERT_EQ(::stat(socket.c_str(), &st), 0);
    EXPECT_EQ(st.st_mode & 0777, 0660u);

    auto events = daemon.Connect(socket, 5s, &error);
    ASSERT_TRUE(events) << error;
    ASSERT_TRUE(Call(*events, "subscribe")["ok"]) << daemon.Log();

    json status = Call(*client, "status");
    ASSERT_TRUE(status["ok"]) << status.dump();
    EXPECT_EQ(status["state"], "idle");
    EXPECT_EQ(status["active"], nullptr);
    // Nothing to calibrate or save yet: refused, and the daemon goes on.
    EXPECT_EQ(Call(*client, "calibrate")["error"]["code"], "invalid_state");
    EXPECT_EQ(Call(*client, "save")["error"]["code"], "invalid_state");
    EXPECT_EQ(Call(*client, "stop_capture")["error"]["code"], "invalid_state");

    ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
    // One pass through the stream is 120 frames (4 s at 30 fps); the scheduler keeps one view
    // per held pose, so after a pass every distinct pose has been kept.
    status = WaitForStatus(
        *client, [](const json& s) { return s["capture"]["frames_seen"].get<int>() >= 130; }, 60s);
    const int kept = status["capture"]["kept"];
    EXPECT_GE(kept, 10) << status.dump(2);
    EXPECT_LE(kept, 15) << "at most one view per held pose";
    // Each kept view's image is in the state dir, under the name the session gives it.
    {
      std::ifstream in(dir / "state/session.json");
      const json session = json::parse(in);
      ASSERT_GE(session["views"].size(), 10u);
      for (const auto& v : session["views"]) {
        const std::string image = v["image"];
        EXPECT_EQ(image.rfind("session_images/frame", 0), 0u) << image;
        const cv::Mat m = cv::imread(dir / ("state/" + image), cv::IMREAD_UNCHANGED);
        ASSERT_FALSE(m.empty()) << image;
        EXPECT_EQ(m.cols, 1624);
        EXPECT_EQ(m.rows, 1234);
        // It is the kept frame: the board is where the view's corners say.
        const BoardDetection d = DetectBoard(m, BoardSpec{11, 8, 30.0});
        ASSERT_TRUE(d.found) << image;
        double largest = 0.0;
        for (size_t i = 0; i < d.corners_px.size(); ++i) {
          const Eigen::Vector2d c(v["corners_px"][i][0], v["corners_px"][i][1]);
          largest = std::max(largest, (d.corners_px[i] - c).norm());
        }
        EXPECT_LT(largest, 0.05) << image;
      }
    }
    EXPECT_TRUE(status["camera"]["connected"]);
    EXPECT_GT(status["camera"]["fps"].get<double>(), 0.0);

    std::vector<json> seen;
    ASSERT_TRUE(Call(*client, "calibrate")["ok"]);
    const json done = WaitForEvent(
        *events,
        [](const json& e) {
          return e["event"] == "state" && (e["state"] == "done" || e["state"] == "failed");
        },
        120s, &seen);
    ASSERT_FALSE(done.is_null()) << daemon.Log();
    EXPECT_EQ(done["state"], "done") << done.dump(2);
    int progress_events = 0, view_events = 0;
    std::set<std::string> states;
    for (const json& e : seen) {
      EXPECT_FALSE(e.contains("ok")) << "events never carry ok: " << e.dump();
      if (e["event"] == "progress") {
        ++progress_events;
        EXPECT_TRUE(e.contains("iteration"));
        EXPECT_TRUE(e.contains("best_fitness"));
        EXPECT_TRUE(e["parameters"].contains("fx"));
      }
      if (e["event"] == "view") ++view_events;
      if (e["event"] == "state") states.insert(e["state"].get<std::string>());
    }
    EXPECT_GT(progress_events, 0);
    EXPECT_GT(view_events, 0);
    EXPECT_TRUE(states.count("capturing") || states.count("calibrating"));

    const json result = Call(*client, "get_result");
    ASSERT_TRUE(result["ok"]) << result.dump();
    EXPECT_EQ(result["source"], "candidate");
    EXPECT_LT(result["result"]["rms_px"].get<double>(), 0.05);
    // calibration.model is "auto" by default: every candidate was fitted, and on the seed's
    // camera (rendered with opencv5) the five coefficients are chosen, as the result, status and
    // calibctl say.
    const json& selection = result["result"]["model_selection"];
    ASSERT_TRUE(selection.is_object()) << result["result"].dump(1);
    EXPECT_EQ(selection["candidates"].size(), 4u);
    EXPECT_EQ(selection["chosen"], "opencv5") << selection.dump(2);
    {
      const json s = Call(*client, "status");
      EXPECT_EQ(s["optimizer"]["model"], "auto") << s.dump(2);
      EXPECT_EQ(s["result"]["model"], "opencv5") << s.dump(2);
      EXPECT_EQ(s["result"]["model_reason"], selection["reason"]) << s.dump(2);
      const std::string ctl = std::string(CALIBD_BINARY_DIR) + "/bin/calibctl --socket " + socket;
      const auto shown = testing::RunShell(ctl + " status");
      EXPECT_NE(shown.output.find(", model auto, phase"), std::string::npos) << shown.output;
      EXPECT_NE(shown.output.find(", model opencv5, "), std::string::npos) << shown.output;
      const auto shown_result = testing::RunShell(ctl + " result");
      EXPECT_NE(shown_result.output.find("model      opencv5\n  chosen   opencv5: the simplest"),
                std::string::npos)
          << shown_result.output;
    }

    const json saved = Call(*client, "save");
    ASSERT_TRUE(saved["ok"]) << saved.dump();
    first_id = saved["active"]["id"];
    EXPECT_FALSE(first_id.empty());
    EXPECT_TRUE(fs::exists(dir / "state/active/calibration.json"));
    EXPECT_TRUE(fs::exists(dir / "state/active/calibration.yaml"));
    // The views' images went with it (hard links of the session's).
    size_t saved_images = 0;
    for (const auto& e : fs::directory_iterator(dir / "state/active/session_images")) {
      EXPECT_TRUE(fs::exists(dir / ("state/session_images/" + e.path().filename().string())));
      ++saved_images;
    }
    EXPECT_EQ(saved_images, result["result"]["views"].size());

    // Verification on fresh views of the same (replayed) camera: ok, as a drift event.
    std::vector<json> verify_events;
    const json verify = Call(*client, "verify");
    ASSERT_TRUE(verify["ok"]) << verify.dump();
    const json drift = WaitForEvent(
        *events, [](const json& e) { return e["event"] == "drift"; }, 60s, &verify_events);
    ASSERT_FALSE(drift.is_null()) << daemon.Log();
    EXPECT_EQ(drift["verdict"], "ok") << drift.dump(2);
    EXPECT_TRUE(fs::exists(dir / "state/verification_trend.json"));
    status = Call(*client, "status");
    EXPECT_EQ(status["state"], "done") << "verification returns to the state before it";
    EXPECT_EQ(status["verification"]["verdict"], "ok");

    // calibctl writes the active calibration in the field's formats.
    const std::string calibctl =
        std::string(CALIBD_BINARY_DIR) + "/bin/calibctl --socket " + socket;
    const auto exported =
        testing::RunShell(calibctl + " export --format ros --out " + (dir / "ros.yaml"));
    EXPECT_EQ(exported.exit_code, 0) << exported.output;
    EXPECT_TRUE(fs::exists(dir / "ros.yaml"));
    const auto report = testing::RunShell(calibctl + " report --out " + (dir / "report"));
    EXPECT_EQ(report.exit_code, 0) << report.output;
    EXPECT_TRUE(fs::exists(dir / "report/report.html"));
    // With the saved images (the views carry their corners, so none is detected again): every
    // view's image is found, and one is the undistorted sample.
    EXPECT_NE(
        report.output.find(first_id + ": board detected in 0 of " + std::to_string(saved_images) +
                           " used views (0 images missing or unreadable"),
        std::string::npos)
        << report.output;

    status = Call(*client, "status");
    kept_before_restart = status["capture"]["kept"].get<size_t>();
    EXPECT_GT(status["result"]["held_out_rms_px"].get<double>(), 0.0) << status.dump(2);
    EXPECT_EQ(status["active"]["id"], first_id);

    const auto t0 = std::chrono::steady_clock::now();
    daemon.Signal(SIGTERM);
    // The deadline only bounds a failure (a daemon that does not stop); how fast it stops is
    // measured, not asserted: a loaded machine must not fail this.
    const auto exit_status = daemon.Wait(30s);
    const double stop_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    ASSERT_TRUE(exit_status.has_value()) << "calibd did not stop on SIGTERM\n" << daemon.Log();
    EXPECT_EQ(ExitCode(exit_status), 0) << daemon.Log();
    std::printf("stopped %.3f s after SIGTERM\n", stop_s);
  }

  // Restart: the active calibration, its history and the capture session are still there.
  DaemonProcess daemon(config_path, dir / "daemon2.log");
  auto client = daemon.Connect(socket, 10s, &error);
  ASSERT_TRUE(client) << error << "\n" << daemon.Log();
  json status = Call(*client, "status");
  ASSERT_TRUE(status["ok"]) << status.dump();
  EXPECT_EQ(status["active"]["id"], first_id);
  EXPECT_EQ(status["history"], 1);
  EXPECT_EQ(status["capture"]["kept"].get<size_t>(), kept_before_restart);
  EXPECT_FALSE(status["result"].is_null()) << "the candidate survives a restart";

  // A second calibration of the resumed session, saved: history grows, the old one is kept.
  ASSERT_TRUE(Call(*client, "calibrate")["ok"]);
  status = WaitForStatus(
      *client, [](const json& s) { return s["state"] == "done" || s["state"] == "failed"; }, 120s);
  ASSERT_EQ(status["state"], "done") << daemon.Log();
  const json saved = Call(*client, "save");
  ASSERT_TRUE(saved["ok"]) << saved.dump();
  EXPECT_NE(saved["active"]["id"], first_id);
  EXPECT_EQ(saved["history"], 2);
  EXPECT_TRUE(fs::exists(dir / ("state/history/" + first_id + "/calibration.json")));
  const json active = Call(*client, "get_active");
  ASSERT_TRUE(active["ok"]) << active.dump();
  EXPECT_EQ(active["result"]["id"], saved["active"]["id"]);
  ASSERT_EQ(active["history"].size(), 2u);
  EXPECT_EQ(active["history"][0]["id"], saved["active"]["id"]) << "newest first";
  EXPECT_TRUE(active["history"][0]["active"]);
  EXPECT_EQ(active["history"][1]["id"], first_id);

  // reset drops the session and the candidate, never the active calibration.
  ASSERT_TRUE(Call(*client, "reset")["ok"]);
  status = Call(*client, "status");
  EXPECT_EQ(status["capture"]["kept"], 0);
  EXPECT_EQ(status["result"], nullptr);
  EXPECT_EQ(status["active"]["id"], saved["active"]["id"]);
  EXPECT_FALSE(fs::exists(dir / "state/session_images"));
  EXPECT_FALSE(fs::exists(dir / "state/session.json"));
  // The activated calibrations keep their views' images.
  EXPECT_TRUE(fs::is_directory(dir / ("state/history/" + first_id + "/session_images")));
  EXPECT_FALSE(fs::is_empty(dir / ("state/history/" + first_id + "/session_images")));
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(5s)), 0) << daemon.Log();
}

// kill -9 of the daemon while `save` writes, at random instants: after every kill the active
// calibration is either absent (before the first save ever completed) or complete: its JSON
// parses and names the YAML's calibration, and the candidate is intact.
TEST(DaemonE2E, KillNineDuringSaveNeverLeavesABrokenActiveCalibration) {
  TempDir dir("e2e-kill");
  const json config = testing::ReplayConfig(dir.path());
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  const std::string socket = config["control"]["socket"];
  std::string error;
  {
    DaemonProcess daemon(config_path, dir / "prepare.log");
    auto client = daemon.Connect(socket, 10s, &error);
    ASSERT_TRUE(client) << error;
    ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
    // A whole pass of the stream: enough views for the candidate to pass its quality gate.
    WaitForStatus(
        *client, [](const json& s) { return s["capture"]["frames_seen"].get<int>() >= 130; }, 60s);
    ASSERT_TRUE(Call(*client, "calibrate")["ok"]);
    const json status = WaitForStatus(
        *client, [](const json& s) { return s["state"] == "done" || s["state"] == "failed"; },
        120s);
    ASSERT_EQ(status["state"], "done") << daemon.Log();
    ASSERT_EQ(status["result"]["verdict"], "pass") << status.dump(2);
    daemon.Signal(SIGTERM);
    ASSERT_EQ(ExitCode(daemon.Wait(5s)), 0);
  }
  // Each round sends `save` and kills the daemon at a random instant within `window`. How long
  // a save takes depends on the machine and its load (a few ms when quiet, far more when the
  // other test job is busy), so the window adapts instead of being fixed: it doubles after a
  // round in which the kill landed before the save completed, and halves after one in which it
  // landed after. The test goes on until kills landed on both sides of a completed save
  // (kMinEachSide each), bounded in rounds; what it asserts holds after every kill either way.
  constexpr int kMinEachSide = 3;
  constexpr int kMaxRounds = 60;
  std::mt19937 rng(5);
  std::chrono::microseconds window(15000);
  int rounds = 0, killed_before = 0, killed_after = 0;
  std::string previous_id;  // the active id before the round ("" while none)
  std::set<std::string> ids;
  for (; rounds < kMaxRounds && (killed_before < kMinEachSide || killed_after < kMinEachSide);
       ++rounds) {
    DaemonProcess daemon(config_path, dir / "round.log");
    auto client = daemon.Connect(socket, 10s, &error);
    ASSERT_TRUE(client) << error << daemon.Log();
    // (Call with a 1 ms timeout only sends: the reply is not awaited.)
    client->Call({{"cmd", "save"}, {"id", rounds}}, 1ms, &error);
    std::this_thread::sleep_for(std::chrono::microseconds(rng() % (window.count() + 1)));
    daemon.Signal(SIGKILL);
    daemon.Wait(5s);
    std::string id;  // the active id the kill left ("" when none)
    if (fs::exists(dir / "state/active")) {
      std::ifstream in(dir / "state/active/calibration.json");
      json doc;
      ASSERT_NO_THROW(in >> doc) << "round " << rounds << ": active/calibration.json is broken";
      ASSERT_TRUE(doc.contains("id")) << "round " << rounds;
      id = doc["id"].get<std::string>();
      std::ifstream yaml(dir / "state/active/calibration.yaml");
      std::stringstream ss;
      ss << yaml.rdbuf();
      EXPECT_NE(ss.str().find(id), std::string::npos)
          << "round " << rounds << ": the YAML is not the JSON's calibration";
      EXPECT_NE(ss.str().find("camera_matrix"), std::string::npos) << "round " << rounds;
      ids.insert(id);
    }
    if (id == previous_id) {  // this round's save had not completed: a longer window
      ++killed_before;
      window = std::min(window * 2, std::chrono::microseconds(4'000'000));
    } else {  // a new activation completed before the kill: a shorter window
      ++killed_after;
      window = std::max(window / 2, std::chrono::microseconds(500));
    }
    previous_id = id;
  }
  std::printf(
      "kill -9 rounds: %d, killed before the save completed %d, after %d, "
      "distinct active ids seen %zu, last window %lld us\n",
      rounds, killed_before, killed_after, ids.size(), static_cast<long long>(window.count()));
  // Kills landed on both sides of a completed save, or the test proves nothing.
  EXPECT_GE(killed_before, kMinEachSide);
  EXPECT_GE(killed_after, kMinEachSide);
  EXPECT_EQ(ids.size(), static_cast<size_t>(killed_after)) << "every completed save is a new id";
  // And the daemon starts cleanly on what the kills left.
  DaemonProcess daemon(config_path, dir / "final.log");
  auto client = daemon.Connect(socket, 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();
  const json status = Call(*client, "status");
  EXPECT_TRUE(status["ok"]);
  EXPECT_FALSE(status["result"].is_null()) << "the candidate survived every kill";
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(5s)), 0);
}

// With verify.every_s, the daemon verifies the active calibration on its own whenever the
// board is in view while it is idle: a `drift` event (trigger "periodic") and the trend.
TEST(DaemonE2E, PeriodicVerificationPublishesDriftEventsAndKeepsTheTrend) {
  TempDir dir("e2e-periodic");
  json config = testing::ReplayConfig(dir.path());
  config["verify"] = {{"every_s", 0.5}, {"views", 4}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  const std::string socket = config["control"]["socket"];
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(socket, 10s, &error);
  ASSERT_TRUE(client) << error;
  auto events = daemon.Connect(socket, 10s, &error);
  ASSERT_TRUE(events) << error;
  ASSERT_TRUE(Call(*events, "subscribe", {{"events", {"drift"}}})["ok"]);
  ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
  WaitForStatus(
      *client, [](const json& s) { return s["capture"]["frames_seen"].get<int>() >= 130; }, 60s);
  ASSERT_TRUE(Call(*client, "calibrate")["ok"]);
  json status = WaitForStatus(
      *client, [](const json& s) { return s["state"] == "done" || s["state"] == "failed"; }, 120s);
  ASSERT_EQ(status["state"], "done") << daemon.Log();
  ASSERT_TRUE(Call(*client, "save")["ok"]) << daemon.Log();
  std::vector<json> seen;
  for (int i = 0; i < 2; ++i) {
    const json drift = WaitForEvent(
        *events, [](const json& e) { return e["event"] == "drift"; }, 60s, &seen);
    ASSERT_FALSE(drift.is_null()) << daemon.Log();
    EXPECT_EQ(drift["trigger"], "periodic");
    EXPECT_EQ(drift["verdict"], "ok") << drift.dump(2);
  }
  status = Call(*client, "status");
  EXPECT_EQ(status["state"], "done") << "a periodic verification changes no state";
  std::ifstream in(dir / "state/verification_trend.json");
  json trend;
  ASSERT_NO_THROW(in >> trend);
  EXPECT_GE(trend["verifications"].size(), 2u);
  // get_active carries the trend too (the operator page's chart), oldest first.
  const json active = Call(*client, "get_active");
  ASSERT_TRUE(active["verification_trend"].is_array()) << active.dump().substr(0, 200);
  EXPECT_GE(active["verification_trend"].size(), 2u);
  EXPECT_EQ(active["verification_trend"].back()["trigger"], "periodic");
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(5s)), 0) << daemon.Log();
}

TEST(DaemonE2E, SigtermDuringCalibrationStopsAndKeepsTheSession) {
  TempDir dir("e2e-term");
  json config = testing::ReplayConfig(dir.path());
  // A long optimisation, so SIGTERM surely lands while it runs.
  config["calibration"] = {
      {"method", "qpso"}, {"particles", 200}, {"iterations", 100000}, {"seed", 1}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  const std::string socket = config["control"]["socket"];
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(socket, 10s, &error);
  ASSERT_TRUE(client) << error << "\n" << daemon.Log();
  ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
  json status = WaitForStatus(
      *client, [](const json& s) { return s["capture"]["kept"].get<int>() >= 4; }, 30s);
  ASSERT_GE(status["capture"]["kept"].get<int>(), 4) << daemon.Log();
  ASSERT_TRUE(Call(*client, "calibrate")["ok"]);
  status = WaitForStatus(
      *client,
      [](const json& s) {
        return s["optimizer"]["iteration"].get<int>() > 0 && s["optimizer"]["phase"] == "qpso";
      },
      30s);
  ASSERT_EQ(status["state"], "calibrating") << status.dump(2);
  const int kept = status["capture"]["kept"];

  const auto t0 = std::chrono::steady_clock::now();
  daemon.Signal(SIGTERM);
  // The deadline only bounds a failure; the stop time is printed (bench/ measures it).
  const auto exit_status = daemon.Wait(30s);
  const double stop_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  ASSERT_TRUE(exit_status.has_value()) << "calibd did not stop on SIGTERM\n" << daemon.Log();
  EXPECT_EQ(ExitCode(exit_status), 0) << daemon.Log();
  std::printf("stopped %.3f s after SIGTERM during a calibration\n", stop_s);

  // The session was saved: a new daemon resumes it.
  DaemonProcess again(config_path, dir / "daemon2.log");
  auto client2 = again.Connect(socket, 10s, &error);
  ASSERT_TRUE(client2) << error << "\n" << again.Log();
  EXPECT_GE(Call(*client2, "status")["capture"]["kept"].get<int>(), kept);
}

TEST(DaemonE2E, CancelStopsACalibrationQuickly) {
  TempDir dir("e2e-cancel");
  json config = testing::ReplayConfig(dir.path());
  config["calibration"] = {
      {"method", "qpso"}, {"particles", 200}, {"iterations", 100000}, {"seed", 1}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error;
  ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
  WaitForStatus(
      *client, [](const json& s) { return s["capture"]["kept"].get<int>() >= 4; }, 30s);
  ASSERT_TRUE(Call(*client, "calibrate")["ok"]);
  WaitForStatus(
      *client, [](const json& s) { return s["optimizer"]["iteration"].get<int>() > 5; }, 30s);
  // While the optimizer runs, status stays answerable.
  // (The timeout only bounds a failure; bench/daemon_status_bench measures the latency.)
  for (int i = 0; i < 20; ++i) ASSERT_TRUE(Call(*client, "status", {}, 30s)["ok"]);
  const auto t0 = std::chrono::steady_clock::now();
  const json reply = Call(*client, "cancel");
  const double cancel_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  ASSERT_TRUE(reply["ok"]) << reply.dump();
  EXPECT_EQ(reply["state"], "idle");
  // The bound is 100 ms; it is checked by the benchmark (bench/daemon_status_bench),
  // with its figures in the README, not here: no test depends on the machine's speed.
  std::printf("cancel answered after %.3f s\n", cancel_s);
  EXPECT_EQ(Call(*client, "status")["result"], nullptr);
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(5s)), 0) << daemon.Log();
}

// Readiness by uncertainty: the daemon fits the kept views as they come (an intermediate LM
// calibration on a thread of its own) and hands their uncertainty to the scheduler. A focal
// length bound no calibration can meet keeps the capture from being ready, and the guidance
// says so; the principal point's loose bound is met and is not listed.
TEST(DaemonE2E, ReadinessWaitsForTheIntermediateCalibrationsUncertainty) {
  TempDir dir("e2e-uncertainty");
  json config = testing::ReplayConfig(dir.path());
  config["capture"] = {{"max_focal_std_fraction", 1e-9}, {"max_principal_std_px", 50.0}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error;
  ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
  // A whole pass of the stream (15 views x 8 frames), and an assessment of every kept view.
  const json status = WaitForStatus(
      *client,
      [](const json& s) {
        const json& c = s["capture"];
        return c["frames_seen"].get<int>() >= 130 && c.contains("uncertainty") &&
               c["uncertainty"]["views"] == c["kept"];
      },
      60s);
  const json& capture = status["capture"];
  ASSERT_TRUE(capture.contains("uncertainty")) << status.dump(1) << daemon.Log();
  EXPECT_GE(capture["kept"].get<int>(), 8);
  const double focal = capture["uncertainty"]["focal_std_fraction"].get<double>();
  const double principal = capture["uncertainty"]["principal_std_px"].get<double>();
  std::printf(
      "intermediate calibration of %d views: focal length std %.3g (fraction), principal "
      "point std %.3g px\n",
      capture["uncertainty"]["views"].get<int>(), focal, principal);
  // 8+ views of 88 corners with 0.01 px noise: fractions of a pixel.
  EXPECT_GT(focal, 1e-9);
  EXPECT_LT(focal, 1e-3);
  EXPECT_GT(principal, 0.0);
  EXPECT_LT(principal, 1.0);
  EXPECT_FALSE(capture["ready"].get<bool>());
  bool focal_listed = false, principal_listed = false;
  for (const auto& m : capture["missing"]) {
    focal_listed =
        focal_listed || m.get<std::string>().find("focal length std") != std::string::npos;
    principal_listed =
        principal_listed || m.get<std::string>().find("principal point std") != std::string::npos;
  }
  EXPECT_TRUE(focal_listed) << capture["missing"].dump();
  EXPECT_FALSE(principal_listed) << capture["missing"].dump();
  EXPECT_NE(daemon.Log().find("intermediate calibration of"), std::string::npos);
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(5s)), 0) << daemon.Log();
}

TEST(DaemonE2E, BadRequestsGetErrorsAndTheDaemonGoesOn) {
  TempDir dir("e2e-bad");
  const json config = testing::ReplayConfig(dir.path());
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error;
  EXPECT_EQ(Call(*client, "no_such_command")["error"]["code"], "unknown_cmd");
  EXPECT_EQ(Call(*client, "save", {{"force", "yes"}})["error"]["code"], "bad_argument");
  EXPECT_EQ(Call(*client, "cancel")["error"]["code"], "invalid_state");
  EXPECT_EQ(Call(*client, "get_result")["error"]["code"], "invalid_state");
  ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
  EXPECT_EQ(Call(*client, "start_capture")["error"]["code"], "invalid_state");
  ASSERT_TRUE(Call(*client, "stop_capture")["ok"]);
  EXPECT_TRUE(Call(*client, "status")["ok"]);

  // calibctl against the live daemon: --json prints the reply, an error reply exits 1.
  const std::string calibctl = std::string(CALIBD_BINARY_DIR) + "/bin/calibctl --socket " +
                               config["control"]["socket"].get<std::string>();
  const testing::CommandOutput status = testing::RunShell(calibctl + " --json status");
  EXPECT_EQ(status.exit_code, 0) << status.output;
  EXPECT_EQ(json::parse(status.output)["state"], "idle") << status.output;
  const testing::CommandOutput save = testing::RunShell(calibctl + " save");
  EXPECT_EQ(save.exit_code, 1) << save.output;
  EXPECT_THAT(save.output, ::testing::HasSubstr("invalid_state"));
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(5s)), 0) << daemon.Log();
}

TEST(DaemonE2E, RefusesABadConfigurationWithExit78NamingTheKey) {
  TempDir dir("e2e-config");
  json config = testing::ReplayConfig(dir.path());
  config["capture"] = {{"min_views", 0}, {"no_such_option", 1}};
  config["board"]["cols"] = "eleven";
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  DaemonProcess daemon(config_path, dir / "daemon.log");
  EXPECT_EQ(ExitCode(daemon.Wait(10s)), 78);
  const std::string log = daemon.Log();
  EXPECT_THAT(log, ::testing::HasSubstr("board.cols"));
  EXPECT_THAT(log, ::testing::HasSubstr("capture.no_such_option"));
  EXPECT_FALSE(fs::exists(config["control"]["socket"].get<std::string>()));
}

TEST(DaemonE2E, OnceRunsAWholeCycleAndExitsZero) {
  TempDir dir("e2e-once");
  const json config = testing::ReplayConfig(dir.path());
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  DaemonProcess daemon(config_path, dir / "daemon.log", {"--once", "--timeout", "120"});
  const auto status = daemon.Wait(150s);
  ASSERT_TRUE(status.has_value()) << daemon.Log();
  EXPECT_EQ(ExitCode(status), 0) << daemon.Log();
  EXPECT_THAT(daemon.Log(), ::testing::HasSubstr("activated"));
  EXPECT_THAT(daemon.Log(), ::testing::HasSubstr("held-out (leave one view out) RMS"));
  EXPECT_TRUE(fs::exists(dir / "state/active/calibration.json"));
}

// Issue 12, item 1: `status` in the failed state aborted the daemon (its status carried the
// reply's reserved key "error"). The repro: the paper method on a view that does not
// exist fails; status, calibctl status and the event stream must then be answered.
TEST(DaemonE2E, StatusInTheFailedStateIsAnsweredAndTheDaemonGoesOn) {
  TempDir dir("e2e-failed");
  json config = testing::ReplayConfig(dir.path());
  config["calibration"] = {{"method", "paper"}, {"paper_views", {50}}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  const std::string socket = config["control"]["socket"];
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(socket, 10s, &error);
  ASSERT_TRUE(client) << error << "\n" << daemon.Log();
  auto events = daemon.Connect(socket, 10s, &error);
  ASSERT_TRUE(events) << error;
  ASSERT_TRUE(Call(*events, "subscribe", {{"events", {"state"}}})["ok"]);
  ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
  const json capturing = WaitForStatus(
      *client, [](const json& s) { return s["capture"]["kept"].get<int>() >= 4; }, 60s);
  ASSERT_GE(capturing["capture"]["kept"].get<int>(), 4) << daemon.Log();
  ASSERT_TRUE(Call(*client, "calibrate")["ok"]);
  // Waits on the event stream, not by polling status (which is what used to kill it).
  std::vector<json> seen;
  const json failed = WaitForEvent(
      *events,
      [](const json& e) { return e["event"] == "state" && e["previous"] == "calibrating"; }, 60s,
      &seen);
  ASSERT_EQ(failed.value("state", ""), "failed") << failed.dump() << daemon.Log();
  const json event_failure = failed["status"].value("failure", json::object());
  EXPECT_THAT(event_failure.value("message", std::string()), ::testing::HasSubstr("50"))
      << failed.dump();

  const json status = Call(*client, "status");
  ASSERT_EQ(status.value("ok", false), true) << status.dump() << daemon.Log();
  EXPECT_EQ(status["state"], "failed");
  EXPECT_FALSE(status.contains("error")) << status.dump();
  const std::string message =
      status.value("failure", json::object()).value("message", std::string());
  EXPECT_THAT(message, ::testing::HasSubstr("50"));
  // calibctl prints it as before, as the status's error line.
  const testing::CommandOutput ctl = testing::RunShell(
      std::string(CALIBD_BINARY_DIR) + "/bin/calibctl --socket " + socket + " status");
  EXPECT_EQ(ctl.exit_code, 0) << ctl.output;
  EXPECT_THAT(ctl.output, ::testing::HasSubstr("\nerror      " + message + "\n"));
  // Still serving: another client, another status.
  auto other = daemon.Connect(socket, 10s, &error);
  ASSERT_TRUE(other) << error << "\n" << daemon.Log();
  EXPECT_TRUE(Call(*other, "status")["ok"]);
  EXPECT_FALSE(daemon.HasExited()) << daemon.Log();
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(30s)), 0) << daemon.Log();
}

// Issue 12, item 8: a replay frame replaced by a FIFO after the start hung acquisition in
// cv::imread, and SIGTERM waited for it forever. It is now an unreadable frame (counted in
// status with its reason), the stream goes on, and SIGTERM stops the daemon.
TEST(DaemonE2E, AFrameReplacedByAFifoNeitherStallsTheStreamNorShutdown) {
  TempDir dir("e2e-fifo");
  fs::create_directories(dir / "frames");
  for (int i = 0; i < 3; ++i) {
    cv::imwrite(dir / ("frames/frame" + std::to_string(i) + ".png"),
                cv::Mat(48, 64, CV_8UC1, cv::Scalar(40 * (i + 1))));
  }
  json config = testing::ReplayConfig(dir.path());
  config["camera"]["path"] = dir / "frames";
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  const std::string socket = config["control"]["socket"];
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(socket, 10s, &error);
  ASSERT_TRUE(client) << error << "\n" << daemon.Log();
  json status = WaitForStatus(
      *client, [](const json& s) { return s["camera"]["frames"].get<int>() >= 3; }, 60s);
  ASSERT_GE(status["camera"]["frames"].get<int>(), 3) << daemon.Log();
  const std::string fifo = dir / "frames/frame1.png";
  fs::remove(fifo);
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  // The FIFO is met on the next pass; after it, frames keep coming.
  status = WaitForStatus(
      *client, [](const json& s) { return s["camera"].value("unreadable", 0) >= 2; }, 60s);
  ASSERT_GE(status["camera"].value("unreadable", 0), 2) << status.dump() << daemon.Log();
  EXPECT_THAT(status["camera"].value("last_unreadable", std::string()),
              ::testing::HasSubstr("frame1.png: not a regular file (a FIFO)"));
  EXPECT_EQ(status["camera"]["state"], "streaming");
  const int frames = status["camera"]["frames"];
  status = WaitForStatus(
      *client, [&](const json& s) { return s["camera"]["frames"].get<int>() > frames + 2; }, 60s);
  EXPECT_GT(status["camera"]["frames"].get<int>(), frames + 2) << "the stream stalled";
  daemon.Signal(SIGTERM);
  const auto exit_status = daemon.Wait(60s);
  // On failure, release a reader blocked on the FIFO so that the test ends.
  if (!exit_status) {
    const int fd = ::open(fifo.c_str(), O_WRONLY | O_NONBLOCK);
    if (fd >= 0) ::close(fd);
  }
  ASSERT_TRUE(exit_status.has_value()) << "SIGTERM did not stop the daemon\n" << daemon.Log();
  EXPECT_EQ(ExitCode(exit_status), 0) << daemon.Log();
}

// Issue 12, item 11: a session that could not be saved was only logged. Status shows it
// (capture.session_save_error) until a save succeeds: the daemon retries once a second.
// Also item 13: the kept-view log line does not call the target a limit.
TEST(DaemonE2E, ASessionThatCannotBeSavedIsShownInStatusUntilASaveSucceeds) {
  TempDir dir("e2e-unsaved");
  const json config = testing::ReplayConfig(dir.path());
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  const std::string socket = config["control"]["socket"];
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(socket, 10s, &error);
  ASSERT_TRUE(client) << error << "\n" << daemon.Log();
  // A folder where session.json belongs: renaming the new session over it fails.
  fs::create_directories(dir / "state/session.json/in_the_way");
  ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
  json status = WaitForStatus(
      *client, [](const json& s) { return s["capture"].contains("session_save_error"); }, 60s);
  ASSERT_TRUE(status["capture"].contains("session_save_error")) << status.dump() << daemon.Log();
  EXPECT_THAT(status["capture"]["session_save_error"].get<std::string>(),
              ::testing::HasSubstr("session.json"));
  EXPECT_TRUE(status.value("ok", false));
  fs::remove_all(dir / "state/session.json");
  status = WaitForStatus(
      *client, [](const json& s) { return !s["capture"].contains("session_save_error"); }, 60s);
  EXPECT_FALSE(status["capture"].contains("session_save_error")) << status.dump();
  ASSERT_TRUE(fs::is_regular_file(dir / "state/session.json"));
  std::ifstream in(dir / "state/session.json");
  const json session = json::parse(in, nullptr, false);
  ASSERT_FALSE(session.is_discarded());
  EXPECT_GE(session["views"].size(), 1u);
  const std::string log = daemon.Log();
  EXPECT_THAT(log, ::testing::HasSubstr("1 view kept, 10 wanted"));
  EXPECT_THAT(log, ::testing::Not(::testing::HasSubstr(" of 10 (frame")));
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(30s)), 0) << daemon.Log();
}

// Issue 14's HTTP interface on the real daemon: the read commands answer as the socket does,
// an action needs the token from the file status names (0640), and the event stream carries
// the socket's events.
TEST(DaemonE2E, HttpAnswersAsTheSocketAndItsActionsNeedTheToken) {
  TempDir dir("e2e-http");
  json config = testing::ReplayConfig(dir.path());
  config["http"] = {{"listen", "127.0.0.1:0"}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();
  const json status = Call(*client, "status");
  ASSERT_TRUE(status.contains("http")) << status.dump();
  const std::string url = status["http"]["url"];
  const std::string token_file = status["http"]["token_file"];
  ASSERT_EQ(url.rfind("http://127.0.0.1:", 0), 0u) << url;
  const auto port = static_cast<uint16_t>(std::stoi(url.substr(17)));
  struct stat st {};
  ASSERT_EQ(::stat(token_file.c_str(), &st), 0) << token_file;
  EXPECT_EQ(st.st_mode & 0777, 0640u);
  std::string token;
  std::getline(std::ifstream(token_file), token);
  EXPECT_EQ(token.size(), 64u);

  testing::Response r = testing::Request(port, "GET", "/api/status");
  ASSERT_EQ(r.status, 200) << r.body;
  const json over_http = json::parse(r.body);
  EXPECT_EQ(over_http["state"], "idle");
  for (const auto& [key, value] : status.items()) {
    EXPECT_TRUE(over_http.contains(key)) << key << " missing over HTTP";
  }
  // The event stream, opened before the action.
  const int events = testing::Connect(port);
  ASSERT_GE(events, 0);
  ASSERT_TRUE(testing::SendAll(events, "GET /api/events HTTP/1.1\r\nHost: x\r\n\r\n"));
  testing::ReadUntil(events, [](const std::string& s) { return s.find("retry:") != s.npos; });

  r = testing::Request(port, "POST", "/api/start_capture");
  EXPECT_EQ(r.status, 403) << r.body;
  r = testing::Request(port, "POST", "/api/start_capture", "",
                       "Authorization: Bearer " + std::string(64, '0') + "\r\n");
  EXPECT_EQ(r.status, 403) << r.body;
  EXPECT_EQ(Call(*client, "status")["state"], "idle") << "a refused action changed the state";
  r = testing::Request(port, "POST", "/api/start_capture", "",
                       "Authorization: Bearer " + token + "\r\n");
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(json::parse(r.body)["state"], "capturing");
  const std::string got = testing::ReadUntil(
      events, [](const std::string& s) { return s.find("\"state\":\"capturing\"") != s.npos; });
  EXPECT_THAT(got, ::testing::HasSubstr("event: state\n"));
  ::close(events);
  // Calling an action twice in a row is refused as on the socket, with the socket's code.
  r = testing::Request(port, "POST", "/api/start_capture", "",
                       "Authorization: Bearer " + token + "\r\n");
  EXPECT_EQ(r.status, 409) << r.body;
  EXPECT_EQ(json::parse(r.body)["error"]["code"], "invalid_state");
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(10s)), 0) << daemon.Log();
}

// Issue 14: the operator's page in headless Chromium, driven over the DevTools protocol
// (tools/cdp_page.py): the status and the guidance appear, a button pressed with the token
// starts a capture, the bars move as views are kept, the same request without the token is
// refused, the live view shows the frames with their corners and the guidance and changes as
// the stream plays, and after `calibrate` the verdict and the parameters appear.
json RunPage(const std::string& url, const json& steps, const std::string& dir) {
  const std::string script = dir + "/steps.json";
  std::ofstream(script) << steps.dump();
  const std::string cmd = "timeout 120 python3 " + std::string(CALIBD_SOURCE_DIR) +
                          "/tools/cdp_page.py '" + url + "' " + script + " 2>&1";
  FILE* p = ::popen(cmd.c_str(), "r");
  if (p == nullptr) return json{{"ok", false}, {"error", "popen"}};
  std::string out;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof(buf), p)) > 0) out.append(buf, n);
  ::pclose(p);
  const json j = json::parse(out, nullptr, false);
  return j.is_object() ? j : json{{"ok", false}, {"error", out}};
}

TEST(DaemonE2E, OperatorPageInChromiumShowsTheCaptureAndItsButtonsNeedTheToken) {
  if (::access("/usr/bin/chromium", X_OK) != 0) {
    GTEST_SKIP() << "/usr/bin/chromium is not installed (Debian package chromium)";
  }
  TempDir dir("e2e-page");
  json config = testing::ReplayConfig(dir.path());
  config["http"] = {{"listen", "127.0.0.1:0"}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();
  const json status = Call(*client, "status");
  ASSERT_TRUE(status.contains("http") && status["http"].is_object()) << status.dump();
  const std::string url = status["http"]["url"];
  std::string token;
  std::getline(std::ifstream(status["http"]["token_file"].get<std::string>()), token);
  const auto port = static_cast<uint16_t>(std::stoi(url.substr(17)));

  // The page and its policy: only its own script and style run (the nonce of this response).
  const testing::Response page = testing::Request(port, "GET", "/");
  ASSERT_EQ(page.status, 200);
  const size_t at = page.headers.find("script-src 'nonce-");
  ASSERT_NE(at, std::string::npos) << page.headers;
  const std::string nonce = page.headers.substr(at + 18, 32);
  EXPECT_THAT(page.headers, ::testing::HasSubstr("default-src 'none'"));
  EXPECT_THAT(page.headers, ::testing::HasSubstr("Referrer-Policy: no-referrer"));
  EXPECT_THAT(page.body, ::testing::HasSubstr("<script nonce=\"" + nonce + "\">"));
  EXPECT_EQ(page.body.find("{{NONCE}}"), std::string::npos);
  EXPECT_EQ(page.body.find("http://"), std::string::npos)
      << "the page loads nothing from elsewhere";

  const auto text = [](const char* id) {
    return std::string("document.getElementById('") + id + "').textContent";
  };
  const std::string kept = "parseInt(document.querySelector('#bar-views .value').textContent)";
  const std::string width = "document.querySelector('#bar-views .fill').style.width";
  // A kept count and the bar's width, read together; the second waits for a count beyond the
  // first.
  const std::string first = "(() => { const k = " + kept + "; if (!(k >= 2)) return null; " +
                            "window.k1 = k; return k + ' ' + " + width + "; })()";
  const std::string second = "(() => { const k = " + kept +
                             "; if (!(k > window.k1)) return null; " + "return k + ' ' + " + width +
                             "; })()";
  const json steps = json::array({
      {{"wait", text("stream") + " === 'live' && " + text("state") + " !== 'connecting' && " +
                    text("state")}},
      {{"eval", "document.querySelector('button[data-cmd=start_capture]').disabled"}},
      {{"eval", "document.querySelector('button[data-cmd=start_capture]').click(), true"}},
      {{"wait", text("state") + " === 'capturing' && " + text("message")}},
      {{"wait", first}, {"timeout_s", 30}},
      {{"screenshot", dir / "capturing.png"}},
      // The page's own request without the token: refused.
      {{"eval", "fetch('/api/stop_capture', {method: 'POST'}).then(r => r.status)"}},
      {{"wait", second}, {"timeout_s", 30}},
      {{"eval", "document.querySelectorAll('#missing li').length"}},
      // The live view: a frame with its 88 corners, the board's outline, the missing regions
      // and the next pose; then it changes as the stream plays; and it is drawn.
      {{"wait",
        "(() => { const l = window.calibdLive; if (!l || l.corners.length !== 88 || "
        "!l.missing.length || !l.next_pose) return null; window.seq1 = l.seq; "
        "window.img1 = document.getElementById('view').toDataURL(); return JSON.stringify("
        "{width: l.width, height: l.height, outline: l.outline.length, state: l.state}); })()"},
       {"timeout_s", 30}},
      {{"wait",
        "window.calibdLive.seq >= window.seq1 + 3 && "
        "document.getElementById('view').toDataURL() !== window.img1 && window.calibdLive.frame"},
       {"timeout_s", 30}},
      {{"eval",
        "(() => { const c = document.getElementById('view'); const d = c.getContext('2d')"
        ".getImageData(0, 0, c.width, c.height).data; let lit = 0; for (let i = 0; i < d.length;"
        " i += 4 * 97) if (d[i] + d[i + 1] + d[i + 2] > 60) ++lit; return lit; })()"}},
      // On the canvas (the camera's frames are grey, so colour is the overlay): the first
      // missing region's centre is shaded orange, the first corner has its state's colour, and
      // the next pose's dashed target is drawn in cyan somewhere.
      {{"wait",
        "(() => { const c = document.getElementById('view'), g = c.getContext('2d'), "
        "l = window.calibdLive; if (!l.corners.length || !l.missing.length || !l.next_pose) "
        "return null; const at = (x, y) => g.getImageData(Math.round(x), Math.round(y), 1, "
        "1).data, m = l.missing[0], r = at((m.u0 + m.u1) / 2, (m.v0 + m.v1) / 2), k = "
        "at(l.corners[0][0], l.corners[0][1]), all = g.getImageData(0, 0, c.width, c.height)"
        ".data; let cyan = 0; for (let i = 0; i < all.length; i += 4) if (all[i + 2] - all[i] > "
        "100) ++cyan; return JSON.stringify({region: r[0] - r[2], corner: Math.max(Math.abs(k[0] "
        "- k[1]), Math.abs(k[1] - k[2]), Math.abs(k[0] - k[2])), cyan: cyan, state: l.state}); "
        "})()"},
       {"timeout_s", 30}},
      {{"screenshot", dir / "live.png"}},
      {{"eval", "document.querySelector('button[data-cmd=calibrate]').click(), true"}},
      {{"wait", text("verdict") + ".includes('RMS') && " + text("verdict")}, {"timeout_s", 60}},
      {{"wait",
        "document.querySelector('#params').textContent.includes('\u00b1') && "
        "document.querySelector('#params').textContent"},
       {"timeout_s", 30}},
      {{"screenshot", dir / "result.png"}},
  });
  const json run = RunPage(url + "?token=" + token, steps, dir.path());
  ASSERT_TRUE(run["ok"]) << run.dump(2);
  const json& r = run["results"];
  EXPECT_EQ(r[0], "idle");
  EXPECT_EQ(r[1], false) << "with the token the buttons are enabled";
  EXPECT_EQ(r[3], "Start capture: done");
  EXPECT_EQ(r[6], 403) << "an action without the token";
  // The views bar moves with the views kept (10 wanted: k views fill 10k %, full at 10 and
  // more: a loaded machine may keep more than 10 before the page is read).
  int k1 = 0, k2 = 0;
  double w1 = 0, w2 = 0;
  ASSERT_EQ(std::sscanf(r[4].get<std::string>().c_str(), "%d %lf%%", &k1, &w1), 2) << r[4];
  ASSERT_EQ(std::sscanf(r[7].get<std::string>().c_str(), "%d %lf%%", &k2, &w2), 2) << r[7];
  EXPECT_GT(k2, k1);
  EXPECT_NEAR(w1, std::min(100.0, 10.0 * k1), 1e-6);
  EXPECT_NEAR(w2, std::min(100.0, 10.0 * k2), 1e-6);
  EXPECT_GT(r[8].get<int>(), 0) << "the missing regions are listed";
  ASSERT_TRUE(r[9].is_string()) << "no live frame with the corners and the guidance: " << r[9];
  const json frame = json::parse(r[9].get<std::string>());
  EXPECT_EQ(frame["width"], 812) << "1624 px halved: at most 960";
  EXPECT_EQ(frame["height"], 617);
  EXPECT_EQ(frame["outline"], 4);
  EXPECT_GT(r[10].get<int>(), 0) << "the live view did not change as the stream played";
  EXPECT_GT(r[11].get<int>(), 100) << "the live view is not drawn";
  const json drawn = json::parse(r[12].get<std::string>());
  EXPECT_GT(drawn["region"].get<int>(), 20) << "the missing region is not shaded: " << drawn;
  EXPECT_GT(drawn["corner"].get<int>(), 20) << "the corner is not drawn: " << drawn;
  EXPECT_GT(drawn["cyan"].get<int>(), 50) << "the next pose's target is not drawn: " << drawn;
  EXPECT_THAT(r[15].get<std::string>(), ::testing::HasSubstr("RMS"));
  EXPECT_THAT(r[16].get<std::string>(), ::testing::HasSubstr("fx"));
  EXPECT_THAT(r[16].get<std::string>(), ::testing::HasSubstr("\u00b1"))
      << "the parameters with their uncertainty";
  EXPECT_TRUE(fs::exists(dir / "live.png"));
  EXPECT_TRUE(fs::exists(dir / "capturing.png"));
  EXPECT_TRUE(fs::exists(dir / "result.png"));
  // The refused stop_capture changed nothing; the button's calibrate did.
  const json after = Call(*client, "status");
  EXPECT_TRUE(after["state"] == "calibrating" || after["state"] == "done" ||
              after["state"] == "failed")
      << after["state"];

  // Without the token the page reads, and its buttons are off.
  const json read_only =
      RunPage(url,
              json::array({{{"wait", text("stream") + " === 'live' && " + text("state") +
                                         " !== 'connecting' && " + text("state")}},
                           {{"eval", "document.querySelector('button[data-cmd=reset]').disabled"}},
                           {{"eval", text("token-note")}}}),
              dir.path());
  ASSERT_TRUE(read_only["ok"]) << read_only.dump(2);
  EXPECT_EQ(read_only["results"][1], true);
  EXPECT_THAT(read_only["results"][2].get<std::string>(), ::testing::HasSubstr("read-only"));
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(10s)), 0) << daemon.Log();
}

// Issue 14's hostile HTTP input on the real daemon: a 10 MB header, garbage, a path outside
// the page and a thousand connections at once; the control socket answers meanwhile, and the
// HTTP server serves again once they are gone.
TEST(DaemonE2E, AFloodOfHttpConnectionsLeavesTheSocketAndThePageServing) {
  TempDir dir("e2e-http-flood");
  json config = testing::ReplayConfig(dir.path());
  config["http"] = {{"listen", "127.0.0.1:0"}, {"connection_timeout_s", 1}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();
  const std::string url = Call(*client, "status")["http"]["url"];
  const auto port = static_cast<uint16_t>(std::stoi(url.substr(17)));

  EXPECT_EQ(testing::Request(port, "GET", "/../../etc/passwd").status, 404);
  {
    const int fd = testing::Connect(port);
    ASSERT_GE(fd, 0);
    testing::SendAll(fd, "GET / HTTP/1.1\r\nHost: x\r\nX-Big: ");
    const std::string chunk(1 << 16, 'a');
    for (int i = 0; i < 160 && testing::SendAll(fd, chunk); ++i) {
    }
    const std::string got = testing::ReadUntil(fd, [](const std::string&) { return false; });
    EXPECT_EQ(got.rfind("HTTP/1.1 431", 0), 0u) << got.substr(0, 100);
    ::close(fd);
  }
  {
    const int fd = testing::Connect(port);
    ASSERT_GE(fd, 0);
    testing::SendAll(fd, "\x01\x02 garbage\r\n\r\n");
    const std::string got = testing::ReadUntil(fd, [](const std::string&) { return false; });
    EXPECT_EQ(got.rfind("HTTP/1.1 400", 0), 0u) << got.substr(0, 100);
    ::close(fd);
  }
  testing::RaiseDescriptorLimit();  // 1000 client sockets in this process
  std::vector<int> fds;
  for (int i = 0; i < 1000; ++i) {
    const int fd = testing::Connect(port);
    if (fd >= 0) fds.push_back(fd);
  }
  EXPECT_EQ(fds.size(), 1000u);
  // The control socket is served meanwhile, by its own thread.
  const json status = Call(*client, "status");
  EXPECT_EQ(status["ok"], true) << status.dump();
  EXPECT_EQ(Call(*client, "start_capture")["ok"], true);
  // The idle connections are dropped after connection_timeout_s; then HTTP serves again.
  int code = 0;
  for (int i = 0; i < 600 && code != 200; ++i) {
    code = testing::Request(port, "GET", "/api/status").status;
    if (code != 200) std::this_thread::sleep_for(100ms);
  }
  EXPECT_EQ(code, 200);
  for (const int fd : fds) ::close(fd);
  EXPECT_EQ(testing::Request(port, "GET", "/").status, 200);
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(10s)), 0) << daemon.Log();
}

}  // namespace
}  // namespace calibd
