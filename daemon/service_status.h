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
//     there is one. Never "error" at the top level: an ok reply reserves it for failures.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/calibration.h"
#include "core/capture_scheduler.h"
#include "daemon/config.h"
#include "drivers/frame_source.h"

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
  uint64_t frames_wrong_size = 0;
  std::string error;               // frames of another size than the session's
  std::string session_save_error;  // why the last session save failed
};

// The optimizer figures (CalibrationWorker::snapshot()).
struct OptimizerSnapshot {
  bool running = false;
  CalibrationProgress progress;
};

struct StatusInputs {
  ServiceState state = ServiceState::kIdle;
  std::string state_since;  // UTC, ISO 8601 with ms
  std::string failure;      // why the last calibration failed (shown in state failed)
  CameraConfig::Source source = CameraConfig::Source::kReplay;
  CameraFigures camera;
  CaptureSnapshot capture;
  CalibrationMethod method = CalibrationMethod::kHybrid;
  OptimizerSnapshot optimizer;
  const nlohmann::json* candidate = nullptr;  // the candidate document, null/none when absent
  const nlohmann::json* active = nullptr;     // the active document, null/none when absent
  int history = 0;
  nlohmann::json verification;  // VerificationSummary of the latest, null when none
  std::optional<std::pair<int, int>> verification_progress;  // kept, target while verifying
};

// The status object.
nlohmann::json BuildStatus(const StatusInputs& in);

// status.result and the `result` event's "result": the candidate's summary (null when none).
nlohmann::json ResultSummary(const nlohmann::json& candidate);
// status.active: id, activated_at, rms_px, verdict of the active document (null when none).
nlohmann::json ActiveSummary(const nlohmann::json& active);
// status.verification, a `drift` event and a verification trend entry: the summary of one
// verification document (null when none).
nlohmann::json VerificationSummary(const nlohmann::json& verification);

// Event payloads.
nlohmann::json StateEventData(ServiceState next, ServiceState previous, const std::string& why,
                              nlohmann::json status);
nlohmann::json ProgressEventData(const CalibrationProgress& progress);
// A `view` event for a frame the scheduler rejected (kept false).
nlohmann::json RejectedViewEventData(uint64_t frame_id, RejectReason reason, int kept_count,
                                     double coverage);
// A `view` event for a kept view of the capture session.
nlohmann::json KeptViewEventData(const CapturedView& view, const CaptureGuidance& guidance);
// A `view` event for a fresh view kept by a verification.
nlohmann::json VerificationViewEventData(const CapturedView& view, int kept_count);

// Now in UTC, ISO 8601 with milliseconds ("2026-12-13T18:15:00.123Z"): state_since,
// finished_at, verified_at.
std::string UtcNowIso();

// Reading a document that came from a file or a peer: the member `key`, or `fallback` when it
// is missing or of another type (json::value throws on a type mismatch).
double NumberOr(const nlohmann::json& doc, const char* key, double fallback);
std::string StringOr(const nlohmann::json& doc, const char* key, const std::string& fallback);
bool BoolOr(const nlohmann::json& doc, const char* key, bool fallback);

}  // namespace calibd
