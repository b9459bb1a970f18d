// `calibd run` publishing to a real Mosquitto broker (Debian's `mosquitto`) on a free loopback
// port while it captures, calibrates, saves and verifies the bundled replay stream: every
// topic with its schema, the last will on kill -9, a broker restarted mid-capture, a broker
// absent at start, one that never reads, and a bad mqtt section refused with exit 78.
#include <gtest/gtest.h>
#include <signal.h>

#include <chrono>
#include <fstream>
#include <map>
#include <set>
#include <string>

#include <nlohmann/json.hpp>

#include "tests/daemon/daemon_harness.h"
#include "tests/support/mqtt_broker.h"

namespace calibd {
namespace {

using nlohmann::json;
using namespace std::chrono_literals;
using testing::Call;
using testing::DaemonProcess;
using testing::ExitCode;
using testing::MosquittoBroker;
using testing::MqttMessage;
using testing::MqttSubscriber;
using testing::TempDir;
using testing::WaitForStatus;

constexpr int kKeepaliveS = 5;

json MqttConfig(const std::string& dir, int port, const std::string& prefix) {
  json config = testing::ReplayConfig(dir);
  // LM: the calibration is not what these tests are about.
  config["calibration"] = {{"method", "lm"}};
  config["verify"] = {{"views", 3}};
  config["mqtt"] = {{"host", "127.0.0.1"},        {"port", port},        {"topic_prefix", prefix},
                    {"keepalive_s", kKeepaliveS}, {"status_every_s", 1}, {"qos", 1}};
  return config;
}

json Payload(const MqttMessage& m) { return json::parse(m.payload, nullptr, false); }

// The newest message on `topic` whose payload satisfies `pred`, waiting up to `timeout`.
std::optional<json> WaitForPayload(MqttSubscriber& sub, const std::string& topic,
                                   const std::function<bool(const json&)>& pred,
                                   std::chrono::milliseconds timeout, size_t from = 0) {
  auto m = sub.WaitFor(
      [&](const MqttMessage& m) {
        if (m.topic != topic) return false;
        const json j = Payload(m);
        return j.is_object() && pred(j);
      },
      timeout, from);
  if (!m) return std::nullopt;
  return Payload(*m);
}

bool Any(const json&) { return true; }

void CaptureUntilReady(ControlClient& client) {
  ASSERT_TRUE(Call(client, "start_capture")["ok"]);
  const json status = WaitForStatus(
      client, [](const json& s) { return s["capture"]["frames_seen"].get<int>() >= 130; }, 90s);
  ASSERT_GE(status["capture"]["kept"].get<int>(), 10) << status.dump(2);
}

void CalibrateAndSave(ControlClient& client, DaemonProcess& daemon) {
  ASSERT_TRUE(Call(client, "calibrate")["ok"]);
  const json status = WaitForStatus(
      client, [](const json& s) { return s["state"] == "done" || s["state"] == "failed"; }, 120s);
  ASSERT_EQ(status["state"], "done") << daemon.Log();
  ASSERT_TRUE(Call(client, "save")["ok"]) << daemon.Log();
}

TEST(MqttE2E, EveryTopicArrivesWithItsSchemaAndKillNineLeavesItOffline) {
  TempDir dir("mqtt-e2e");
  MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;
  const std::string prefix = "plant/line3/cam0";
  json config = MqttConfig(dir.path(), broker.port(), prefix);
  config["mqtt"]["commands"] = true;
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  MqttSubscriber sub(broker.port(), prefix + "/#");
  ASSERT_TRUE(sub.WaitSubscribed(1, 20s));

  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();

  // At start: online, and every retained topic set (none active, no verification yet).
  ASSERT_TRUE(WaitForPayload(
      sub, prefix + "/availability", [](const json& j) { return j["state"] == "online"; }, 20s))
      << daemon.Log() << broker.ReadLog();
  auto state = WaitForPayload(sub, prefix + "/state", Any, 20s);
  ASSERT_TRUE(state);
  EXPECT_EQ((*state)["state"], "idle");
  auto active = WaitForPayload(sub, prefix + "/active", Any, 20s);
  ASSERT_TRUE(active);
  EXPECT_TRUE((*active)["id"].is_null());
  auto verification = WaitForPayload(sub, prefix + "/verification", Any, 20s);
  ASSERT_TRUE(verification);
  EXPECT_TRUE((*verification)["verdict"].is_null());

  // A command over MQTT gets the socket's reply.
  sub.Publish(prefix + "/cmd", R"({"id": 41, "cmd": "status"})");
  auto reply = WaitForPayload(
      sub, prefix + "/reply", [](const json& j) { return j["id"] == 41; }, 20s);
  ASSERT_TRUE(reply) << daemon.Log();
  EXPECT_EQ((*reply)["ok"], true);
  EXPECT_EQ((*reply)["state"], "idle");

  CaptureUntilReady(*client);
  ASSERT_TRUE(WaitForPayload(
      sub, prefix + "/state",
      [](const json& j) { return j["state"] == "capturing" && j["reason"] == "start_capture"; },
      20s));
  auto status = WaitForPayload(
      sub, prefix + "/status", [](const json& j) { return j["state"] == "capturing"; }, 20s);
  ASSERT_TRUE(status);
  EXPECT_TRUE((*status)["camera"]["connected"]);

  CalibrateAndSave(*client, daemon);
  auto result = WaitForPayload(sub, prefix + "/event/result", Any, 20s);
  ASSERT_TRUE(result) << daemon.Log();
  EXPECT_GT((*result)["result"]["rms_px"].get<double>(), 0.0);
  auto activation = WaitForPayload(sub, prefix + "/event/activation", Any, 20s);
  ASSERT_TRUE(activation) << daemon.Log();
  const std::string id = (*activation)["id"];
  const json st = Call(*client, "status");
  EXPECT_EQ(st["active"]["id"], id);
  active = WaitForPayload(
      sub, prefix + "/active", [&](const json& j) { return j["id"] == id; }, 20s);
  ASSERT_TRUE(active);
  EXPECT_EQ((*active)["method"], "lm");
  EXPECT_DOUBLE_EQ((*active)["rms_px"].get<double>(), st["active"]["rms_px"].get<double>());
  EXPECT_TRUE((*active)["held_out_rms_px"].is_number()) << active->dump(2);
  EXPECT_EQ((*active)["verdict"], "pass");
  EXPECT_GT((*active)["intrinsics"]["fx"].get<double>(), 1000.0);
  EXPECT_GT((*active)["intrinsics_std"]["fx"].get<double>(), 0.0);
  EXPECT_LT((*active)["intrinsics_std"]["fx"].get<double>(), 50.0);

  ASSERT_TRUE(Call(*client, "verify")["ok"]);
  auto drift = WaitForPayload(sub, prefix + "/event/drift", Any, 120s);
  ASSERT_TRUE(drift) << daemon.Log();
  EXPECT_EQ((*drift)["calibration_id"], id);
  verification = WaitForPayload(
      sub, prefix + "/verification", [](const json& j) { return !j["verdict"].is_null(); }, 20s);
  ASSERT_TRUE(verification);
  EXPECT_EQ((*verification)["verdict"], (*drift)["verdict"]);
  EXPECT_EQ((*verification)["verdict"], "ok") << verification->dump(2);

  // Every message has its schema, named after its topic; the retained ones are retained.
  const std::map<std::string, std::string> schemas = {
      {"availability", "calibd.mqtt.availability/1"},
      {"state", "calibd.mqtt.state/1"},
      {"status", "calibd.mqtt.status/1"},
      {"active", "calibd.mqtt.active/1"},
      {"verification", "calibd.mqtt.verification/1"},
      {"event/drift", "calibd.mqtt.event.drift/1"},
      {"event/result", "calibd.mqtt.event.result/1"},
      {"event/activation", "calibd.mqtt.event.activation/1"}};
  std::set<std::string> seen;
  for (const MqttMessage& m : sub.Messages()) {
    const std::string subtopic = m.topic.substr(prefix.size() + 1);
    if (subtopic == "cmd" || subtopic == "reply") continue;
    const json j = Payload(m);
    ASSERT_TRUE(schemas.count(subtopic)) << "unexpected topic " << m.topic;
    EXPECT_EQ(j.value("schema", ""), schemas.at(subtopic)) << m.topic << " " << m.payload;
    EXPECT_EQ(j.value("instance", ""), "config") << m.payload;
    EXPECT_FALSE(j.value("time", "").empty()) << m.payload;
    seen.insert(subtopic);
  }
  EXPECT_EQ(seen.size(), schemas.size());

  // The daemon's own figures.
  const json mqtt = Call(*client, "status")["mqtt"];
  EXPECT_EQ(mqtt["connected"], true) << mqtt.dump();
  EXPECT_EQ(mqtt["connects"], 1);
  EXPECT_EQ(mqtt["topic_prefix"], prefix);
  EXPECT_GT(mqtt["published"].get<int>(), 8);
  EXPECT_EQ(mqtt["events_dropped"], 0);
  EXPECT_GE(mqtt["commands"].get<int>(), 1);

  // kill -9: no goodbye; the broker publishes the will.
  const size_t before = sub.Count();
  const auto killed = std::chrono::steady_clock::now();
  daemon.Signal(SIGKILL);
  auto offline = WaitForPayload(
      sub, prefix + "/availability", [](const json& j) { return j["state"] == "offline"; },
      std::chrono::milliseconds(kKeepaliveS * 1500), before);
  ASSERT_TRUE(offline) << "no offline within 1.5 keep-alives of kill -9\n" << broker.ReadLog();
  const double after_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - killed).count();
  std::printf("offline %.3f s after kill -9 (keep-alive %d s)\n", after_s, kKeepaliveS);
  // A new subscriber sees the will retained.
  MqttSubscriber late(broker.port(), prefix + "/availability");
  ASSERT_TRUE(WaitForPayload(
      late, prefix + "/availability", [](const json& j) { return j["state"] == "offline"; }, 20s));
}

TEST(MqttE2E, ABrokerRestartedMidCaptureGetsItsRetainedMessagesBack) {
  TempDir dir("mqtt-e2e-restart");
  MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;
  const std::string prefix = "calibd/restart";
  const json config = MqttConfig(dir.path(), broker.port(), prefix);
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();
  ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
  WaitForStatus(
      *client, [](const json& s) { return s["mqtt"]["connected"] == true; }, 20s);

  broker.Kill();  // no persistence: every retained message is gone
  WaitForStatus(
      *client, [](const json& s) { return s["mqtt"]["connected"] == false; }, 30s);
  const json during = Call(*client, "status");
  ASSERT_TRUE(broker.Start(&error)) << error;
  const json status = WaitForStatus(
      *client, [](const json& s) { return s["mqtt"]["connects"].get<int>() >= 2; }, 60s);
  ASSERT_EQ(status["mqtt"]["connected"], true) << status["mqtt"].dump() << daemon.Log();

  MqttSubscriber sub(broker.port(), prefix + "/#");
  auto state = WaitForPayload(sub, prefix + "/state", Any, 20s);
  ASSERT_TRUE(state) << daemon.Log();
  EXPECT_EQ((*state)["state"], "capturing");
  ASSERT_TRUE(WaitForPayload(
      sub, prefix + "/availability", [](const json& j) { return j["state"] == "online"; }, 20s));
  ASSERT_TRUE(WaitForPayload(sub, prefix + "/active", Any, 20s));
  ASSERT_TRUE(WaitForPayload(sub, prefix + "/verification", Any, 20s));
  // The capture went on meanwhile.
  const json later = WaitForStatus(
      *client,
      [&](const json& s) {
        return s["capture"]["frames_seen"].get<int>() > during["capture"]["frames_seen"].get<int>();
      },
      20s);
  EXPECT_GT(later["capture"]["frames_seen"].get<int>(),
            during["capture"]["frames_seen"].get<int>());
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(10s)), 0) << daemon.Log();
}

