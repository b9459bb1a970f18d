// The daemon's heart: one camera's capture-and-calibrate cycle, as a state machine that the
// control socket (daemon/control_server.h) and `calibd run --once` drive, with its status as
// JSON. No socket code here: requests arrive as parsed ControlRequests, events leave through
// an EventSink, so the whole cycle is testable in-process.
//
// States and transitions (every transition is logged and published as a `state` event):
//
//   idle --start_capture--> capturing --stop_capture / cancel--> idle
//   idle, capturing, done, failed --calibrate--> calibrating     (needs >= kMinViewsToCalibrate)
//   calibrating --finished--> done (a usable result: the candidate) or failed (none)
//   calibrating --cancel--> idle                                  (views kept, no result)
//   done, failed --start_capture--> capturing                     (adds views to the session)
//   any but calibrating --reset--> idle                           (drops views and candidate)
//   idle, done, failed --verify--> verifying --enough fresh views / cancel--> back
//   With verify.every_s > 0, the daemon also verifies on its own while idle, done or failed,
//   from the frames in which the board is in view (no state change; a `drift` event).
//   `save` (not while calibrating) makes the candidate the active calibration, only when it
//   passed the quality gate or `force` is given; a failing candidate never replaces the active
//   one by itself.
//
// Threads (all owned here, started by Start(), joined by Shutdown()):
//   - acquisition: waits for frames, keeps the camera figures, and while capturing runs the
//     motion prefilter, DetectBoard and the CaptureScheduler on each frame. A frame that
//     arrives while one is being processed waits in the source's one-slot hand-over queue and
//     is replaced by newer ones (counted as skipped): acquisition never queues without bound.
//     A camera that cannot be opened, or that disappears, is a state (camera.connected false,
//     retried every second), never a failure of the daemon.
//   - worker: one calibration at a time (core's Calibrate on a ThreadPool), cancelled through
//     a std::stop_token; its progress is published at most every 100 ms.
// Requests are served by whichever thread calls HandleRequest (the control server's); they
// only take short locks and never wait for the camera or the optimizer. The one exception is
// `save`, which writes and fsyncs the active calibration before it replies.
//
// Status (Status(), the `status` reply; no key the protocol reserves, so never "error"):
// state, camera, capture, optimizer, result, active, history, verification, and
//   - failure.message: why the last calibration failed, in state failed;
//   - camera.unreadable, camera.last_unreadable: replay files that could not be read as images
//     (a FIFO, a device, a folder, too large, not decodable), the latest with its reason;
//   - camera.invalid, camera.last_invalid: frames refused before detection (empty, more than
//     kMaxFramePixels, an image type its pixel format contradicts: CheckFrameImage), counted,
//     never fatal;
//   - capture.error while frames of another size than the session's arrive (cleared by the
//     next frame of the session's size), capture.frames_wrong_size counting them;
//   - capture.session_save_error while the session cannot be saved; the acquisition thread
//     retries once a second and clears it on the first save that succeeds.
// A request whose handling throws (a bug) is answered with an `internal` error naming the
// exception; a frame whose processing throws is counted as invalid: neither ends the daemon.
//
// Persistence (daemon/state_store.h, under config.state_dir): the session (kept views) is
// saved after every kept view and restored by Create(), so a restarted daemon resumes its
// capture; a finished calibration is saved as the candidate; `save` activates it, keeping the
// earlier active calibrations as history.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include <nlohmann/json.hpp>

#include "core/calibration_document.h"
#include "core/capture_scheduler.h"
#include "daemon/config.h"
#include "protocol/control_protocol.h"
#include "drivers/frame_source.h"

namespace calibd {

class StateStore;
class ThreadPool;

enum class ServiceState { kIdle, kCapturing, kCalibrating, kDone, kFailed, kVerifying };
const char* ServiceStateName(ServiceState state);  // "idle", "capturing", ...

// Fewest kept views `calibrate` accepts (Zhang's closed form needs three; the quality gate
// judges whether the views are enough for a result that is used).
inline constexpr int kMinViewsToCalibrate = 3;

// A reason of a result's verdict as text: VerdictReasonText, core/quality_gate.h.

class CalibrationService {
 public:
  // Receives every event (kind, data) from any of the service's threads; must not block for
  // long and must not call back into the service (ControlServer::Publish qualifies).
  using EventSink = std::function<void(const std::string& kind, const nlohmann::json& data)>;

  // Opens the state directory and restores the session, the candidate and the active
  // calibration summary. The source is opened later, by Start(). nullptr with *error when
  // the state directory cannot be used or the capture options are invalid.
  static std::unique_ptr<CalibrationService> Create(const Config& config,
                                                    std::unique_ptr<FrameSource> source,
                                                    EventSink sink, std::string* error);
  ~CalibrationService();
  CalibrationService(const CalibrationService&) = delete;
  CalibrationService& operator=(const CalibrationService&) = delete;

  // Starts the acquisition thread.
  void Start();
  // Cancels a running calibration, stops acquisition, saves the session and joins every
  // thread. Idempotent; the destructor calls it.
  void Shutdown();

  // One request from a peer (permission already checked by the caller, see
  // ControlServer; `subscribe` is the server's own). Returns the complete reply message.
  nlohmann::json HandleRequest(const ControlRequest& request);

  // The status JSON (the `status` reply and the `status` member of `state` events).
  nlohmann::json Status() const;
  ServiceState state() const;

  // Blocks until the state is one of `states` or `timeout` passes; returns the state then.
  ServiceState WaitForState(std::initializer_list<ServiceState> states,
                            std::chrono::milliseconds timeout) const;
  // True once the capture scheduler is ready (or, for a replay without looping, once the
  // recording has ended): what `--once` waits for before calibrating.
  bool CaptureComplete() const;
  // Blocks until CaptureComplete() or the timeout; returns CaptureComplete().
  bool WaitForCaptureComplete(std::chrono::milliseconds timeout) const;

