#include "daemon/service_status.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>

namespace calibd {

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

protocol::ResultSummary ResultSummaryOf(const CalibrationDocument& d) {
  protocol::ResultSummary s;
  s.rms_px = d.rms_px;
  s.method = d.method;
  s.model = LensModelName(d.intrinsics.model);
  if (d.model_selection) s.model_reason = d.model_selection->reason;
  s.termination = d.termination;
  s.finished_at = d.finished_at;
  s.views = d.views.size();
  s.verdict = d.verdict;
  s.verdict_reasons.emplace();
  for (const VerdictReason& r : d.verdict_reasons) {
    protocol::VerdictReason reason;
    if (r.check) {
      reason.figure = r.check->figure;
      reason.value = r.check->value;
      reason.limit = r.check->limit;
      reason.rule = r.check->rule;
      reason.passed = r.check->passed;
      reason.message = r.check->message;
    } else {
      reason.text = r.text;
    }
    s.verdict_reasons->push_back(std::move(reason));
  }
  if (d.HasValidation()) s.held_out_rms_px = d.validation.held_out_rms_px;
  // Exactly the model's parameters (opencv5: the ten it always had).
  static_assert(
      [] {
        if (std::size(protocol::kIntrinsicsFields) != CameraIntrinsics::kNumParams) return false;
        for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
          if (std::string_view(protocol::kIntrinsicsFields[i].name) !=
              CameraIntrinsics::kParamNames[i]) {
            return false;
          }
        }
        return true;
      }(),
      "protocol::Intrinsics names core's parameters in core's packed order");
  const CameraIntrinsics& k = d.intrinsics;
  const auto values = k.ToArray();
  s.intrinsics.emplace();
  if (d.uncertainty.ok) s.intrinsics_std.emplace();
  for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
    if (!ModelHasParam(k.model, i)) continue;
    const auto member = protocol::kIntrinsicsFields[i].member;
    (*s.intrinsics).*member = values[i];
    if (d.uncertainty.ok)
      (*s.intrinsics_std).*member = d.uncertainty.StdOf(CameraIntrinsics::kParamNames[i]);
  }
  return s;
}

protocol::ActiveSummary ActiveSummaryOf(const CalibrationDocument& d) {
  protocol::ActiveSummary a;
  a.id = d.id;
  a.activated_at = d.activated_at;
  a.rms_px = d.rms_px;
  a.verdict = d.verdict;
  return a;
}

protocol::VerificationSummary VerificationSummaryOf(const VerificationResult& r,
                                                    const std::string& verified_at, int views,
                                                    const std::string& trigger) {
  if (!r.usable) return FailedVerificationSummary(r.error, verified_at);
  protocol::VerificationSummary s;
  s.verdict = VerdictName(r.verdict);
  s.verified_at = verified_at;
  s.calibration_id = r.calibration_id;
  if (!r.error.empty()) s.error = r.error;
  s.reasons = r.reasons;
  s.views = views;
  s.trigger = trigger;
  s.residual_rms_px = r.residuals.rms_px;
  s.residual_ratio = r.residuals.residual_ratio;
  if (r.refit.run) {
    s.significance_sigma = r.refit.significance_sigma;
    s.projection_rms_px = r.refit.projection_rms_px;
  }
  return s;
}

protocol::VerificationSummary FailedVerificationSummary(const std::string& error,
                                                        const std::string& verified_at) {
  protocol::VerificationSummary s;  // verdict unset: null on the wire
  s.verified_at = verified_at;
  s.calibration_id = "";
  if (!error.empty()) s.error = error;
  return s;
}

