// The Prometheus exposition (daemon/metrics.h) of hand-made statuses: names, types, units,
// values, label escaping, what a status without its optional parts gives; and Prometheus's
// own linter, `promtool check metrics` (Debian's prometheus package), finds nothing in the
// exposition of a full status (while it does find a known fault, so the check can fail).
#include "daemon/metrics.h"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/daemon/daemon_harness.h"
#include "tests/support/prometheus.h"

namespace calibd {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;
using namespace std::chrono_literals;

// Every member of the status set, as the daemon sets them in a daemon that has calibrated,
// saved and verified.
protocol::Status FullStatus() {
  protocol::Status s;
  s.state = "done";
  s.state_since = "2026-12-13T18:15:00.000Z";
  s.camera.emplace();
  s.camera->source = "aravis";
  s.camera->connected = true;
  s.camera->state = "streaming";
  s.camera->frames = 123456;
  s.camera->incomplete = 3;
  s.camera->skipped = 17;
  s.camera->underruns = 2;
  s.camera->unreadable = 1;
  s.camera->invalid = 4;
  s.camera->fps = 29.97;
  s.camera->latency = protocol::FrameLatency{300, 12.5, 40.0, 95.25, 123400, 1.5e6};
  s.capture.emplace();
  s.capture->kept = 14;
  s.capture->target = 10;
  s.capture->coverage = 0.83;
  s.capture->ready = true;
  s.capture->rejected = std::map<std::string, int>{{"moving", 50}};
  s.optimizer.emplace();
  s.optimizer->running = false;
  s.active =
      protocol::ActiveSummary{"20261213T181500.000Z", "2026-12-13T18:15:00.000Z", 0.0101, "pass"};
  s.history = 3;
  s.verification.emplace();
  s.verification->verdict = "drifted";
  s.verification->verified_at = "2026-12-13T19:00:00.250Z";
  s.verification->residual_ratio = 31.2;
  s.counters.emplace();
  s.counters->views_kept = 29;
  s.counters->views_rejected =
      std::map<std::string, uint64_t>{{"blurred", 5},    {"border", 0},   {"detection_failed", 1},
                                      {"duplicate", 60}, {"moving", 400}, {"no_board", 7}};
  s.counters->calibrations =
      std::map<std::string, uint64_t>{{"cancelled", 1}, {"fail", 1}, {"failed", 0}, {"pass", 2}};
  s.counters->activations = 2;
  s.counters->verifications =
      std::map<std::string, uint64_t>{{"degraded", 0}, {"drifted", 1}, {"ok", 5}, {"undecided", 1}};
  s.mqtt = protocol::MqttStatus{"broker.plant.local:1883", "calibd/cam0", true, 3, 812, 4, 0, 2, 1,
                                "connection lost"};
  return s;
}

MetricsContext At(const std::string& iso_time) {
  MetricsContext c;
  const double s = UnixSecondsOfIso(iso_time).value();
  c.now = std::chrono::system_clock::time_point(
      std::chrono::duration_cast<std::chrono::system_clock::duration>(
          std::chrono::duration<double>(s)));
  c.version = "0.1.0";
  return c;
}

// The TYPE of every family.
std::map<std::string, std::string> Types(const std::string& text) {
  std::map<std::string, std::string> types;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("# TYPE ", 0) != 0) continue;
    std::istringstream words(line.substr(7));
    std::string name, type;
    words >> name >> type;
    types[name] = type;
  }
  return types;
}

