// The MQTT client against a real Mosquitto broker on loopback, and against one that never
// reads: what it keeps, what it drops, and that nothing the service calls ever waits.
#include "daemon/mqtt_publisher.h"

#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>

#include <nlohmann/json.hpp>

#include "tests/daemon/daemon_harness.h"
#include "tests/support/mqtt_broker.h"

namespace calibd {
namespace {

using nlohmann::json;
using std::chrono::milliseconds;
using std::chrono::seconds;
using testing::MosquittoBroker;
using testing::MqttMessage;
using testing::MqttSubscriber;

MqttOptions Options(int port, const std::string& prefix) {
  MqttOptions o;
  o.host = "127.0.0.1";
  o.port = port;
  o.client_id = "calibd-test-" + prefix;
  o.topic_prefix = "test/" + prefix;
  o.instance = prefix;
  o.keepalive_s = 5;
  o.qos = 1;
  o.reconnect_initial_s = 0.05;
  o.reconnect_max_s = 0.5;
  return o;
}

// Waits until `pred` holds for the publisher's stats, up to `timeout`.
template <typename Pred>
bool WaitForStats(const MqttPublisher& p, Pred pred, milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (pred(p.stats())) return true;
    std::this_thread::sleep_for(milliseconds(10));
  }
  return pred(p.stats());
}

std::string Availability(const MqttMessage& m) {
  const json j = json::parse(m.payload, nullptr, false);
  EXPECT_EQ(j.value("schema", ""), "calibd.mqtt.availability/1") << m.payload;
  EXPECT_FALSE(j.value("instance", "").empty()) << m.payload;
  EXPECT_FALSE(j.value("time", "").empty()) << m.payload;
  return j.value("state", "");
}

TEST(MqttOptionsTest, ValidateNamesEachBadOption) {
  MqttOptions o = Options(1883, "v");
  EXPECT_TRUE(o.Validate().empty());
  o.port = 70000;
  o.qos = 3;
  o.keepalive_s = 1;
  o.tls_cert_file = "/c.pem";
  const auto errors = o.Validate();
  ASSERT_EQ(errors.size(), 5u);
  EXPECT_NE(errors[0].find("port = 70000"), std::string::npos);
  EXPECT_NE(errors[1].find("keepalive_s = 1"), std::string::npos);
  EXPECT_NE(errors[2].find("qos = 3"), std::string::npos);
  EXPECT_NE(errors[3].find("tls_cert_file"), std::string::npos);
  EXPECT_NE(errors[4].find("tls_ca_file"), std::string::npos);
  std::string error;
  EXPECT_EQ(MqttPublisher::Start(o, nullptr, &error), nullptr);
  EXPECT_NE(error.find("mqtt.port = 70000"), std::string::npos) << error;
}

TEST(MqttPublisherTest, PublishesRetainedEventsAndPeriodicAndGoesOfflineOnStop) {
  testing::TempDir dir("mqtt-pub");
  MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;
  MqttSubscriber sub(broker.port(), "test/a/#");
  ASSERT_TRUE(sub.WaitSubscribed(1, seconds(20)));

  std::string start_error;
  auto p = MqttPublisher::Start(Options(broker.port(), "a"), nullptr, &start_error);
  ASSERT_NE(p, nullptr) << start_error;
  p->SetRetained("state", R"({"schema":"s","n":1})");
  p->PublishEvent("event/result", R"({"schema":"e"})");
  p->PublishPeriodic("status", R"({"schema":"p"})");

  auto online = sub.WaitFor(
      [](const MqttMessage& m) {
        return m.topic == "test/a/availability" && m.payload.find("online") != std::string::npos;
      },
      seconds(20));
  ASSERT_TRUE(online);
  EXPECT_EQ(Availability(*online), "online");
  // (A subscriber already subscribed gets a retained message live, without the flag; a late
  // one below gets it as retained.)
  auto state = sub.WaitForTopic("test/a/state", seconds(20));
  ASSERT_TRUE(state);
  EXPECT_EQ(json::parse(state->payload)["n"], 1);
  ASSERT_TRUE(sub.WaitForTopic("test/a/event/result", seconds(20)));
  ASSERT_TRUE(sub.WaitForTopic("test/a/status", seconds(20)));
  EXPECT_TRUE(WaitForStats(
      *p, [](const auto& s) { return s.connected && s.queued == 0; }, seconds(20)));
  EXPECT_EQ(p->stats().connects, 1u);

  // A retained message set again replaces the first: a new subscriber sees only the last.
  p->SetRetained("state", R"({"schema":"s","n":2})");
  ASSERT_TRUE(sub.WaitFor(
      [](const MqttMessage& m) {
        return m.topic == "test/a/state" && m.payload.find("\"n\":2") != std::string::npos;
      },
      seconds(20)));
  MqttSubscriber late(broker.port(), "test/a/state");
  auto retained = late.WaitForTopic("test/a/state", seconds(20));
  ASSERT_TRUE(retained);
  EXPECT_TRUE(retained->retain);
  EXPECT_EQ(json::parse(retained->payload)["n"], 2);

  const size_t before = sub.Count();
  p->Stop();
  auto offline = sub.WaitFor(
      [](const MqttMessage& m) {
        return m.topic == "test/a/availability" && m.payload.find("offline") != std::string::npos;
      },
      seconds(20), before);
  ASSERT_TRUE(offline);
  EXPECT_EQ(Availability(*offline), "offline");
}

TEST(MqttPublisherTest, ABrokerAbsentAtStartIsRetriedAndGetsTheRetainedMessagesWhenItAppears) {
  testing::TempDir dir("mqtt-late");
  const int port = testing::FreeLoopbackPort();
  std::string error;
  auto p = MqttPublisher::Start(Options(port, "late"), nullptr, &error);
  ASSERT_NE(p, nullptr) << error;
  p->SetRetained("active", R"({"schema":"a","id":"x"})");
  p->PublishPeriodic("status", R"({"schema":"p","n":1})");
  p->PublishPeriodic("status", R"({"schema":"p","n":2})");
  // Nobody listens: the calls returned, the periodic message waiting was replaced.
  EXPECT_TRUE(WaitForStats(
      *p, [](const auto& s) { return !s.last_error.empty(); }, seconds(20)));
  EXPECT_FALSE(p->stats().connected);
  EXPECT_EQ(p->stats().periodic_dropped, 1u);

  MosquittoBroker broker(dir.path(), port);
  ASSERT_TRUE(broker.Start(&error)) << error;
  ASSERT_TRUE(WaitForStats(
      *p, [](const auto& s) { return s.connected; }, seconds(20)))
      << p->stats().last_error;
  MqttSubscriber sub(port, "test/late/#");
  auto active = sub.WaitForTopic("test/late/active", seconds(20));
  ASSERT_TRUE(active);
  EXPECT_TRUE(active->retain);
  EXPECT_EQ(json::parse(active->payload)["id"], "x");
}

TEST(MqttPublisherTest, AfterABrokerRestartTheRetainedMessagesAreBack) {
  testing::TempDir dir("mqtt-restart");
  MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;
  auto p = MqttPublisher::Start(Options(broker.port(), "r"), nullptr, &error);
  ASSERT_NE(p, nullptr) << error;
  p->SetRetained("state", R"({"schema":"s","state":"capturing"})");
  ASSERT_TRUE(WaitForStats(
      *p, [](const auto& s) { return s.connected && s.queued == 0; }, seconds(20)));

  broker.Kill();  // no persistence: the retained messages are gone with it
  ASSERT_TRUE(WaitForStats(
      *p, [](const auto& s) { return !s.connected; }, seconds(20)));
  ASSERT_TRUE(broker.Start(&error)) << error;
  ASSERT_TRUE(WaitForStats(
      *p,
      [](const auto& s) {
        return s.connected && s.connects == 2 && s.queued == 0 && s.in_flight == 0;
      },
      seconds(30)))
      << p->stats().last_error;
  MqttSubscriber sub(broker.port(), "test/r/#");
  auto state = sub.WaitForTopic("test/r/state", seconds(20));
  ASSERT_TRUE(state);
  EXPECT_TRUE(state->retain);
  EXPECT_EQ(json::parse(state->payload)["state"], "capturing");
  auto online = sub.WaitForTopic("test/r/availability", seconds(20));
  ASSERT_TRUE(online);
  EXPECT_EQ(Availability(*online), "online");
}

// QoS 1: nothing is ever acknowledged. QoS 0: a message counts until it is written, and the
// socket stops taking them once the broker's small receive buffer and ours are full.
class MqttStalledBrokerTest : public ::testing::TestWithParam<int> {};

TEST_P(MqttStalledBrokerTest, HoldsABoundedQueueAndNoCallWaits) {
  testing::StalledBroker stalled;
  MqttOptions o = Options(stalled.port(), "stall");
  o.qos = GetParam();
  o.max_in_flight = 8;
  o.max_queued_events = 100;
  std::string error;
  auto p = MqttPublisher::Start(o, nullptr, &error);
  ASSERT_NE(p, nullptr) << error;
  ASSERT_TRUE(WaitForStats(
      *p, [](const auto& s) { return s.connected; }, seconds(20)))
      << p->stats().last_error;

  // 64 MB of periodic messages and 16 MB of events: were any of it kept or written
  // synchronously, these calls would block on the full socket (the test's timeout) or the
  // memory would show it.
  const std::string big(64 * 1024, 'x');
  for (int i = 0; i < 1000; ++i) p->PublishPeriodic("status", big);
  for (int i = 0; i < 1000; ++i) p->PublishEvent("event/drift", big.substr(0, 16 * 1024));
  for (int i = 0; i < 1000; ++i) p->SetRetained("state", std::to_string(i));
  const MqttPublisher::Stats s = p->stats();
  std::printf(
      "stalled: published %llu, in flight %llu, queued %llu, periodic dropped %llu, "
      "events dropped %llu\n",
      static_cast<unsigned long long>(s.published), static_cast<unsigned long long>(s.in_flight),
      static_cast<unsigned long long>(s.queued),
      static_cast<unsigned long long>(s.periodic_dropped),
      static_cast<unsigned long long>(s.events_dropped));
  // Only the newest periodic message waits; events past the bound dropped, oldest first;
  // the retained topic once.
  EXPECT_GE(s.periodic_dropped, 1000u - 1u - o.max_in_flight);
  EXPECT_GE(s.events_dropped, 1000u - o.max_queued_events - o.max_in_flight);
  EXPECT_LE(s.queued, o.max_queued_events + 2);
  EXPECT_LE(s.published, 3 * o.max_in_flight + 2);

  // Stop() does not wait on the broker beyond its linger.
  p->Stop(0.2);
}
INSTANTIATE_TEST_SUITE_P(Qos, MqttStalledBrokerTest, ::testing::Values(0, 1));

TEST(MqttPublisherTest, CommandsGetTheHandlersReplyAndBadOnesTheSocketsErrors) {
  testing::TempDir dir("mqtt-cmd");
  MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;
  MqttOptions o = Options(broker.port(), "c");
  o.commands = true;
  std::atomic<int> handled{0};
  auto p = MqttPublisher::Start(
      o,
      [&handled](const ControlRequest& r, MqttPublisher::Reply reply) {
        ++handled;
        // Answered later from another thread, as the service's request thread does.
        std::thread([r, reply] {
          reply(json{{"id", r.id}, {"ok", true}, {"cmd", ControlCommandName(r.command)}});
        }).detach();
      },
      &error);
  ASSERT_NE(p, nullptr) << error;
  MqttSubscriber sub(broker.port(), "test/c/reply");
  ASSERT_TRUE(sub.WaitSubscribed(1, seconds(20)));
  ASSERT_TRUE(WaitForStats(
      *p, [](const auto& s) { return s.connected; }, seconds(20)));
  // The daemon's subscription is made on connect; a command sent before it is lost, so wait
  // for the first reply to a retried status.
  std::optional<MqttMessage> reply;
  for (int attempt = 0; attempt < 100 && !reply; ++attempt) {
    sub.Publish("test/c/cmd", R"({"id": 7, "cmd": "status"})");
    reply = sub.WaitForTopic("test/c/reply", milliseconds(200));
  }
  ASSERT_TRUE(reply);
  json r = json::parse(reply->payload);
  EXPECT_EQ(r["id"], 7);
  EXPECT_EQ(r["ok"], true);
  EXPECT_EQ(r["cmd"], "status");

  auto next_reply = [&](const std::string& payload) {
    const size_t from = sub.Count();
    sub.Publish("test/c/cmd", payload);
    auto m = sub.WaitForTopic("test/c/reply", seconds(20), from);
    return m ? json::parse(m->payload, nullptr, false) : json();
  };
  r = next_reply("{not json");
  EXPECT_EQ(r["ok"], false);
  EXPECT_EQ(r["error"]["code"], "invalid_json") << r.dump();
  r = next_reply(R"({"id": "x", "cmd": "format_disk"})");
  EXPECT_EQ(r["ok"], false);
  EXPECT_EQ(r["id"], "x");
  EXPECT_EQ(r["error"]["code"], "unknown_cmd") << r.dump();
  r = next_reply(R"({"id": 2, "cmd": "subscribe"})");
  EXPECT_EQ(r["ok"], false);
  EXPECT_NE(r["error"]["message"].get<std::string>().find("test/c/event/"), std::string::npos);
  r = next_reply(std::string(kMaxControlLineBytes + 10, ' '));
  EXPECT_EQ(r["ok"], false);
  EXPECT_EQ(r["error"]["code"], "line_too_long") << r.dump();
  const int before = handled.load();
  EXPECT_GE(before, 1);
  r = next_reply(R"({"id": 3, "cmd": "start_capture"})");
  EXPECT_EQ(r["id"], 3);
  EXPECT_EQ(r["cmd"], "start_capture");
  EXPECT_EQ(handled.load(), before + 1);
  EXPECT_GE(p->stats().commands, 6u);
}

TEST(MqttPublisherTest, CredentialsAreSentAndARefusalIsShownAndRetried) {
  testing::TempDir dir("mqtt-auth");
  MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  const testing::CommandOutput made =
      testing::RunShell("/usr/bin/mosquitto_passwd -b -c " + dir / "passwd" + " line3 s3cret");
  ASSERT_EQ(made.exit_code, 0) << made.output;
  broker.RequirePasswords(dir / "passwd");
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;

  MqttOptions o = Options(broker.port(), "auth");
  o.username = "line3";
  o.password = "wrong";
  auto refused = MqttPublisher::Start(o, nullptr, &error);
  ASSERT_NE(refused, nullptr) << error;
  ASSERT_TRUE(WaitForStats(
      *refused, [](const auto& s) { return s.last_error.find("refused") != std::string::npos; },
      seconds(20)))
      << refused->stats().last_error;
  EXPECT_FALSE(refused->stats().connected);
  EXPECT_NE(refused->stats().last_error.find("not authorised"), std::string::npos)
      << refused->stats().last_error;
  refused->Stop();

  o.password = "s3cret";
  auto p = MqttPublisher::Start(o, nullptr, &error);
  ASSERT_NE(p, nullptr) << error;
  EXPECT_TRUE(WaitForStats(
      *p, [](const auto& s) { return s.connected; }, seconds(20)))
      << p->stats().last_error;
}

// TLS against a broker with a self-signed certificate for 127.0.0.1: trusted with it as the
// CA, refused with another CA.
TEST(MqttPublisherTest, TlsConnectsWithTheBrokersCaAndIsRefusedWithAnother) {
  testing::TempDir dir("mqtt-tls");
  const auto make_cert = [&](const std::string& name) {
    return testing::RunShell(
        "/usr/bin/openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj "
        "/CN=127.0.0.1 -addext subjectAltName=IP:127.0.0.1 -keyout " +
        dir / (name + ".key") + " -out " + dir / (name + ".pem"));
  };
  testing::CommandOutput made = make_cert("broker");
  ASSERT_EQ(made.exit_code, 0) << made.output;
  made = make_cert("other");
  ASSERT_EQ(made.exit_code, 0) << made.output;
  MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  broker.UseTls(dir / "broker.pem", dir / "broker.key");
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;

  MqttOptions o = Options(broker.port(), "tls");
  o.tls_ca_file = dir / "other.pem";
  auto untrusted = MqttPublisher::Start(o, nullptr, &error);
  ASSERT_NE(untrusted, nullptr) << error;
  ASSERT_TRUE(WaitForStats(
      *untrusted, [](const auto& s) { return !s.last_error.empty(); }, seconds(20)));
  EXPECT_FALSE(untrusted->stats().connected) << "a broker this CA did not sign";
  EXPECT_NE(untrusted->stats().last_error.find("TLS"), std::string::npos)
      << untrusted->stats().last_error;
  untrusted->Stop();

  o.tls_ca_file = dir / "broker.pem";
  auto p = MqttPublisher::Start(o, nullptr, &error);
  ASSERT_NE(p, nullptr) << error;
  EXPECT_TRUE(WaitForStats(
      *p, [](const auto& s) { return s.connected; }, seconds(20)))
      << p->stats().last_error << "\n"
      << broker.ReadLog();
}

// Hostile command messages (the control protocol's fuzz corpus, each file one message, and
// bytes no request has): each gets one reply that is JSON, and the client goes on.
TEST(MqttPublisherTest, EveryHostileCommandMessageGetsOneJsonReply) {
  testing::TempDir dir("mqtt-corpus");
  MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;
  MqttOptions o = Options(broker.port(), "h");
  o.commands = true;
  auto p = MqttPublisher::Start(
      o,
      [](const ControlRequest& r, MqttPublisher::Reply reply) {
        reply(json{{"id", r.id}, {"ok", true}});
      },
      &error);
  ASSERT_NE(p, nullptr) << error;
  MqttSubscriber sub(broker.port(), "test/h/reply");
  ASSERT_TRUE(sub.WaitSubscribed(1, seconds(20)));
  ASSERT_TRUE(WaitForStats(
      *p, [](const auto& s) { return s.connected; }, seconds(20)));
  std::optional<MqttMessage> first;
  for (int attempt = 0; attempt < 100 && !first; ++attempt) {
    sub.Publish("test/h/cmd", R"({"cmd": "status"})");
    first = sub.WaitForTopic("test/h/reply", milliseconds(200));
  }
  ASSERT_TRUE(first);
  ASSERT_TRUE(WaitForStats(
      *p, [&](const auto& s) { return s.queued == 0 && s.in_flight == 0; }, seconds(20)));

  std::vector<std::pair<std::string, std::string>> messages;
  const std::filesystem::path corpus =
      std::filesystem::path(CALIBD_SOURCE_DIR) / "tests/fuzz_corpus/control_protocol";
  for (const auto& entry : std::filesystem::directory_iterator(corpus)) {
    std::ifstream in(entry.path(), std::ios::binary);
    messages.emplace_back(entry.path().filename().string(),
                          std::string(std::istreambuf_iterator<char>(in), {}));
  }
  messages.emplace_back("nul and invalid UTF-8", std::string("{\"cmd\":\"st\0\xff\xfe\"}", 17));
  messages.emplace_back("empty", "");
  messages.emplace_back("deep", std::string(100000, '['));
  ASSERT_GE(messages.size(), 10u);
  for (const auto& [name, payload] : messages) {
    const size_t from = sub.Count();
    ASSERT_EQ(mosquitto_pub_topic_check("test/h/cmd"), MOSQ_ERR_SUCCESS);
    sub.Publish("test/h/cmd", payload);
    auto reply = sub.WaitForTopic("test/h/reply", seconds(20), from);
    ASSERT_TRUE(reply) << name;
    const json r = json::parse(reply->payload, nullptr, false);
    ASSERT_TRUE(r.is_object()) << name << ": " << reply->payload;
    EXPECT_TRUE(r.contains("ok")) << name << ": " << reply->payload;
  }
  EXPECT_TRUE(p->stats().connected);
}

TEST(MqttPublisherTest, WithCommandsOffNothingIsSubscribed) {
  testing::TempDir dir("mqtt-nocmd");
  MosquittoBroker broker(dir.path(), testing::FreeLoopbackPort());
  std::string error;
  ASSERT_TRUE(broker.Start(&error)) << error;
  std::atomic<int> handled{0};
  auto p = MqttPublisher::Start(
      Options(broker.port(), "n"),
      [&handled](const ControlRequest&, MqttPublisher::Reply reply) {
        ++handled;
        reply(json{{"ok", true}});
      },
      &error);
  ASSERT_NE(p, nullptr) << error;
  MqttSubscriber sub(broker.port(), "test/n/#");
  ASSERT_TRUE(sub.WaitSubscribed(1, seconds(20)));
  ASSERT_TRUE(WaitForStats(
      *p, [](const auto& s) { return s.connected; }, seconds(20)));
  // The client subscribes, if at all, right after CONNACK, before anything it publishes:
  // once a message it published later has come back, the broker has seen every SUBSCRIBE of
  // it (and logged it: log_type all).
  sub.Publish("test/n/cmd", R"({"id": 1, "cmd": "start_capture"})");
  p->PublishEvent("event/marker", "{}");
  ASSERT_TRUE(sub.WaitForTopic("test/n/event/marker", seconds(20)));
  const std::string log = broker.ReadLog();
  EXPECT_NE(log.find("Received SUBSCRIBE from calibd-test-sub"), std::string::npos) << log;
  EXPECT_EQ(log.find("Received SUBSCRIBE from calibd-test-n"), std::string::npos) << log;
  EXPECT_EQ(handled.load(), 0);
  EXPECT_EQ(p->stats().commands, 0u);
}

}  // namespace
}  // namespace calibd