std::optional<protocol::FrameLatency> FrameLatencyOf(std::vector<double> window_ms, uint64_t frames,
                                                     double total_ms) {
  if (window_ms.empty()) return std::nullopt;
  std::sort(window_ms.begin(), window_ms.end());
  const size_t n = window_ms.size();
  // Nearest rank: the smallest value with at least q of the samples at or below it.
  auto quantile = [&](double q) {
    const auto rank = static_cast<size_t>(std::ceil(q * static_cast<double>(n)));
    return window_ms[std::clamp<size_t>(rank, 1, n) - 1];
  };
  protocol::FrameLatency l;
  l.samples = static_cast<int>(n);
  l.p50_ms = quantile(0.50);
  l.p99_ms = quantile(0.99);
  l.max_ms = window_ms.back();
  l.frames = frames;
  l.total_ms = total_ms;
  return l;
}

protocol::Status BuildStatus(const StatusInputs& in) {
  const CameraFigures& cam = in.camera;
  protocol::CameraStatus camera;
  camera.source = CameraSourceName(in.source);
  camera.connected = cam.connected;
  camera.state = SourceStateName(cam.state);
  camera.frames = cam.frames;
  camera.incomplete = cam.stats.num_incomplete;
  camera.skipped = cam.stats.num_skipped;
  camera.underruns = cam.stats.num_underruns;
  camera.unreadable = cam.stats.num_unreadable;
  camera.invalid = cam.invalid;
  camera.fps = std::round(cam.fps * 100.0) / 100.0;
  if (!cam.error.empty()) camera.error = cam.error;
  if (!cam.stats.last_unreadable.empty()) camera.last_unreadable = cam.stats.last_unreadable;
  if (!cam.last_invalid.empty()) camera.last_invalid = cam.last_invalid;
  camera.latency = in.latency;

  const CaptureSnapshot& cs = in.capture;
  protocol::CaptureStatus capture;
  capture.target = cs.target;
  if (cs.guidance) {
    const CaptureGuidance& g = *cs.guidance;
    capture.kept = g.num_kept;
    capture.coverage = g.coverage;
    capture.border_coverage = g.border_coverage;
    capture.ready = g.ready;
    capture.missing = g.missing;
    capture.rejected = g.rejected;
    capture.frames_seen = g.frames_seen;
    if (g.next_pose.valid) capture.next_pose = g.next_pose.text;
    if (cs.has_uncertainty) {
      capture.uncertainty =
          protocol::CaptureUncertainty{cs.uncertainty_views, cs.focal_std_fraction,
                                       cs.principal_std_px, std::nullopt, std::nullopt};
      if (cs.max_focal_std_fraction > 0) {
        capture.uncertainty->max_focal_std_fraction = cs.max_focal_std_fraction;
      }
      if (cs.max_principal_std_px > 0) {
        capture.uncertainty->max_principal_std_px = cs.max_principal_std_px;
      }
    }
  } else {
    capture.kept = 0;
    capture.coverage = 0.0;
    capture.border_coverage = 0.0;
    capture.ready = false;
    capture.missing = std::vector<std::string>{"no frame seen yet"};
    capture.rejected = std::map<std::string, int>{};
    capture.frames_seen = 0;
  }
  capture.frames_wrong_size = cs.frames_wrong_size;
  capture.detections_reused = cs.detections_reused;
  capture.fits_skipped = cs.fits_skipped;
  if (!cs.error.empty()) capture.error = cs.error;
  if (!cs.session_save_error.empty()) capture.session_save_error = cs.session_save_error;

  const CalibrationProgress& p = in.optimizer.progress;
  protocol::OptimizerStatus optimizer;
  optimizer.method = CalibrationMethodName(in.method);
  optimizer.model = in.select_model ? "auto" : LensModelName(in.model);
  optimizer.running = in.optimizer.running;
  optimizer.phase = p.phase;
  optimizer.iteration = p.iteration;
  optimizer.iterations = p.iterations;
  optimizer.best_fitness = p.best_sse_px2;
  optimizer.evaluations = p.num_evaluations;

