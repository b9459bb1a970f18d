// The MQTT payloads: every one names its schema, instance and time, and carries what the
// README says it does.
#include "daemon/mqtt_telemetry.h"

#include <gtest/gtest.h>

#include <string>

#include <nlohmann/json.hpp>

namespace calibd {
namespace {

using nlohmann::json;

void ExpectEnvelope(const json& j, const std::string& schema) {
  EXPECT_EQ(j.value("schema", ""), schema) << j.dump();
  EXPECT_EQ(j.value("instance", ""), "cam0") << j.dump();
  EXPECT_EQ(j.value("time", ""), "2026-12-21T10:00:00.000Z") << j.dump();
}

constexpr const char* kTime = "2026-12-21T10:00:00.000Z";

TEST(MqttTelemetryTest, StateCarriesTheStateWhyAndTheCapture) {
  protocol::Status s;
  s.state = "capturing";
  s.state_since = "2026-12-21T09:59:00.000Z";
  s.camera.emplace();
  s.camera->connected = true;
  s.capture.emplace();
  s.capture->kept = 4;
  s.capture->target = 15;
  s.capture->ready = false;
  const json j = MqttStatePayload(s, "idle", "start_capture", "cam0", kTime);
  ExpectEnvelope(j, "calibd.mqtt.state/1");
  EXPECT_EQ(j["state"], "capturing");
  EXPECT_EQ(j["since"], "2026-12-21T09:59:00.000Z");
  EXPECT_EQ(j["previous"], "idle");
  EXPECT_EQ(j["reason"], "start_capture");
  EXPECT_EQ(j["camera_connected"], true);
  EXPECT_EQ(j["views_kept"], 4);
  EXPECT_EQ(j["views_target"], 15);
  EXPECT_TRUE(j["active_id"].is_null());
  EXPECT_FALSE(j.contains("failure"));

  s.state = "failed";
  s.failure = protocol::Failure{"too few views"};
  s.active = protocol::ActiveSummary{"20261221T095000.000Z", "x", 0.1, "pass"};
  const json f = MqttStatePayload(s, "calibrating", "too few views", "cam0", kTime);
  EXPECT_EQ(f["failure"], "too few views");
  EXPECT_EQ(f["active_id"], "20261221T095000.000Z");
}

TEST(MqttTelemetryTest, StatusIsTheWholeStatusBesideTheEnvelope) {
  const json status = {{"state", "idle"}, {"camera", {{"fps", 30.0}}}, {"history", 2}};
  const json j = MqttStatusPayload(status, "cam0", kTime);
  ExpectEnvelope(j, "calibd.mqtt.status/1");
  EXPECT_EQ(j["state"], "idle");
  EXPECT_EQ(j["camera"]["fps"], 30.0);
  EXPECT_EQ(j["history"], 2);
  // A status key that clashed with the envelope would not replace it.
  const json clash = MqttStatusPayload({{"schema", "x"}}, "cam0", kTime);
  EXPECT_EQ(clash["schema"], "calibd.mqtt.status/1");
}

TEST(MqttTelemetryTest, ActiveHasTheFiguresAndTheParametersWithTheirStd) {
  protocol::ResultSummary r;
  r.method = "hybrid";
  r.rms_px = 0.12;
  r.held_out_rms_px = 0.14;
  r.verdict = "pass";
  r.views = 15;
  r.finished_at = "2026-12-21T09:49:00.000Z";
  // opencv5's ten, in core's packed order.
  const double values[] = {2400.0, 2401.0, 0.0, 812.0, 617.0, -0.1, 0.2, 0.0, 0.0, 0.0};
  const double stds[] = {1.5, 1.4, 0.0, 0.8, 0.7, 0.001, 0.01, 0.0, 0.0, 0.0};
  r.intrinsics.emplace();
  r.intrinsics_std.emplace();
  for (int i = 0; i < 10; ++i) {
    (*r.intrinsics).*protocol::kIntrinsicsFields[i].member = values[i];
    (*r.intrinsics_std).*protocol::kIntrinsicsFields[i].member = stds[i];
  }
  const json j =
      MqttActivePayload("20261221T095000.000Z", "2026-12-21T09:50:00.000Z", &r, "cam0", kTime);
  ExpectEnvelope(j, "calibd.mqtt.active/1");
  EXPECT_EQ(j["id"], "20261221T095000.000Z");
  EXPECT_EQ(j["activated_at"], "2026-12-21T09:50:00.000Z");
  EXPECT_EQ(j["method"], "hybrid");
  EXPECT_DOUBLE_EQ(j["rms_px"].get<double>(), 0.12);
  EXPECT_DOUBLE_EQ(j["held_out_rms_px"].get<double>(), 0.14);
  EXPECT_EQ(j["verdict"], "pass");
  EXPECT_EQ(j["views"], 15);
  EXPECT_DOUBLE_EQ(j["intrinsics"]["fx"].get<double>(), 2400.0);
  EXPECT_DOUBLE_EQ(j["intrinsics_std"]["fx"].get<double>(), 1.5);
  EXPECT_DOUBLE_EQ(j["intrinsics_std"]["cy"].get<double>(), 0.7);

  // Not validated: the held-out error is null, not 0.
  r.held_out_rms_px.reset();
  EXPECT_TRUE(MqttActivePayload("i", "t", &r, "cam0", kTime)["held_out_rms_px"].is_null());

  const json none = MqttActivePayload("", "", nullptr, "cam0", kTime);
  ExpectEnvelope(none, "calibd.mqtt.active/1");
  EXPECT_TRUE(none["id"].is_null());
  EXPECT_FALSE(none.contains("rms_px"));
}

TEST(MqttTelemetryTest, VerificationCarriesTheVerdictAndFiguresOrNullBeforeTheFirst) {
  protocol::VerificationSummary v;
  v.verdict = "drifted";
  v.verified_at = "2026-12-21T09:55:00.000Z";
  v.calibration_id = "20261221T095000.000Z";
  v.reasons = std::vector<std::string>{"residual ratio 3.1 > 2"};
  v.residual_ratio = 3.1;
  v.residual_rms_px = 0.4;
  const json j = MqttVerificationPayload(&v, "cam0", kTime);
  ExpectEnvelope(j, "calibd.mqtt.verification/1");
  EXPECT_EQ(j["verdict"], "drifted");
  EXPECT_DOUBLE_EQ(j["residual_ratio"].get<double>(), 3.1);
  EXPECT_EQ(j["reasons"][0], "residual ratio 3.1 > 2");
  EXPECT_EQ(j["calibration_id"], "20261221T095000.000Z");

  const json none = MqttVerificationPayload(nullptr, "cam0", kTime);
  ExpectEnvelope(none, "calibd.mqtt.verification/1");
  EXPECT_TRUE(none["verdict"].is_null());
}

}  // namespace
}  // namespace calibd