TEST(MetricsTest, EveryFamilyHasHelpAndTypeAndFollowsTheNamingRules) {
  const std::string text = PrometheusExposition(FullStatus(), At("2026-12-13T18:16:30.500Z"));
  ASSERT_FALSE(text.empty());
  EXPECT_EQ(text.back(), '\n');
  const auto types = Types(text);
  std::set<std::string> helped;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("# HELP ", 0) == 0) helped.insert(line.substr(7, line.find(' ', 7) - 7));
  }
  for (const auto& [name, type] : types) {
    EXPECT_EQ(name.rfind("calibd_", 0), 0u) << name;
    EXPECT_TRUE(helped.count(name)) << name << " has no HELP";
    EXPECT_EQ(type == "counter", name.size() > 6 && name.substr(name.size() - 6) == "_total")
        << name << " is a " << type << ": counters and only they end in _total";
    EXPECT_THAT(name, Not(HasSubstr("_ms"))) << "base units: seconds";
  }
  // Every sample belongs to a family whose TYPE came first.
  for (const auto& [sample, value] : testing::ExpositionSamples(text)) {
    std::string family = sample.substr(0, sample.find('{'));
    for (const char* suffix : {"_sum", "_count"}) {
      const std::string s = suffix;
      if (!types.count(family) && family.size() > s.size() &&
          family.substr(family.size() - s.size()) == s) {
        family = family.substr(0, family.size() - s.size());
      }
    }
    EXPECT_TRUE(types.count(family)) << sample << " has no TYPE";
  }
}

TEST(MetricsTest, TheValuesAreTheStatusesInBaseUnits) {
  const std::string text = PrometheusExposition(FullStatus(), At("2026-12-13T18:16:30.500Z"));
  const auto m = testing::ExpositionSamples(text);
  const auto types = Types(text);
  EXPECT_EQ(m.at("calibd_info{version=\"0.1.0\",source=\"aravis\"}"), 1);
  EXPECT_EQ(m.at("calibd_state{state=\"done\"}"), 1);
  EXPECT_EQ(m.at("calibd_state{state=\"idle\"}"), 0);
  EXPECT_EQ(m.at("calibd_state{state=\"verifying\"}"), 0);
  EXPECT_EQ(m.at("calibd_camera_connected"), 1);
  EXPECT_EQ(m.at("calibd_camera_frames_received_total"), 123456);
  EXPECT_EQ(m.at("calibd_camera_frames_incomplete_total"), 3);
  EXPECT_EQ(m.at("calibd_camera_frames_skipped_total"), 17);
  EXPECT_EQ(m.at("calibd_camera_frames_unreadable_total"), 1);
  EXPECT_EQ(m.at("calibd_camera_frames_invalid_total"), 4);
  EXPECT_EQ(m.at("calibd_camera_buffer_underruns_total"), 2);
  EXPECT_EQ(m.at("calibd_camera_frames_per_second"), 29.97);
  EXPECT_EQ(types.at("calibd_frame_processing_seconds"), "summary");
  EXPECT_EQ(m.at("calibd_frame_processing_seconds{quantile=\"0.5\"}"), 0.0125);
  EXPECT_EQ(m.at("calibd_frame_processing_seconds{quantile=\"0.99\"}"), 0.04);
  EXPECT_EQ(m.at("calibd_frame_processing_seconds{quantile=\"1\"}"), 0.09525);
  EXPECT_EQ(m.at("calibd_frame_processing_seconds_sum"), 1500.0);
  EXPECT_EQ(m.at("calibd_frame_processing_seconds_count"), 123400);
  // The daemon's totals, not the session's (capture.rejected says moving 50).
  EXPECT_EQ(m.at("calibd_capture_views_kept_total"), 29);
  EXPECT_EQ(m.at("calibd_capture_views_rejected_total{reason=\"moving\"}"), 400);
  EXPECT_EQ(m.at("calibd_capture_views_rejected_total{reason=\"border\"}"), 0);
  EXPECT_EQ(m.at("calibd_capture_session_views_kept"), 14);
  EXPECT_EQ(m.at("calibd_capture_session_views_target"), 10);
  EXPECT_EQ(m.at("calibd_capture_coverage_ratio"), 0.83);
  EXPECT_EQ(m.at("calibd_capture_ready"), 1);
  EXPECT_EQ(m.at("calibd_calibrations_total{outcome=\"pass\"}"), 2);
  EXPECT_EQ(m.at("calibd_calibrations_total{outcome=\"cancelled\"}"), 1);
  EXPECT_EQ(m.at("calibd_calibrations_total{outcome=\"failed\"}"), 0);
  EXPECT_EQ(m.at("calibd_activations_total"), 2);
  EXPECT_EQ(m.at("calibd_optimizer_running"), 0);
  EXPECT_EQ(m.at("calibd_history_calibrations"), 3);
  EXPECT_DOUBLE_EQ(m.at("calibd_active_calibration_age_seconds"), 90.5);
  EXPECT_EQ(m.at("calibd_active_calibration_rms_pixels"), 0.0101);
  EXPECT_EQ(m.at("calibd_verifications_total{verdict=\"ok\"}"), 5);
  EXPECT_EQ(m.at("calibd_verifications_total{verdict=\"undecided\"}"), 1);
  EXPECT_EQ(m.at("calibd_verification_verdict{verdict=\"drifted\"}"), 1);
  EXPECT_EQ(m.at("calibd_verification_verdict{verdict=\"ok\"}"), 0);
  EXPECT_EQ(m.at("calibd_verification_verdict{verdict=\"undecided\"}"), 0);
  EXPECT_EQ(m.at("calibd_verification_residual_ratio"), 31.2);
  EXPECT_DOUBLE_EQ(m.at("calibd_verification_timestamp_seconds"),
                   UnixSecondsOfIso("2026-12-13T19:00:00.250Z").value());
  EXPECT_EQ(m.at("calibd_mqtt_connected"), 1);
  EXPECT_EQ(m.at("calibd_mqtt_connects_total"), 3);
  EXPECT_EQ(m.at("calibd_mqtt_messages_published_total"), 812);
  EXPECT_EQ(m.at("calibd_mqtt_statuses_dropped_total"), 4);
  EXPECT_EQ(m.at("calibd_mqtt_events_dropped_total"), 0);
  EXPECT_EQ(m.at("calibd_mqtt_queued_messages"), 2);
  EXPECT_EQ(m.at("calibd_mqtt_commands_total"), 1);
}

