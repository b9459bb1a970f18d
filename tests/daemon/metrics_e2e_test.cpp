// GET /metrics on the real `calibd run` (issue 15): the daemon on the bundled replay stream,
// through capture, calibrate, save and verify; then its exposition passes `promtool check
// metrics` and its counters equal the `status` reply's figures, read around it; a `reset`
// drops the session but no counter goes down; with MQTT on, the client's figures too.
#include <unistd.h>

#include <chrono>
#include <fstream>
#include <map>
#include <sstream>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "daemon/metrics.h"
#include "tests/daemon/daemon_harness.h"
#include "tests/support/http_client.h"
#include "tests/support/mqtt_broker.h"
#include "tests/support/prometheus.h"

namespace calibd {
namespace {

using nlohmann::json;
using testing::Call;
using testing::DaemonProcess;
using testing::TempDir;
using testing::WaitForStatus;
using namespace std::chrono_literals;

// A sample that must be there (a missing one fails the test, rather than reading as 0).
double At(const std::map<std::string, double>& samples, const std::string& key) {
  const auto it = samples.find(key);
  EXPECT_NE(it, samples.end()) << key << " is not exposed";
  return it == samples.end() ? -1.0 : it->second;
}

TEST(MetricsE2E, TheExpositionPassesPromtoolAndItsCountersMatchStatus) {
  TempDir dir("e2e-metrics");
  json config = testing::ReplayConfig(dir.path());
  config["http"] = {{"listen", "127.0.0.1:0"}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  std::string error;
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();
  const std::string url = Call(*client, "status")["http"]["url"];
  ASSERT_EQ(url.rfind("http://127.0.0.1:", 0), 0u) << url;
  const auto port = static_cast<uint16_t>(std::stoi(url.substr(17)));

  // Capture a pass of the stream (120 frames; one view per held pose), calibrate, save, and
  // verify the saved calibration.
  ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
  json status = WaitForStatus(
      *client, [](const json& s) { return s["capture"]["frames_seen"].get<int>() >= 130; }, 60s);
  ASSERT_GE(status["capture"]["kept"].get<int>(), 10) << status.dump(2);
  ASSERT_TRUE(Call(*client, "calibrate")["ok"]);
  status = WaitForStatus(
      *client, [](const json& s) { return s["state"] == "done" || s["state"] == "failed"; }, 120s);
  ASSERT_EQ(status["state"], "done") << daemon.Log();
  const json saved = Call(*client, "save");
  ASSERT_TRUE(saved["ok"]) << saved.dump();
  ASSERT_TRUE(Call(*client, "verify")["ok"]);
  status = WaitForStatus(
      *client, [](const json& s) { return s["state"] == "done" && !s["verification"].is_null(); },
      60s);
  ASSERT_FALSE(status["verification"].is_null()) << daemon.Log();

  // Status, metrics, status: frames keep arriving, so the frame counters are between the two
  // statuses; the rest is still once the capture stopped.
  const json before = Call(*client, "status");
  const testing::Response r = testing::Request(port, "GET", "/metrics");
  const json after = Call(*client, "status");
  ASSERT_EQ(r.status, 200) << r.headers << r.body;
  EXPECT_THAT(r.headers,
              ::testing::HasSubstr(std::string("Content-Type: ") + kPrometheusContentType));
  const bool have_promtool = testing::HavePromtool();
  if (have_promtool) {
    EXPECT_EQ(testing::PromtoolFindings(r.body, dir.path()), "") << r.body;
  }

  const auto m = testing::ExpositionSamples(r.body);
  auto between = [&](const std::string& key, const json& low, const json& high) {
    const double v = At(m, key);
    EXPECT_GE(v, low.get<double>()) << key;
    EXPECT_LE(v, high.get<double>()) << key;
  };
  between("calibd_camera_frames_received_total", before["camera"]["frames"],
          after["camera"]["frames"]);
  between("calibd_camera_frames_skipped_total", before["camera"]["skipped"],
          after["camera"]["skipped"]);
  between("calibd_camera_frames_incomplete_total", before["camera"]["incomplete"],
          after["camera"]["incomplete"]);
  between("calibd_frame_processing_seconds_count", before["camera"]["latency"]["frames"],
          after["camera"]["latency"]["frames"]);
  const json& counters = after["counters"];
  EXPECT_EQ(before["counters"], counters) << "a counter moved with the capture stopped";
  EXPECT_EQ(At(m, "calibd_capture_views_kept_total"), counters["views_kept"].get<double>());
  // One session from an empty state directory: the daemon's totals are the session's.
  EXPECT_EQ(counters["views_kept"], after["capture"]["kept"]);
  for (const auto& [reason, count] : counters["views_rejected"].items()) {
    EXPECT_EQ(At(m, "calibd_capture_views_rejected_total{reason=\"" + reason + "\"}"),
              count.get<double>())
        << reason;
    EXPECT_EQ(count, after["capture"]["rejected"][reason]) << reason;
  }
  EXPECT_GT(counters["views_rejected"]["moving"].get<int>(), 0) << "the stream moves between poses";
  for (const auto& [outcome, count] : counters["calibrations"].items()) {
    EXPECT_EQ(At(m, "calibd_calibrations_total{outcome=\"" + outcome + "\"}"), count.get<double>())
        << outcome;
  }
  EXPECT_EQ(counters["calibrations"]["pass"], 1) << "the bundled set passes its gate";
  EXPECT_EQ(At(m, "calibd_activations_total"), 1.0);
  EXPECT_EQ(counters["activations"], 1);
  const std::string verdict = after["verification"]["verdict"];
  EXPECT_EQ(counters["verifications"][verdict], 1);
  EXPECT_EQ(At(m, "calibd_verifications_total{verdict=\"" + verdict + "\"}"), 1.0);
  EXPECT_EQ(At(m, "calibd_verification_verdict{verdict=\"" + verdict + "\"}"), 1.0);
  EXPECT_EQ(At(m, "calibd_verification_residual_ratio"),
            after["verification"]["residual_ratio"].get<double>());
  EXPECT_EQ(At(m, "calibd_state{state=\"done\"}"), 1.0);
  EXPECT_EQ(At(m, "calibd_state{state=\"capturing\"}"), 0.0);
  EXPECT_EQ(At(m, "calibd_camera_connected"), 1.0);
  EXPECT_EQ(At(m, "calibd_optimizer_running"), 0.0);
  EXPECT_GE(At(m, "calibd_active_calibration_age_seconds"), 0.0);
  EXPECT_EQ(At(m, "calibd_active_calibration_rms_pixels"), after["active"]["rms_px"].get<double>());
  EXPECT_GT(At(m, "calibd_frame_processing_seconds{quantile=\"1\"}"), 0.0);

  // reset: the session starts again, the totals stay.
  ASSERT_TRUE(Call(*client, "reset")["ok"]);
  const auto reset = testing::ExpositionSamples(testing::Request(port, "GET", "/metrics").body);
  EXPECT_EQ(At(reset, "calibd_capture_session_views_kept"), 0.0);
  EXPECT_EQ(At(reset, "calibd_capture_views_kept_total"), counters["views_kept"].get<double>());
  EXPECT_EQ(At(reset, "calibd_calibrations_total{outcome=\"pass\"}"), 1.0);
  EXPECT_GE(At(reset, "calibd_camera_frames_received_total"),
            At(m, "calibd_camera_frames_received_total"));

  // Read-only: anything but GET is not served, and nothing asks for the token.
  EXPECT_EQ(testing::Request(port, "POST", "/metrics").status, 404);
  daemon.Signal(SIGTERM);
  EXPECT_EQ(testing::ExitCode(daemon.Wait(10s)), 0) << daemon.Log();
  if (!have_promtool) {
    GTEST_SKIP() << testing::kPromtool
                 << " is not installed (Debian package prometheus): the counters "
                 << "were checked, the exposition was not linted";
  }
}

// With MQTT on (a real Mosquitto on a free loopback port): the client's figures are exposed,
// its counters between the statuses read around the scrape, and the scrape still lints.
TEST(MetricsE2E, TheMqttClientsFiguresAreExposedWhenItRuns) {
  TempDir dir("e2e-metrics-mqtt");
  testing::MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;
  json config = testing::ReplayConfig(dir.path());
  config["http"] = {{"listen", "127.0.0.1:0"}};
  config["mqtt"] = {{"host", "127.0.0.1"},
                    {"port", broker.port()},
                    {"topic_prefix", "test/metrics"},
                    {"status_every_s", 1}};
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();
  const std::string url = Call(*client, "status")["http"]["url"];
  const auto port = static_cast<uint16_t>(std::stoi(url.substr(17)));
  // Connected, and a periodic status published since.
  json status = WaitForStatus(
      *client,
      [](const json& s) {
        return s.contains("mqtt") && s["mqtt"]["connected"] == true &&
               s["mqtt"]["published"].get<int>() > 0;
      },
      30s);
  ASSERT_EQ(status["mqtt"]["connected"], true) << status.dump(2) << daemon.Log();

  const json before = Call(*client, "status");
  const testing::Response r = testing::Request(port, "GET", "/metrics");
  const json after = Call(*client, "status");
  ASSERT_EQ(r.status, 200) << r.body;
  const auto m = testing::ExpositionSamples(r.body);
  EXPECT_EQ(At(m, "calibd_mqtt_connected"), 1.0);
  for (const auto& [metric, key] :
       std::map<std::string, std::string>{{"calibd_mqtt_connects_total", "connects"},
                                          {"calibd_mqtt_messages_published_total", "published"},
                                          {"calibd_mqtt_statuses_dropped_total", "status_dropped"},
                                          {"calibd_mqtt_events_dropped_total", "events_dropped"},
                                          {"calibd_mqtt_commands_total", "commands"}}) {
    const double v = At(m, metric);
    EXPECT_GE(v, before["mqtt"][key].get<double>()) << metric;
    EXPECT_LE(v, after["mqtt"][key].get<double>()) << metric;
  }
  EXPECT_GE(At(m, "calibd_mqtt_queued_messages"), 0.0);
  if (testing::HavePromtool()) {
    EXPECT_EQ(testing::PromtoolFindings(r.body, dir.path()), "") << r.body;
  }
  daemon.Signal(SIGTERM);
  EXPECT_EQ(testing::ExitCode(daemon.Wait(10s)), 0) << daemon.Log();
}

}  // namespace
}  // namespace calibd
