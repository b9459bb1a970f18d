// Status and event assembly: the `status` reply (and the `status` member of `state` events)
// and the event payloads, built from snapshots the service's pieces take of themselves
// (Acquisition::Figures, CapturePipeline::SnapshotLocked, CalibrationWorker::snapshot, the
// state machine's own fields). Pure functions of their inputs: no lock, no thread, no I/O, so
// every field can be tested from a hand-made snapshot (tests/daemon/service_status_test.cpp).
//
// The status fields, as the protocol documents them (README "Status"): state, state_since,
// camera, capture, optimizer, result, active, history, verification, and
//   - failure.message: why the last calibration failed, in state failed;
//   - verification_progress {kept, target} while verifying;
//   - camera.error, camera.last_unreadable, camera.last_invalid when there is one;
//   - capture.next_pose, capture.uncertainty, capture.error, capture.session_save_error when
//     there is one;
//   - counters (always: totals since the start) and camera.latency (once a frame was
//     processed). Never "error" at the top level: an ok reply reserves it for failures.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/calibration.h"
#include "core/calibration_document.h"
#include "core/capture_scheduler.h"
#include "core/verification.h"
#include "daemon/config.h"
#include "drivers/frame_source.h"
#include "protocol/status.h"

namespace calibd {

enum class ServiceState { kIdle, kCapturing, kCalibrating, kDone, kFailed, kVerifying };
const char* ServiceStateName(ServiceState state);  // "idle", "capturing", ...

// The camera figures (Acquisition::Figures()).
struct CameraFigures {
  bool connected = false;
  std::string error;  // why the camera cannot be opened or started; "" when streaming
  SourceState state = SourceState::kClosed;
  SourceStatistics stats;
  uint64_t frames = 0;       // frames received since the start
  uint64_t invalid = 0;      // refused before detection (CheckFrameImage) or failed processing
  std::string last_invalid;  // "frame 12: ..." of the latest of them
  double fps = 0.0;          // smoothed arrival rate, Hz
};

// The capture figures (CapturePipeline::SnapshotLocked()).
struct CaptureSnapshot {
  int target = 0;                           // capture.min_views
  std::optional<CaptureGuidance> guidance;  // none before the first frame of a session
  // The intermediate calibration's uncertainty, when the scheduler needs it and has one.
  bool has_uncertainty = false;
  int uncertainty_views = 0;
  double focal_std_fraction = 0.0;
  double principal_std_px = 0.0;
  double max_focal_std_fraction = 0.0;  // the readiness bounds (0: not a rule)
  double max_principal_std_px = 0.0;
  uint64_t frames_wrong_size = 0;
  uint64_t detections_reused = 0;
  uint64_t fits_skipped = 0;
  std::string error;               // frames of another size than the session's
  std::string session_save_error;  // why the last session save failed
};

// The optimizer figures (CalibrationWorker::snapshot()).
struct OptimizerSnapshot {
  bool running = false;
  CalibrationProgress progress;
};

// status.counters' outcomes of a calibration (protocol/status.h Counters::calibrations).
inline constexpr const char* kCalibrationOutcomes[] = {"pass", "fail", "failed", "cancelled"};
// status.counters' key for a verification that could not decide.
inline constexpr char kUndecidedVerification[] = "undecided";

// Totals since the daemon started (status.counters), each counted under the service mutex
// where it happens: views by the capture pipeline, calibrations and activations by the
// service, verifications by the verification runner. A map holds only what was counted;
// BuildStatus adds the missing keys as 0.
struct ServiceCounters {
  uint64_t views_kept = 0;
  std::map<std::string, uint64_t> views_rejected;  // by RejectReasonName
  std::map<std::string, uint64_t> calibrations;    // by kCalibrationOutcomes
  uint64_t activations = 0;
  std::map<std::string, uint64_t> verifications;  // by VerdictName, or kUndecidedVerification
};

// status.camera.latency from the latest frames' processing times (`window_ms`, any order)
// and the totals since the start; none when no frame was processed.
std::optional<protocol::FrameLatency> FrameLatencyOf(std::vector<double> window_ms, uint64_t frames,
                                                     double total_ms);

struct StatusInputs {
  ServiceState state = ServiceState::kIdle;
  std::string state_since;  // UTC, ISO 8601 with ms
  std::string failure;      // why the last calibration failed (shown in state failed)
  CameraConfig::Source source = CameraConfig::Source::kReplay;
  CameraFigures camera;
  CaptureSnapshot capture;
  CalibrationMethod method = CalibrationMethod::kHybrid;
  bool select_model = false;  // calibration.model "auto"
  LensModel model = LensModel::kOpenCv5;
  OptimizerSnapshot optimizer;
  const CalibrationDocument* candidate = nullptr;  // the candidate, null when none
  const CalibrationDocument* active = nullptr;     // the active calibration, null when none
  int history = 0;
  // The latest verification's summary (VerificationRunner::SummaryLocked), none before one.
  std::optional<protocol::VerificationSummary> verification;
  std::optional<std::pair<int, int>> verification_progress;  // kept, target while verifying
  std::optional<protocol::HttpStatus> http;  // the HTTP server, when the daemon runs one
  ServiceCounters counters;
  std::optional<protocol::FrameLatency> latency;  // none before the first frame
  std::optional<protocol::MqttStatus> mqtt;       // the MQTT client, when the daemon runs one
};

// The status object, filled as protocol/status.h documents it (serialized once, by the caller).
protocol::Status BuildStatus(const StatusInputs& in);

// status.result and the `result` event's "result": the candidate's summary, from its members
// (the fields protocol/status.h documents; "verdict", "verdict_reasons" and "intrinsics" are
// always set, as a document to_json wrote always has them).
protocol::ResultSummary ResultSummaryOf(const CalibrationDocument& candidate);
// status.active: id, activated_at, rms_px, verdict of the active calibration.
protocol::ActiveSummary ActiveSummaryOf(const CalibrationDocument& active);
// status.verification, a `drift` event and a verification trend entry: the summary of a
// verification that decided (`result.usable`) or could not (verdict null, `error` set), from
// the result's members and what the runner knows of it.
protocol::VerificationSummary VerificationSummaryOf(const VerificationResult& result,
                                                    const std::string& verified_at, int views,
                                                    const std::string& trigger);
// The summary of a verification that could not run (frames of another size, ...).
protocol::VerificationSummary FailedVerificationSummary(const std::string& error,
                                                        const std::string& verified_at);

// Event payloads.
protocol::StateEvent StateEventData(ServiceState next, ServiceState previous,
                                    const std::string& why, protocol::Status status);
protocol::ProgressEvent ProgressEventData(const CalibrationProgress& progress);
// A `view` event for a frame the scheduler rejected (kept false).
protocol::ViewEvent RejectedViewEventData(uint64_t frame_id, RejectReason reason, int kept_count,
                                          double coverage);
// A `view` event for a kept view of the capture session.
protocol::ViewEvent KeptViewEventData(const CapturedView& view, const CaptureGuidance& guidance);
// A `view` event for a fresh view kept by a verification.
protocol::ViewEvent VerificationViewEventData(const CapturedView& view, int kept_count);
// A `result` event: a calibration finished (activated empty) or was activated (as the
// calibration `activated`, at `activated_at`).
protocol::ResultEvent ResultEventData(const CalibrationDocument& candidate,
                                      const std::string& activated = "",
                                      const std::string& activated_at = "");

// Now in UTC, ISO 8601 with milliseconds ("2026-12-13T18:15:00.123Z"): state_since,
// finished_at, verified_at.
std::string UtcNowIso();

}  // namespace calibd