TEST(MetricsTest, TheAgeFollowsTheClockGiven) {
  const auto a = testing::ExpositionSamples(
      PrometheusExposition(FullStatus(), At("2026-12-13T18:15:00.000Z")));
  EXPECT_EQ(a.at("calibd_active_calibration_age_seconds"), 0.0);
  const auto b = testing::ExpositionSamples(
      PrometheusExposition(FullStatus(), At("2026-12-14T18:15:00.000Z")));
  EXPECT_EQ(b.at("calibd_active_calibration_age_seconds"), 86400.0);
}

TEST(MetricsTest, AStatusWithoutItsOptionalPartsLeavesTheirMetricsOut) {
  protocol::Status s = FullStatus();
  s.camera->latency.reset();  // no frame processed yet
  s.active.reset();           // null: none active
  s.verification.reset();     // null: none yet
  s.mqtt.reset();             // no MQTT configured
  const std::string text = PrometheusExposition(s, At("2026-12-13T18:16:30.500Z"));
  EXPECT_THAT(text, Not(HasSubstr("calibd_frame_processing_seconds")));
  EXPECT_THAT(text, Not(HasSubstr("calibd_active_calibration")));
  EXPECT_THAT(text, Not(HasSubstr("calibd_verification_")));
  EXPECT_THAT(text, Not(HasSubstr("calibd_mqtt_")));
  // The counters of verifications stay (0 is a count, not a missing value).
  EXPECT_THAT(text, HasSubstr("calibd_verifications_total{verdict=\"ok\"} 5\n"));

  // A verification that could not decide: its verdict is undecided, no residual ratio.
  s.verification.emplace();
  s.verification->verified_at = "2026-12-13T19:00:00.000Z";
  const auto m =
      testing::ExpositionSamples(PrometheusExposition(s, At("2026-12-13T19:00:01.000Z")));
  EXPECT_EQ(m.at("calibd_verification_verdict{verdict=\"undecided\"}"), 1);
  EXPECT_EQ(m.at("calibd_verification_verdict{verdict=\"drifted\"}"), 0);
  EXPECT_EQ(m.count("calibd_verification_residual_ratio"), 0u);

  // An active calibration whose time cannot be read: no age (rather than a wrong one).
  s.active = protocol::ActiveSummary{"x", "", 0.0, std::nullopt};
  EXPECT_THAT(PrometheusExposition(s, At("2026-12-13T19:00:01.000Z")),
              Not(HasSubstr("calibd_active_calibration_age_seconds")));

  // Nothing at all (a peer that sent nothing readable): only the info gauge.
  const std::string empty = PrometheusExposition(protocol::Status{}, At("2026-12-13T19:00:01Z"));
  EXPECT_EQ(Types(empty), (std::map<std::string, std::string>{{"calibd_info", "gauge"}}));
  EXPECT_THAT(empty, HasSubstr("calibd_info{version=\"0.1.0\"} 1\n"));
}