TEST(MqttE2E, WithTheBrokerAbsentAtStartTheDaemonCalibratesAndPublishesOnceItAppears) {
  TempDir dir("mqtt-e2e-absent");
  const int port = testing::FreeLoopbackPort();
  const std::string prefix = "calibd/absent";
  const json config = MqttConfig(dir.path(), port, prefix);
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  DaemonProcess daemon(config_path, dir / "daemon.log");
  std::string error;
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();
  CaptureUntilReady(*client);
  CalibrateAndSave(*client, daemon);
  const json status = Call(*client, "status");
  EXPECT_EQ(status["mqtt"]["connected"], false);
  EXPECT_FALSE(status["mqtt"]["last_error"].get<std::string>().empty());
  const std::string id = status["active"]["id"];

  MosquittoBroker broker(dir.path(), port);
  ASSERT_TRUE(broker.Start(&error)) << error;
  MqttSubscriber sub(port, prefix + "/#");
  auto active = WaitForPayload(
      sub, prefix + "/active", [&](const json& j) { return j["id"] == id; }, 60s);
  ASSERT_TRUE(active) << daemon.Log();
  EXPECT_EQ((*active)["method"], "lm");
  auto state = WaitForPayload(sub, prefix + "/state", Any, 20s);
  ASSERT_TRUE(state);
  EXPECT_EQ((*state)["state"], "done");
  // The events of the outage were queued, not lost.
  ASSERT_TRUE(WaitForPayload(
      sub, prefix + "/event/activation", [&](const json& j) { return j["id"] == id; }, 20s));
  ASSERT_TRUE(WaitForPayload(sub, prefix + "/event/result", Any, 20s));
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(10s)), 0) << daemon.Log();
}

