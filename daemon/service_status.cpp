#include "daemon/service_status.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>

namespace calibd {

using nlohmann::json;

const char* ServiceStateName(ServiceState state) {
  switch (state) {
    case ServiceState::kIdle:
      return "idle";
    case ServiceState::kCapturing:
      return "capturing";
    case ServiceState::kCalibrating:
      return "calibrating";
    case ServiceState::kDone:
      return "done";
    case ServiceState::kFailed:
      return "failed";
    case ServiceState::kVerifying:
      return "verifying";
  }
  return "unknown";
}

std::string UtcNowIso() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t t = std::chrono::system_clock::to_time_t(now);
  const int ms = static_cast<int>(
      std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() % 1000);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[80];
  std::snprintf(buf, sizeof(buf), "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, ms);
  return buf;
}

double NumberOr(const json& doc, const char* key, double fallback) {
  if (!doc.is_object()) return fallback;
  const auto it = doc.find(key);
  return it != doc.end() && it->is_number() ? it->get<double>() : fallback;
}

std::string StringOr(const json& doc, const char* key, const std::string& fallback) {
  if (!doc.is_object()) return fallback;
  const auto it = doc.find(key);
  return it != doc.end() && it->is_string() ? it->get<std::string>() : fallback;
}

bool BoolOr(const json& doc, const char* key, bool fallback) {
  if (!doc.is_object()) return fallback;
  const auto it = doc.find(key);
  return it != doc.end() && it->is_boolean() ? it->get<bool>() : fallback;
}

json ResultSummary(const json& candidate) {
  if (!candidate.is_object()) return nullptr;
  const auto views = candidate.find("views");
  json s = {{"rms_px", NumberOr(candidate, "rms_px", 0.0)},
            {"method", StringOr(candidate, "method", "")},
            {"termination", StringOr(candidate, "termination", "")},
            {"finished_at", StringOr(candidate, "finished_at", "")},
            {"views", views != candidate.end() && views->is_array() ? views->size() : 0}};
  if (candidate.contains("verdict")) s["verdict"] = candidate["verdict"];
  if (candidate.contains("verdict_reasons")) s["verdict_reasons"] = candidate["verdict_reasons"];
  if (candidate.contains("validation") && candidate["validation"].is_object()) {
    const json& v = candidate["validation"];
    if (v.contains("held_out_rms_px")) s["held_out_rms_px"] = v["held_out_rms_px"];
  }
  if (candidate.contains("intrinsics")) s["intrinsics"] = candidate["intrinsics"];
  return s;
}

json ActiveSummary(const json& active) {
  if (!active.is_object()) return nullptr;
  json a = {{"id", StringOr(active, "id", "")},
            {"activated_at", StringOr(active, "activated_at", "")},
            {"rms_px", NumberOr(active, "rms_px", 0.0)}};
  if (active.contains("verdict")) a["verdict"] = active["verdict"];
  return a;
}

json VerificationSummary(const json& v) {
  if (!v.is_object()) return nullptr;
  json s = {{"verdict", v.value("verdict", json(nullptr))},
            {"verified_at", StringOr(v, "verified_at", "")},
            {"calibration_id", StringOr(v, "calibration_id", "")}};
  if (v.contains("error") && !v["error"].is_null() && v["error"] != "") s["error"] = v["error"];
  if (v.contains("reasons")) s["reasons"] = v["reasons"];
  if (v.contains("views")) s["views"] = v["views"];
  if (v.contains("trigger")) s["trigger"] = v["trigger"];
  if (v.contains("residuals") && v["residuals"].is_object()) {
    s["residual_rms_px"] = NumberOr(v["residuals"], "rms_px", 0.0);
    s["residual_ratio"] = NumberOr(v["residuals"], "residual_ratio", 0.0);
  }
  if (v.contains("refit") && BoolOr(v["refit"], "run", false)) {
    s["significance_sigma"] = NumberOr(v["refit"], "significance_sigma", 0.0);
    s["projection_rms_px"] = NumberOr(v["refit"], "projection_rms_px", 0.0);
  }
  return s;
}

json BuildStatus(const StatusInputs& in) {
  const CameraFigures& cam = in.camera;
  json camera = {{"source", CameraSourceName(in.source)},
                 {"connected", cam.connected},
                 {"state", SourceStateName(cam.state)},
                 {"frames", cam.frames},
                 {"incomplete", cam.stats.num_incomplete},
                 {"skipped", cam.stats.num_skipped},
                 {"underruns", cam.stats.num_underruns},
                 {"unreadable", cam.stats.num_unreadable},
                 {"invalid", cam.invalid},
                 {"fps", std::round(cam.fps * 100.0) / 100.0}};
  if (!cam.error.empty()) camera["error"] = cam.error;
  if (!cam.stats.last_unreadable.empty()) camera["last_unreadable"] = cam.stats.last_unreadable;
  if (!cam.last_invalid.empty()) camera["last_invalid"] = cam.last_invalid;

  const CaptureSnapshot& cs = in.capture;
  json capture = {{"kept", 0},
                  {"target", cs.target},
                  {"coverage", 0.0},
                  {"border_coverage", 0.0},
                  {"ready", false},
                  {"missing", json::array()},
                  {"rejected", json::object()},
                  {"frames_seen", 0}};
  if (cs.guidance) {
    const CaptureGuidance& g = *cs.guidance;
    capture["kept"] = g.num_kept;
    capture["coverage"] = g.coverage;
    capture["border_coverage"] = g.border_coverage;
    capture["ready"] = g.ready;
    capture["missing"] = g.missing;
    capture["rejected"] = g.rejected;
    capture["frames_seen"] = g.frames_seen;
    if (g.next_pose.valid) capture["next_pose"] = g.next_pose.text;
    if (cs.has_uncertainty) {
      capture["uncertainty"] = {{"views", cs.uncertainty_views},
                                {"focal_std_fraction", cs.focal_std_fraction},
                                {"principal_std_px", cs.principal_std_px}};
    }
  } else {
    capture["missing"] = json::array({"no frame seen yet"});
  }
  capture["frames_wrong_size"] = cs.frames_wrong_size;
  if (!cs.error.empty()) capture["error"] = cs.error;
  if (!cs.session_save_error.empty()) capture["session_save_error"] = cs.session_save_error;

  const CalibrationProgress& p = in.optimizer.progress;
  json optimizer = {{"method", CalibrationMethodName(in.method)},
                    {"running", in.optimizer.running},
                    {"phase", p.phase},
                    {"iteration", p.iteration},
                    {"iterations", p.iterations},
                    {"best_fitness", p.best_sse_px2},
                    {"evaluations", p.num_evaluations}};

  json status = {{"state", ServiceStateName(in.state)},
                 {"state_since", in.state_since},
                 {"camera", camera},
                 {"capture", capture},
                 {"optimizer", optimizer},
                 {"result", in.candidate ? ResultSummary(*in.candidate) : json(nullptr)},
                 {"active", in.active ? ActiveSummary(*in.active) : json(nullptr)},
                 {"history", in.history},
                 {"verification", in.verification}};
  if (in.verification_progress) {
    status["verification_progress"] = {{"kept", in.verification_progress->first},
                                       {"target", in.verification_progress->second}};
  }
  // Not "error": a reply reserves it for failures, and status is an ok reply.
  if (in.state == ServiceState::kFailed && !in.failure.empty()) {
    status["failure"] = {{"message", in.failure}};
  }
  return status;
}

json StateEventData(ServiceState next, ServiceState previous, const std::string& why, json status) {
  return {{"state", ServiceStateName(next)},
          {"previous", ServiceStateName(previous)},
          {"reason", why},
          {"status", std::move(status)}};
}

json ProgressEventData(const CalibrationProgress& p) {
  static const char* const kParamNames[CameraIntrinsics::kNumParams] = {
      "fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2", "k3"};
  json params = json::object();
  for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) params[kParamNames[i]] = p.params[i];
  return {{"phase", p.phase},
          {"iteration", p.iteration},
          {"iterations", p.iterations},
          {"best_fitness", p.best_sse_px2},
          {"evaluations", p.num_evaluations},
          {"parameters", params}};
}

json RejectedViewEventData(uint64_t frame_id, RejectReason reason, int kept_count,
                           double coverage) {
  return {{"frame", frame_id},
          {"kept", false},
          {"reason", RejectReasonName(reason)},
          {"kept_count", kept_count},
          {"coverage", coverage}};
}

json KeptViewEventData(const CapturedView& view, const CaptureGuidance& g) {
  return {{"frame", view.frame_id},   {"kept", true},           {"reason", view.reason},
          {"kept_count", g.num_kept}, {"coverage", g.coverage}, {"ready", g.ready},
          {"missing", g.missing}};
}

json VerificationViewEventData(const CapturedView& view, int kept_count) {
  return {{"frame", view.frame_id},
          {"kept", true},
          {"verification", true},
          {"reason", view.reason},
          {"kept_count", kept_count}};
}

}  // namespace calibd