TEST(MetricsTest, LabelValuesAreEscaped) {
  EXPECT_EQ(EscapeLabelValue("plain"), "plain");
  EXPECT_EQ(EscapeLabelValue("a\"b"), "a\\\"b");
  EXPECT_EQ(EscapeLabelValue("a\\b"), "a\\\\b");
  EXPECT_EQ(EscapeLabelValue("a\nb"), "a\\nb");
  EXPECT_EQ(EscapeLabelValue("\\\"\n"), "\\\\\\\"\\n");
  protocol::Status s = FullStatus();
  s.counters->views_rejected = std::map<std::string, uint64_t>{{"we\"ird\\re\nason", 3}};
  s.state = "a \"new\" state";  // a newer daemon's: its own 1 in the state set
  MetricsContext context = At("2026-12-13T18:16:30.500Z");
  context.version = "1.0\"-rc\\1";
  const std::string text = PrometheusExposition(s, context);
  EXPECT_THAT(text,
              HasSubstr("calibd_capture_views_rejected_total{reason=\"we\\\"ird\\\\re\\nason\"}"
                        " 3\n"));
  EXPECT_THAT(text, HasSubstr("calibd_info{version=\"1.0\\\"-rc\\\\1\",source=\"aravis\"} 1\n"));
  EXPECT_THAT(text, HasSubstr("calibd_state{state=\"a \\\"new\\\" state\"} 1\n"));
  EXPECT_THAT(text, HasSubstr("calibd_state{state=\"done\"} 0\n"));
}

TEST(MetricsTest, TimestampsOfTheStatusAreRead) {
  EXPECT_EQ(UnixSecondsOfIso("1970-01-01T00:00:00Z"), 0.0);
  EXPECT_EQ(UnixSecondsOfIso("2026-12-13T18:15:00.000Z"), 1797185700.0);
  EXPECT_DOUBLE_EQ(UnixSecondsOfIso("2026-12-13T18:15:00.123Z").value(), 1797185700.123);
  for (const char* bad :
       {"", "yesterday", "2026-12-13T18:15:00", "2026-12-13T18:15:00.Z", "2026-12-13 18:15:00Z",
        "2026-13-13T18:15:00Z", "2026-12-13T18:15:00Zx", "2026-12-13T18:15:00+01:00"}) {
    EXPECT_FALSE(UnixSecondsOfIso(bad).has_value()) << bad;
  }
}

TEST(MetricsPromtoolTest, TheExpositionOfAFullStatusHasNoFinding) {
  if (!testing::HavePromtool()) {
    GTEST_SKIP() << testing::kPromtool << " is not installed (Debian package prometheus)";
  }
  testing::TempDir dir("metrics-promtool");
  EXPECT_EQ(testing::PromtoolFindings(
                PrometheusExposition(FullStatus(), At("2026-12-13T18:16:30.500Z")), dir.path()),
            "");
  // Escaped labels parse too.
  protocol::Status odd = FullStatus();
  odd.counters->views_rejected = std::map<std::string, uint64_t>{{"we\"ird\\re\nason", 3}};
  EXPECT_EQ(testing::PromtoolFindings(PrometheusExposition(odd, At("2026-12-13T18:16:30.500Z")),
                                      dir.path()),
            "");
  // And the check can fail: a counter without _total, a value in milliseconds.
  EXPECT_THAT(
      testing::PromtoolFindings("# HELP calibd_frames Frames.\n# TYPE calibd_frames counter\n"
                                "calibd_frames 3\n",
                                dir.path()),
      HasSubstr("_total"));
  EXPECT_THAT(testing::PromtoolFindings(
                  "# HELP calibd_latency_milliseconds L.\n"
                  "# TYPE calibd_latency_milliseconds gauge\ncalibd_latency_milliseconds 3\n",
                  dir.path()),
              HasSubstr("base unit"));
}

}  // namespace
}  // namespace calibd
