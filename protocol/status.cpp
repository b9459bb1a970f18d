#include "protocol/status.h"

#include "protocol/json_fields.h"

namespace calibd::protocol {

using detail::Find;
using detail::Read;
using detail::ReadList;
using detail::ReadMap;
using detail::Write;
using detail::WriteNullable;
using nlohmann::json;

// Each pair lists the members once for writing and once for reading; the keys are the
// members' names (the tests check every key the daemon writes comes back).

void to_json(json& j, const Intrinsics& v) {
  j = json::object();
  for (const IntrinsicsField& f : kIntrinsicsFields) Write(j, f.name, v.*f.member);
}

void from_json(const json& j, Intrinsics& v) {
  v = {};
  for (const IntrinsicsField& f : kIntrinsicsFields) Read(j, f.name, v.*f.member);
}

void to_json(json& j, const VerdictReason& v) {
  if (v.text) {
    j = *v.text;
    return;
  }
  j = json::object();
  Write(j, "figure", v.figure);
  Write(j, "value", v.value);
  Write(j, "limit", v.limit);
  Write(j, "rule", v.rule);
  Write(j, "passed", v.passed);
  Write(j, "message", v.message);
}

void from_json(const json& j, VerdictReason& v) {
  v = {};
  if (j.is_string()) {
    v.text = j.get<std::string>();
    return;
  }
  Read(j, "figure", v.figure);
  Read(j, "value", v.value);
  Read(j, "limit", v.limit);
  Read(j, "rule", v.rule);
  Read(j, "passed", v.passed);
  Read(j, "message", v.message);
}

void to_json(json& j, const FrameLatency& v) {
  j = json::object();
  Write(j, "samples", v.samples);
  Write(j, "p50_ms", v.p50_ms);
  Write(j, "p99_ms", v.p99_ms);
  Write(j, "max_ms", v.max_ms);
  Write(j, "frames", v.frames);
  Write(j, "total_ms", v.total_ms);
}

void from_json(const json& j, FrameLatency& v) {
  v = {};
  Read(j, "samples", v.samples);
  Read(j, "p50_ms", v.p50_ms);
  Read(j, "p99_ms", v.p99_ms);
  Read(j, "max_ms", v.max_ms);
  Read(j, "frames", v.frames);
  Read(j, "total_ms", v.total_ms);
}

void to_json(json& j, const CameraStatus& v) {
  j = json::object();
  Write(j, "source", v.source);
  Write(j, "connected", v.connected);
  Write(j, "state", v.state);
  Write(j, "frames", v.frames);
  Write(j, "incomplete", v.incomplete);
  Write(j, "skipped", v.skipped);
  Write(j, "underruns", v.underruns);
  Write(j, "unreadable", v.unreadable);
  Write(j, "invalid", v.invalid);
  Write(j, "fps", v.fps);
  Write(j, "error", v.error);
  Write(j, "last_unreadable", v.last_unreadable);
  Write(j, "last_invalid", v.last_invalid);
  Write(j, "latency", v.latency);
}

void from_json(const json& j, CameraStatus& v) {
  v = {};
  Read(j, "source", v.source);
  Read(j, "connected", v.connected);
  Read(j, "state", v.state);
  Read(j, "frames", v.frames);
  Read(j, "incomplete", v.incomplete);
  Read(j, "skipped", v.skipped);
  Read(j, "underruns", v.underruns);
  Read(j, "unreadable", v.unreadable);
  Read(j, "invalid", v.invalid);
  Read(j, "fps", v.fps);
  Read(j, "error", v.error);
  Read(j, "last_unreadable", v.last_unreadable);
  Read(j, "last_invalid", v.last_invalid);
  Read(j, "latency", v.latency);
}

void to_json(json& j, const CaptureUncertainty& v) {
  j = json::object();
  Write(j, "views", v.views);
  Write(j, "focal_std_fraction", v.focal_std_fraction);
  Write(j, "principal_std_px", v.principal_std_px);
  Write(j, "max_focal_std_fraction", v.max_focal_std_fraction);
  Write(j, "max_principal_std_px", v.max_principal_std_px);
}

void from_json(const json& j, CaptureUncertainty& v) {
  v = {};
  Read(j, "views", v.views);
  Read(j, "focal_std_fraction", v.focal_std_fraction);
  Read(j, "principal_std_px", v.principal_std_px);
  Read(j, "max_focal_std_fraction", v.max_focal_std_fraction);
  Read(j, "max_principal_std_px", v.max_principal_std_px);
}

void to_json(json& j, const CaptureStatus& v) {
  j = json::object();
  Write(j, "kept", v.kept);
  Write(j, "target", v.target);
  Write(j, "coverage", v.coverage);
  Write(j, "border_coverage", v.border_coverage);
  Write(j, "ready", v.ready);
  Write(j, "missing", v.missing);
  Write(j, "rejected", v.rejected);
  Write(j, "frames_seen", v.frames_seen);
  Write(j, "next_pose", v.next_pose);
  Write(j, "uncertainty", v.uncertainty);
  Write(j, "frames_wrong_size", v.frames_wrong_size);
  Write(j, "detections_reused", v.detections_reused);
  Write(j, "fits_skipped", v.fits_skipped);
  Write(j, "error", v.error);
  Write(j, "session_save_error", v.session_save_error);
}

void from_json(const json& j, CaptureStatus& v) {
  v = {};
  Read(j, "kept", v.kept);
  Read(j, "target", v.target);
  Read(j, "coverage", v.coverage);
  Read(j, "border_coverage", v.border_coverage);
  Read(j, "ready", v.ready);
  ReadList(j, "missing", v.missing);
  ReadMap(j, "rejected", v.rejected);
  Read(j, "frames_seen", v.frames_seen);
  Read(j, "next_pose", v.next_pose);
  Read(j, "uncertainty", v.uncertainty);
  Read(j, "frames_wrong_size", v.frames_wrong_size);
  Read(j, "detections_reused", v.detections_reused);
  Read(j, "fits_skipped", v.fits_skipped);
  Read(j, "error", v.error);
  Read(j, "session_save_error", v.session_save_error);
}

void to_json(json& j, const OptimizerStatus& v) {
  j = json::object();
  Write(j, "method", v.method);
  Write(j, "model", v.model);
  Write(j, "running", v.running);
  Write(j, "phase", v.phase);
  Write(j, "iteration", v.iteration);
  Write(j, "iterations", v.iterations);
  Write(j, "best_fitness", v.best_fitness);
  Write(j, "evaluations", v.evaluations);
}

void from_json(const json& j, OptimizerStatus& v) {
  v = {};
  Read(j, "method", v.method);
  Read(j, "model", v.model);
  Read(j, "running", v.running);
  Read(j, "phase", v.phase);
  Read(j, "iteration", v.iteration);
  Read(j, "iterations", v.iterations);
  Read(j, "best_fitness", v.best_fitness);
  Read(j, "evaluations", v.evaluations);
}

void to_json(json& j, const ResultSummary& v) {
  j = json::object();
  Write(j, "rms_px", v.rms_px);
  Write(j, "method", v.method);
  Write(j, "model", v.model);
  Write(j, "model_reason", v.model_reason);
  Write(j, "termination", v.termination);
  Write(j, "finished_at", v.finished_at);
  Write(j, "views", v.views);
  Write(j, "verdict", v.verdict);
  Write(j, "verdict_reasons", v.verdict_reasons);
  Write(j, "held_out_rms_px", v.held_out_rms_px);
  Write(j, "intrinsics", v.intrinsics);
  Write(j, "intrinsics_std", v.intrinsics_std);
}

void from_json(const json& j, ResultSummary& v) {
  v = {};
  Read(j, "rms_px", v.rms_px);
  Read(j, "method", v.method);
  Read(j, "model", v.model);
  Read(j, "model_reason", v.model_reason);
  Read(j, "termination", v.termination);
  Read(j, "finished_at", v.finished_at);
  Read(j, "views", v.views);
  Read(j, "verdict", v.verdict);
  // A reason is a string or an object (VerdictReason); anything else is left out.
  v.verdict_reasons.reset();
  if (const json* reasons = Find(j, "verdict_reasons"); reasons && reasons->is_array()) {
    v.verdict_reasons.emplace();
    for (const json& r : *reasons) {
      if (r.is_string() || r.is_object()) v.verdict_reasons->push_back(r.get<VerdictReason>());
    }
  }
  Read(j, "held_out_rms_px", v.held_out_rms_px);
  Read(j, "intrinsics", v.intrinsics);
  Read(j, "intrinsics_std", v.intrinsics_std);
}

void to_json(json& j, const ActiveSummary& v) {
  j = json::object();
  Write(j, "id", v.id);
  Write(j, "activated_at", v.activated_at);
  Write(j, "rms_px", v.rms_px);
  Write(j, "verdict", v.verdict);
}

void from_json(const json& j, ActiveSummary& v) {
  v = {};
  Read(j, "id", v.id);
  Read(j, "activated_at", v.activated_at);
  Read(j, "rms_px", v.rms_px);
  Read(j, "verdict", v.verdict);
}

void to_json(json& j, const VerificationSummary& v) {
  j = json::object();
  WriteNullable(j, "verdict", v.verdict);
  Write(j, "verified_at", v.verified_at);
  Write(j, "calibration_id", v.calibration_id);
  Write(j, "error", v.error);
  Write(j, "reasons", v.reasons);
  Write(j, "views", v.views);
  Write(j, "trigger", v.trigger);
  Write(j, "residual_rms_px", v.residual_rms_px);
  Write(j, "residual_ratio", v.residual_ratio);
  Write(j, "significance_sigma", v.significance_sigma);
  Write(j, "projection_rms_px", v.projection_rms_px);
}

void from_json(const json& j, VerificationSummary& v) {
  v = {};
  Read(j, "verdict", v.verdict);
  Read(j, "verified_at", v.verified_at);
  Read(j, "calibration_id", v.calibration_id);
  Read(j, "error", v.error);
  ReadList(j, "reasons", v.reasons);
  Read(j, "views", v.views);
  Read(j, "trigger", v.trigger);
  Read(j, "residual_rms_px", v.residual_rms_px);
  Read(j, "residual_ratio", v.residual_ratio);
  Read(j, "significance_sigma", v.significance_sigma);
  Read(j, "projection_rms_px", v.projection_rms_px);
}

void to_json(json& j, const VerificationProgress& v) {
  j = json::object();
  Write(j, "kept", v.kept);
  Write(j, "target", v.target);
}

void from_json(const json& j, VerificationProgress& v) {
  v = {};
  Read(j, "kept", v.kept);
  Read(j, "target", v.target);
}

void to_json(json& j, const HttpStatus& v) {
  j = json::object();
  Write(j, "url", v.url);
  Write(j, "token_file", v.token_file);
}

void from_json(const json& j, HttpStatus& v) {
  v = {};
  Read(j, "url", v.url);
  Read(j, "token_file", v.token_file);
}

void to_json(json& j, const Counters& v) {
  j = json::object();
  Write(j, "views_kept", v.views_kept);
  Write(j, "views_rejected", v.views_rejected);
  Write(j, "calibrations", v.calibrations);
  Write(j, "activations", v.activations);
  Write(j, "verifications", v.verifications);
}

void from_json(const json& j, Counters& v) {
  v = {};
  Read(j, "views_kept", v.views_kept);
  ReadMap(j, "views_rejected", v.views_rejected);
  ReadMap(j, "calibrations", v.calibrations);
  Read(j, "activations", v.activations);
  ReadMap(j, "verifications", v.verifications);
}

void to_json(json& j, const MqttStatus& v) {
  j = json::object();
  Write(j, "broker", v.broker);
  Write(j, "topic_prefix", v.topic_prefix);
  Write(j, "connected", v.connected);
  Write(j, "connects", v.connects);
  Write(j, "published", v.published);
  Write(j, "status_dropped", v.status_dropped);
  Write(j, "events_dropped", v.events_dropped);
  Write(j, "queued", v.queued);
  Write(j, "commands", v.commands);
  Write(j, "last_error", v.last_error);
}

void from_json(const json& j, MqttStatus& v) {
  v = {};
  Read(j, "broker", v.broker);
  Read(j, "topic_prefix", v.topic_prefix);
  Read(j, "connected", v.connected);
  Read(j, "connects", v.connects);
  Read(j, "published", v.published);
  Read(j, "status_dropped", v.status_dropped);
  Read(j, "events_dropped", v.events_dropped);
  Read(j, "queued", v.queued);
  Read(j, "commands", v.commands);
  Read(j, "last_error", v.last_error);
}

void to_json(json& j, const Failure& v) {
  j = json::object();
  Write(j, "message", v.message);
}

void from_json(const json& j, Failure& v) {
  v = {};
  const json* message = Find(j, "message");
  if (message == nullptr) return;
  if (message->is_string()) {
    v.message = message->get<std::string>();
  } else if (message->is_number()) {
    v.message = message->dump();
  }
}

void to_json(json& j, const Status& v) {
  j = json::object();
  Write(j, "state", v.state);
  Write(j, "state_since", v.state_since);
  Write(j, "camera", v.camera);
  Write(j, "capture", v.capture);
  Write(j, "optimizer", v.optimizer);
  WriteNullable(j, "result", v.result);
  WriteNullable(j, "active", v.active);
  Write(j, "history", v.history);
  WriteNullable(j, "verification", v.verification);
  Write(j, "verification_progress", v.verification_progress);
  Write(j, "failure", v.failure);
  Write(j, "http", v.http);
  Write(j, "counters", v.counters);
  Write(j, "mqtt", v.mqtt);
  Write(j, "error", v.error);
}

void from_json(const json& j, Status& v) {
  v = {};
  Read(j, "state", v.state);
  Read(j, "state_since", v.state_since);
  Read(j, "camera", v.camera);
  Read(j, "capture", v.capture);
  Read(j, "optimizer", v.optimizer);
  Read(j, "result", v.result);
  Read(j, "active", v.active);
  Read(j, "history", v.history);
  Read(j, "verification", v.verification);
  Read(j, "verification_progress", v.verification_progress);
  // Any non-null "failure" says something failed, even when it cannot be read.
  if (const json* failure = Find(j, "failure")) v.failure = failure->get<Failure>();
  Read(j, "http", v.http);
  Read(j, "counters", v.counters);
  Read(j, "mqtt", v.mqtt);
  Read(j, "error", v.error);
}

void to_json(json& j, const StateEvent& v) {
  j = json::object();
  Write(j, "state", v.state);
  Write(j, "previous", v.previous);
  Write(j, "reason", v.reason);
  Write(j, "status", v.status);
}

void from_json(const json& j, StateEvent& v) {
  v = {};
  Read(j, "state", v.state);
  Read(j, "previous", v.previous);
  Read(j, "reason", v.reason);
  Read(j, "status", v.status);
}

void to_json(json& j, const ViewEvent& v) {
  j = json::object();
  Write(j, "frame", v.frame);
  Write(j, "kept", v.kept);
  Write(j, "verification", v.verification);
  Write(j, "reason", v.reason);
  Write(j, "kept_count", v.kept_count);
  Write(j, "coverage", v.coverage);
  Write(j, "ready", v.ready);
  Write(j, "missing", v.missing);
}

void from_json(const json& j, ViewEvent& v) {
  v = {};
  Read(j, "frame", v.frame);
  Read(j, "kept", v.kept);
  Read(j, "verification", v.verification);
  Read(j, "reason", v.reason);
  Read(j, "kept_count", v.kept_count);
  Read(j, "coverage", v.coverage);
  Read(j, "ready", v.ready);
  ReadList(j, "missing", v.missing);
}

void to_json(json& j, const ProgressEvent& v) {
  j = json::object();
  Write(j, "phase", v.phase);
  Write(j, "iteration", v.iteration);
  Write(j, "iterations", v.iterations);
  Write(j, "best_fitness", v.best_fitness);
  Write(j, "evaluations", v.evaluations);
  Write(j, "parameters", v.parameters);
}

void from_json(const json& j, ProgressEvent& v) {
  v = {};
  Read(j, "phase", v.phase);
  Read(j, "iteration", v.iteration);
  Read(j, "iterations", v.iterations);
  Read(j, "best_fitness", v.best_fitness);
  Read(j, "evaluations", v.evaluations);
  Read(j, "parameters", v.parameters);
}

void to_json(json& j, const ResultEvent& v) {
  j = json::object();
  Write(j, "activated", v.activated);
  Write(j, "activated_at", v.activated_at);
  WriteNullable(j, "result", v.result);
}

void from_json(const json& j, ResultEvent& v) {
  v = {};
  Read(j, "activated", v.activated);
  Read(j, "activated_at", v.activated_at);
  Read(j, "result", v.result);
}

std::optional<std::string> EventKindOf(const json& message) {
  const json* kind = Find(message, "event");
  if (kind == nullptr || !kind->is_string()) return std::nullopt;
  return kind->get<std::string>();
}

json EventPayloadOf(const json& message) {
  json payload = message.is_object() ? message : json::object();
  payload.erase("event");
  return payload;
}

const json& StatusObjectOf(const json& reply) {
  const json* status = Find(reply, "status");
  if (status != nullptr && status->is_object() && Find(reply, "state") == nullptr) return *status;
  return reply;
}

}  // namespace calibd::protocol
