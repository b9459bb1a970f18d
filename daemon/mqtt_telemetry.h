// What the daemon tells the site's broker: the service's events mapped to MQTT topics and
// payloads (README "MQTT"), handed to an MqttPublisher. Every payload is a JSON object with a
// "schema" ("calibd.mqtt.<topic>/1"), the "instance" and the "time" it was published (UTC,
// ISO 8601):
//
//   <prefix>/availability  retained  {state: "online" | "offline"} (the last will: offline)
//   <prefix>/state         retained  the service's state, why and since when, camera, capture
//   <prefix>/status        every status_every_s, not retained: the whole status
//   <prefix>/active        retained  the active calibration: id, activated_at, method, RMS,
//                                    held-out RMS, verdict, intrinsics and their std
//                                    (id null when there is none)
//   <prefix>/verification  retained  the last verification (verdict null before the first)
//   <prefix>/event/drift       a verification finished (its figures and verdict)
//   <prefix>/event/result      a calibration finished (its summary)
//   <prefix>/event/activation  a calibration was activated (its id and summary)
//
// The retained topics are all set by Prime() at start, so what an earlier run of the daemon
// left on the broker is replaced even when nothing happens.
//
// Threads: OnEvent() is the service's event sink (any thread, no service lock held); it
// formats and hands over, and never blocks. Prime() before the service starts.
#pragma once

#include <chrono>
#include <mutex>
#include <string>

#include <nlohmann/json.hpp>

#include "core/calibration_document.h"
#include "daemon/mqtt_publisher.h"
#include "protocol/status.h"

namespace calibd {

// The payloads, as pure functions (tests/daemon/mqtt_telemetry_test.cpp). `time` is the
// publication time written into each.
nlohmann::json MqttStatePayload(const protocol::Status& status, const std::string& previous,
                                const std::string& reason, const std::string& instance,
                                const std::string& time);
nlohmann::json MqttStatusPayload(const nlohmann::json& status, const std::string& instance,
                                 const std::string& time);
// `summary` null: no active calibration (id null).
nlohmann::json MqttActivePayload(const std::string& id, const std::string& activated_at,
                                 const protocol::ResultSummary* summary,
                                 const std::string& instance, const std::string& time);
// `verification` null: none yet.
nlohmann::json MqttVerificationPayload(const protocol::VerificationSummary* verification,
                                       const std::string& instance, const std::string& time);

class MqttTelemetry {
 public:
  MqttTelemetry(MqttPublisher* publisher, double status_every_s, std::string instance);

  // Every retained topic from the service's first status and its active calibration (null
  // when none).
  void Prime(const protocol::Status& status, const CalibrationDocument* active);
  // The service's event sink.
  void OnEvent(const std::string& kind, const nlohmann::json& data);

 private:
  MqttPublisher* publisher_;
  std::chrono::steady_clock::duration status_every_;
  std::string instance_;
  std::mutex mu_;  // a leaf: the status throttle
  std::chrono::steady_clock::time_point last_status_{};
  bool status_sent_ = false;
};

}  // namespace calibd