  // The latest candidate and the active calibration documents (null when none).
  nlohmann::json Candidate() const;
  nlohmann::json Active() const;

  // SIGHUP (daemon/run_command.cpp): the period of the daemon's own verification
  // (VerifyConfig::every_s, s, 0 = only on request), in force from the next frame on.
  void SetVerifyEverySeconds(double every_s);

 private:
  CalibrationService() = default;
  void AcquisitionLoop(std::stop_token stop);
  void ProcessFrame(const Frame& frame);
  void CalibrationWorker(std::stop_token stop, CalibrationData data);

  // Under mu_: changes the state, logs, and queues the `state` event.
  void SetStateLocked(ServiceState next, const std::string& why);
  nlohmann::json StatusLocked() const;
  nlohmann::json ResultSummaryLocked() const;
  // Sends the events queued under mu_ (call without holding mu_).
  void FlushEvents();
  void QueueEventLocked(const std::string& kind, nlohmann::json data);
  // Saves the session; a failure is shown in status (capture.session_save_error) and the
  // acquisition thread retries once a second until a save succeeds.
  void SaveSessionLocked();
  // Counts a frame the per-frame path refused (camera.invalid, camera.last_invalid) and logs
  // the first of each kind.
  void CountInvalidFrameLocked(uint64_t frame_id, const std::string& why);

  nlohmann::json Reply(const ControlRequest& request);
  void FeedVerificationLocked(const CaptureFrame& frame, const ImageSize& size, bool moving,
                              const BoardDetection& detection);
  void FinishVerificationLocked(const nlohmann::json& result, const std::string& error);
  bool PeriodicVerificationDueLocked() const;
  // Readiness by uncertainty (capture.max_focal_std_fraction / max_principal_std_px): an
  // intermediate LM calibration of the kept views on a thread of its own (assess_), whenever
  // the kept views changed and none is running; its uncertainty goes to the scheduler.
  void MaybeAssessLocked();
  void AssessWorker(std::stop_token stop, CalibrationData data, uint64_t serial, int views);
  static nlohmann::json VerificationSummary(const nlohmann::json& verification);

  Config config_;
  std::unique_ptr<FrameSource> source_;
  EventSink sink_;
  std::unique_ptr<StateStore> store_;
  std::unique_ptr<ThreadPool> pool_;

  // Serialises requests (the control server's thread and --once's main thread).
  std::mutex request_mu_;

  mutable std::mutex mu_;
  mutable std::condition_variable changed_;
  ServiceState state_ = ServiceState::kIdle;
  std::string state_since_;
  std::string error_;  // why the last calibration failed
  std::optional<CaptureScheduler> scheduler_;  // created at the first frame (needs its size)
  nlohmann::json pending_session_;             // restored before the first frame arrived
  MotionPrefilter prefilter_;
  bool source_ended_ = false;
  ImageSize session_size_;          // the scheduler's image size, once it exists
  std::string capture_error_;       // frames of another size than the session's, until a
                                    // frame of the session's size arrives
  std::string logged_capture_error_;  // the last one logged (each is logged once)
  uint64_t frames_wrong_size_ = 0;    // frames refused for their size, since the start
  std::string session_save_error_;    // why the last session save failed; "" after a success
  int64_t recording_frames_ = 0;    // a replay's length in frames, 0 for a live camera
  int64_t frames_since_kept_ = 0;   // frames fed since the last kept view
  uint64_t session_serial_ = 0;     // bumped when the session is discarded (`reset`)
  std::map<uint64_t, cv::Mat> pending_images_;  // frames the scheduler may still keep
  bool assessing_ = false;                      // an intermediate calibration is running
  int assessed_views_ = 0;                      // kept views the last one saw (0: none yet)
  // Camera figures.
  bool camera_connected_ = false;
  std::string camera_error_;
  SourceStatistics camera_stats_;
  SourceState camera_state_ = SourceState::kClosed;
  uint64_t frames_ = 0;
  uint64_t frames_invalid_ = 0;  // frames refused before detection (CheckFrameImage, an error)
  std::string last_invalid_;     // "frame 12: ..." of the latest of them
  std::string logged_invalid_;   // the last reason logged (each kind is logged once)
  double fps_ = 0.0;
  int64_t last_frame_ns_ = 0;
  // Optimizer progress of the running (or last) calibration.
  CalibrationProgress progress_;
  bool optimizer_running_ = false;
  std::chrono::steady_clock::time_point last_progress_event_{};
  std::chrono::steady_clock::time_point last_status_event_{};
  // Results.
  nlohmann::json candidate_;  // full result document, null when none
  nlohmann::json active_;     // the active calibration document, null when none
  int history_size_ = 0;
  std::vector<std::pair<std::string, nlohmann::json>> events_;  // queued under mu_
  // Verification of the active calibration.
  std::optional<CaptureScheduler> verify_scheduler_;
  ServiceState state_before_verify_ = ServiceState::kIdle;
  CalibrationDocument active_document_;
  ImageSize active_size_;
  nlohmann::json verification_;                   // the latest, null when none
  std::string verification_trigger_;              // "request" or "periodic" while one runs
  std::chrono::steady_clock::time_point last_verification_{};
  std::vector<nlohmann::json> verification_trend_;  // summaries, oldest first

  std::mutex sink_mu_;  // one FlushEvents at a time, so events keep their order
  std::jthread acquisition_;
  std::jthread worker_;
  std::jthread assess_;
  std::atomic<bool> shut_down_{false};
};

}  // namespace calibd
