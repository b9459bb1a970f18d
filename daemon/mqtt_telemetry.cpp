#include "daemon/mqtt_telemetry.h"

#include <utility>

#include "daemon/service_status.h"

namespace calibd {
namespace {

using json = nlohmann::json;

json Envelope(const char* schema, const std::string& instance, const std::string& time) {
  return json{{"schema", schema}, {"instance", instance}, {"time", time}};
}

// An envelope with the keys of `object` beside its own (an object key that clashed with the
// envelope's would not replace it).
json EnvelopeWith(const char* schema, const std::string& instance, const std::string& time,
                  const json& object) {
  json j = Envelope(schema, instance, time);
  if (object.is_object()) {
    for (auto it = object.begin(); it != object.end(); ++it) {
      if (!j.contains(it.key())) j[it.key()] = it.value();
    }
  }
  return j;
}

}  // namespace

json MqttStatePayload(const protocol::Status& status, const std::string& previous,
                      const std::string& reason, const std::string& instance,
                      const std::string& time) {
  json j = Envelope("calibd.mqtt.state/1", instance, time);
  j["state"] = status.state.value_or("");
  j["since"] = status.state_since.value_or("");
  j["previous"] = previous;
  j["reason"] = reason;
  const bool connected = status.camera && status.camera->connected.value_or(false);
  j["camera_connected"] = connected;
  if (status.capture) {
    j["views_kept"] = status.capture->kept.value_or(0);
    j["views_target"] = status.capture->target.value_or(0);
    j["ready"] = status.capture->ready.value_or(false);
  }
  j["active_id"] = status.active && status.active->id ? json(*status.active->id) : json(nullptr);
  if (status.failure && status.failure->message) j["failure"] = *status.failure->message;
  return j;
}

json MqttStatusPayload(const json& status, const std::string& instance, const std::string& time) {
  return EnvelopeWith("calibd.mqtt.status/1", instance, time, status);
}

json MqttActivePayload(const std::string& id, const std::string& activated_at,
                       const protocol::ResultSummary* summary, const std::string& instance,
                       const std::string& time) {
  json j = Envelope("calibd.mqtt.active/1", instance, time);
  if (summary == nullptr) {
    j["id"] = nullptr;
    return j;
  }
  j["id"] = id;
  j["activated_at"] = activated_at;
  j["method"] = summary->method.value_or("");
  j["finished_at"] = summary->finished_at.value_or("");
  j["rms_px"] = summary->rms_px.value_or(0.0);
  j["held_out_rms_px"] = summary->held_out_rms_px ? json(*summary->held_out_rms_px) : json(nullptr);
  j["verdict"] = summary->verdict ? json(*summary->verdict) : json(nullptr);
  j["views"] = summary->views.value_or(0);
  if (summary->intrinsics) j["intrinsics"] = *summary->intrinsics;
  if (summary->intrinsics_std) j["intrinsics_std"] = *summary->intrinsics_std;
  return j;
}

json MqttVerificationPayload(const protocol::VerificationSummary* verification,
                             const std::string& instance, const std::string& time) {
  if (verification == nullptr) {
    json j = Envelope("calibd.mqtt.verification/1", instance, time);
    j["verdict"] = nullptr;
    return j;
  }
  return EnvelopeWith("calibd.mqtt.verification/1", instance, time, json(*verification));
}

MqttTelemetry::MqttTelemetry(MqttPublisher* publisher, double status_every_s, std::string instance)
    : publisher_(publisher),
      status_every_(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
          std::chrono::duration<double>(status_every_s))),
      instance_(std::move(instance)) {}

void MqttTelemetry::Prime(const protocol::Status& status, const CalibrationDocument* active) {
  const std::string now = UtcNowIso();
  publisher_->SetRetained("state", MqttStatePayload(status, "", "start", instance_, now).dump());
  if (active) {
    const protocol::ResultSummary summary = ResultSummaryOf(*active);
    publisher_->SetRetained(
        "active",
        MqttActivePayload(active->id, active->activated_at, &summary, instance_, now).dump());
  } else {
    publisher_->SetRetained("active", MqttActivePayload("", "", nullptr, instance_, now).dump());
  }
  publisher_->SetRetained(
      "verification",
      MqttVerificationPayload(status.verification ? &*status.verification : nullptr, instance_, now)
          .dump());
}

void MqttTelemetry::OnEvent(const std::string& kind, const json& data) {
  const std::string now = UtcNowIso();
  if (kind == "state") {
    const auto e = data.get<protocol::StateEvent>();
    publisher_->SetRetained(
        "state", MqttStatePayload(e.status.value_or(protocol::Status{}), e.previous.value_or(""),
                                  e.reason.value_or(""), instance_, now)
                     .dump());
  } else if (kind == "status") {
    {
      std::lock_guard lock(mu_);
      const auto t = std::chrono::steady_clock::now();
      if (status_sent_ && t - last_status_ < status_every_) return;
      status_sent_ = true;
      last_status_ = t;
    }
    publisher_->PublishPeriodic("status", MqttStatusPayload(data, instance_, now).dump());
  } else if (kind == "result") {
    const auto e = data.get<protocol::ResultEvent>();
    const protocol::ResultSummary* summary = e.result ? &*e.result : nullptr;
    json payload =
        Envelope(e.activated ? "calibd.mqtt.event.activation/1" : "calibd.mqtt.event.result/1",
                 instance_, now);
    if (e.activated) {
      payload["id"] = *e.activated;
      payload["activated_at"] = e.activated_at.value_or("");
    }
    payload["result"] = summary ? json(*summary) : json(nullptr);
    publisher_->PublishEvent(e.activated ? "event/activation" : "event/result", payload.dump());
    if (e.activated && summary) {
      publisher_->SetRetained("active", MqttActivePayload(*e.activated, e.activated_at.value_or(""),
                                                          summary, instance_, now)
                                            .dump());
    }
  } else if (kind == "drift") {
    const auto v = data.get<protocol::VerificationSummary>();
    publisher_->PublishEvent(
        "event/drift", EnvelopeWith("calibd.mqtt.event.drift/1", instance_, now, data).dump());
    publisher_->SetRetained("verification", MqttVerificationPayload(&v, instance_, now).dump());
  }
}

}  // namespace calibd