TEST(MqttE2E, ABrokerThatNeverReadsLeavesCaptureCalibrationAndTheSocketServing) {
  TempDir dir("mqtt-e2e-stalled");
  testing::StalledBroker stalled;
  json config = MqttConfig(dir.path(), stalled.port(), "calibd/stalled");
  // A long keep-alive, so the stalled connection is not renewed before the client's bound on
  // unacknowledged messages (32, one status a second) is reached and statuses are dropped.
  config["mqtt"]["keepalive_s"] = 120;
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  DaemonProcess daemon(config_path, dir / "daemon.log");
  std::string error;
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();
  ASSERT_TRUE(Call(*client, "start_capture")["ok"]);
  const json full = WaitForStatus(
      *client, [](const json& s) { return s["mqtt"]["status_dropped"].get<int>() > 0; }, 120s);
  ASSERT_GT(full["mqtt"]["status_dropped"].get<int>(), 0) << full["mqtt"].dump();
  EXPECT_EQ(full["mqtt"]["connects"], 1) << "the stall was not renewed meanwhile";
  ASSERT_GE(stalled.connections(), 1u);
  // The bound is reached and the capture goes on: frames are seen and views kept.
  const json later = WaitForStatus(
      *client,
      [&](const json& s) {
        return s["capture"]["frames_seen"].get<int>() >
               full["capture"]["frames_seen"].get<int>() + 60;
      },
      60s);
  EXPECT_GT(later["capture"]["frames_seen"].get<int>(),
            full["capture"]["frames_seen"].get<int>() + 60);
  EXPECT_GE(later["capture"]["kept"].get<int>(), 10);
  CalibrateAndSave(*client, daemon);
  const json status = Call(*client, "status");
  EXPECT_FALSE(status["capture"].contains("error"));
  EXPECT_EQ(status["mqtt"]["events_dropped"], 0);
  std::printf("stalled broker: mqtt %s, camera skipped %d of %d frames\n",
              status["mqtt"].dump().c_str(), status["camera"]["skipped"].get<int>(),
              status["camera"]["frames"].get<int>());
  daemon.Signal(SIGTERM);
  // Shutdown does not wait on the broker past its linger.
  EXPECT_EQ(ExitCode(daemon.Wait(15s)), 0) << daemon.Log();
}