  protocol::Status status;
  status.state = ServiceStateName(in.state);
  status.state_since = in.state_since;
  status.camera = std::move(camera);
  status.capture = std::move(capture);
  status.optimizer = std::move(optimizer);
  if (in.candidate) status.result = ResultSummaryOf(*in.candidate);  // else null
  if (in.active) status.active = ActiveSummaryOf(*in.active);        // else null
  status.history = in.history;
  status.verification = in.verification;  // null when none
  if (in.verification_progress) {
    status.verification_progress = protocol::VerificationProgress{
        static_cast<uint64_t>(in.verification_progress->first), in.verification_progress->second};
  }
  // Not "error": a reply reserves it for failures, and status is an ok reply.
  if (in.state == ServiceState::kFailed && !in.failure.empty()) {
    status.failure = protocol::Failure{in.failure};
  }
  status.http = in.http;

  // Every key of every map, 0 until counted, so that a Prometheus series exists from the
  // start (a rate over a series that appears late misses its first increase).
  const ServiceCounters& c = in.counters;
  protocol::Counters counters;
  counters.views_kept = c.views_kept;
  counters.views_rejected = c.views_rejected;
  for (const auto& [reason, name] : kRejectReasonNames) {
    if (reason != RejectReason::kNone) counters.views_rejected->emplace(name, 0);
  }
  counters.calibrations = c.calibrations;
  for (const char* outcome : kCalibrationOutcomes) counters.calibrations->emplace(outcome, 0);
  counters.activations = c.activations;
  counters.verifications = c.verifications;
  for (const auto& [verdict, name] : kVerdictNames) counters.verifications->emplace(name, 0);
  counters.verifications->emplace(kUndecidedVerification, 0);
  status.counters = std::move(counters);
  status.mqtt = in.mqtt;
  return status;
}

protocol::StateEvent StateEventData(ServiceState next, ServiceState previous,
                                    const std::string& why, protocol::Status status) {
  protocol::StateEvent e;
  e.state = ServiceStateName(next);
  e.previous = ServiceStateName(previous);
  e.reason = why;
  e.status = std::move(status);
  return e;
}

protocol::ProgressEvent ProgressEventData(const CalibrationProgress& p) {
  // The event names opencv5's ten parameters, the first ten of the packed vector.
  static_assert(CameraIntrinsics::kNumOpenCv5Params == 10, "the event names ten parameters");
  protocol::ProgressEvent e;
  e.phase = p.phase;
  e.iteration = p.iteration;
  e.iterations = p.iterations;
  e.best_fitness = p.best_sse_px2;
  e.evaluations = p.num_evaluations;
  e.parameters.emplace();
  for (int i = 0; i < CameraIntrinsics::kNumOpenCv5Params; ++i) {
    (*e.parameters).*protocol::kIntrinsicsFields[i].member = p.params[i];
  }
  return e;
}

protocol::ViewEvent RejectedViewEventData(uint64_t frame_id, RejectReason reason, int kept_count,
                                          double coverage) {
  protocol::ViewEvent e;
  e.frame = frame_id;
  e.kept = false;
  e.reason = RejectReasonName(reason);
  e.kept_count = kept_count;
  e.coverage = coverage;
  return e;
}

protocol::ViewEvent KeptViewEventData(const CapturedView& view, const CaptureGuidance& g) {
  protocol::ViewEvent e;
  e.frame = view.frame_id;
  e.kept = true;
  e.reason = view.reason;
  e.kept_count = g.num_kept;
  e.coverage = g.coverage;
  e.ready = g.ready;
  e.missing = g.missing;
  return e;
}

protocol::ViewEvent VerificationViewEventData(const CapturedView& view, int kept_count) {
  protocol::ViewEvent e;
  e.frame = view.frame_id;
  e.kept = true;
  e.verification = true;
  e.reason = view.reason;
  e.kept_count = kept_count;
  return e;
}

protocol::ResultEvent ResultEventData(const CalibrationDocument& candidate,
                                      const std::string& activated,
                                      const std::string& activated_at) {
  protocol::ResultEvent e;
  if (!activated.empty()) {
    e.activated = activated;
    e.activated_at = activated_at;
  }
  e.result = ResultSummaryOf(candidate);
  return e;
}

}  // namespace calibd
