// End to end on a GigE Vision camera: `calibd run` with the Aravis source streams real GVSP
// frames from Aravis's fake camera (served by this test process on 127.0.0.1, showing the
// bundled board views, each held still for a second), and is driven through its socket:
// capture, calibrate, save, restart, and the active calibration is still there.
#include <chrono>
#include <filesystem>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "drivers/fake_gige_camera.h"
#include "tests/daemon/daemon_harness.h"

namespace calibd {
namespace {

using nlohmann::json;
using testing::Call;
using testing::DaemonProcess;
using testing::ExitCode;
using testing::TempDir;
using testing::WaitForStatus;
using namespace std::chrono_literals;
namespace fs = std::filesystem;

TEST(DaemonFakeCamera, CaptureCalibrateSaveRestartOverGigEVision) {
  // The bundled views, each for 30 consecutive frames (1 s at 30 fps): held poses.
  std::vector<cv::Mat> served;
  for (int v = 0; v < 10; ++v) {
    char name[64];
    std::snprintf(name, sizeof(name), "%s/replay_data/manta_seed15/view%02d.png", CALIBD_SOURCE_DIR,
                  v);
    const cv::Mat image = cv::imread(name, cv::IMREAD_GRAYSCALE);
    ASSERT_FALSE(image.empty()) << name;
    for (int k = 0; k < 30; ++k) served.push_back(image);
  }
  FakeGigeCamera fake;
  fake.SetImages(served);
  ASSERT_TRUE(fake.Plug().ok());

  TempDir dir("e2e-gige");
  json config = testing::ReplayConfig(dir.path());
  config["camera"] = {{"source", "aravis"}, {"id", "127.0.0.1"},       {"width", 1624},
                      {"height", 1234},     {"pixel_format", "Mono8"}, {"fps", 30}};
  // Six views are enough for this test; the default gate asks for ten before a calibration
  // may become active.
  config["calibration"]["gate"] = {{"min_views", 6}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  const std::string socket = config["control"]["socket"];
  std::string error;
  std::string active_id;
  {
    DaemonProcess daemon(config_path, dir / "daemon1.log");
    auto client = daemon.Connect(socket, 20s, &error);
    ASSERT_TRUE(client) << error << "\n" << daemon.Log();
    json status = WaitForStatus(
        *client, [](const json& s) { return s["camera"]["connected"] == true; }, 30s);
    ASSERT_TRUE(status["camera"]["connected"]) << status.dump(2) << daemon.Log();
    EXPECT_EQ(status["camera"]["source"], "aravis");

    ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
    status = WaitForStatus(
        *client, [](const json& s) { return s["capture"]["kept"].get<int>() >= 6; }, 60s);
    ASSERT_GE(status["capture"]["kept"].get<int>(), 6) << status.dump(2) << daemon.Log();
    EXPECT_GT(status["camera"]["frames"].get<int>(), 0);

    ASSERT_TRUE(Call(*client, "calibrate")["ok"]);
    status = WaitForStatus(
        *client, [](const json& s) { return s["state"] == "done" || s["state"] == "failed"; },
        120s);
    ASSERT_EQ(status["state"], "done") << status.dump(2) << daemon.Log();
    EXPECT_LT(status["result"]["rms_px"].get<double>(), 0.05);
    EXPECT_EQ(status["result"]["verdict"], "pass") << status.dump(2);
    const json saved = Call(*client, "save");
    ASSERT_TRUE(saved["ok"]) << saved.dump();
    active_id = saved["active"]["id"];
    daemon.Signal(SIGTERM);
    EXPECT_EQ(ExitCode(daemon.Wait(10s)), 0) << daemon.Log();
  }
  DaemonProcess daemon(config_path, dir / "daemon2.log");
  auto client = daemon.Connect(socket, 20s, &error);
  ASSERT_TRUE(client) << error << "\n" << daemon.Log();
  const json status = Call(*client, "status");
  EXPECT_EQ(status["active"]["id"], active_id);
  EXPECT_EQ(status["history"], 1);
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(10s)), 0) << daemon.Log();
}

}  // namespace
}  // namespace calibd