TEST(MqttE2E, TheDaemonLogsInWithThePasswordFilesFirstLine) {
  TempDir dir("mqtt-e2e-auth");
  MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  const testing::CommandOutput made = testing::RunShell("/usr/bin/mosquitto_passwd -b -c " +
                                                        dir / "passwd" + " line3 'pw with spaces'");
  ASSERT_EQ(made.exit_code, 0) << made.output;
  broker.RequirePasswords(dir / "passwd");
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;
  std::ofstream(dir / "mqtt_password") << "pw with spaces\r\nsecond line ignored\n";
  json config = MqttConfig(dir.path(), broker.port(), "calibd/auth");
  config["mqtt"]["username"] = "line3";
  config["mqtt"]["password_file"] = "mqtt_password";  // relative to the configuration
  const std::string config_path = testing::WriteConfig(dir.path(), config);
  DaemonProcess daemon(config_path, dir / "daemon.log");
  auto client = daemon.Connect(config["control"]["socket"], 10s, &error);
  ASSERT_TRUE(client) << error << daemon.Log();
  const json status = WaitForStatus(
      *client, [](const json& s) { return s["mqtt"]["connected"] == true; }, 20s);
  EXPECT_EQ(status["mqtt"]["connected"], true) << status["mqtt"].dump() << broker.ReadLog();
  daemon.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(daemon.Wait(10s)), 0) << daemon.Log();
}

TEST(MqttE2E, ABadMqttSectionExits78NamingTheKey) {
  TempDir dir("mqtt-e2e-config");
  const auto run = [&](const json& mqtt) {
    json config = testing::ReplayConfig(dir.path());
    config["mqtt"] = mqtt;
    const std::string path = testing::WriteConfig(dir.path(), config);
    DaemonProcess daemon(path, dir / "daemon.log");
    const int code = ExitCode(daemon.Wait(10s));
    return std::make_pair(code, daemon.Log());
  };
  auto [code, log] = run({{"host", "127.0.0.1"}, {"retain_all", true}});
  EXPECT_EQ(code, 78);
  EXPECT_NE(log.find("mqtt.retain_all: unknown key"), std::string::npos) << log;
  std::tie(code, log) = run({{"host", "127.0.0.1"}, {"port", 0}});
  EXPECT_EQ(code, 78);
  EXPECT_NE(log.find("mqtt.port = 0: must be in [1, 65535]"), std::string::npos) << log;
  std::tie(code, log) =
      run({{"host", "127.0.0.1"}, {"tls", {{"ca_file", dir / "no-such-ca.pem"}}}});
  EXPECT_EQ(code, 78);
  EXPECT_NE(log.find("mqtt.tls.ca_file = \"" + dir / "no-such-ca.pem" + "\": cannot be used"),
            std::string::npos)
      << log;
  EXPECT_FALSE(std::filesystem::exists(dir / "calibd.sock"));
}

}  // namespace
}  // namespace calibd
