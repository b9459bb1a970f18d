// The daemon's heart: one camera's capture-and-calibrate cycle, as a state machine that the
// control socket (daemon/control_server.h) and `calibd run --once` drive, and the request
// handlers. No socket code here: requests arrive as parsed ControlRequests, events leave
// through an EventSink, so the whole cycle is testable in-process. The work is done by the
// pieces it owns, each in its own files:
//
//   daemon/acquisition.h          the acquisition thread: frames, camera figures, retry
//   daemon/capture_pipeline.h     per frame: check, prefilter, detection, scheduler, images
//   daemon/calibration_worker.h   the calibration worker thread (Calibrate, progress)
//   daemon/assess_worker.h        the intermediate-uncertainty thread
//   daemon/verification_runner.h  verification on request and periodic, the trend
//   daemon/service_status.h       the status reply and the event payloads
//   daemon/service_events.h       the ordered event queue
//   daemon/request_thread.h       the thread that runs the state-changing requests
//   daemon/write_queue.h          the thread that writes kept views and the session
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
// Requests. HandleRequest(request, reply) answers the read-only commands (status, get_result,
// get_active, subscribe) at once, on the caller's thread, from a copy taken under a short
// lock. Every other command is posted to the request thread and answered from there, in
// arrival order: `cancel` waits there (up to 5 s) for the worker to stop, `save` writes and
// fsyncs the activation there without the service mutex. So the control server's thread never
// waits for a worker or the disk, and other clients' `status` requests are answered meanwhile.
//
// Threads and locks (the one locking story):
//   - control server thread: HandleRequest; the read-only handlers take mu_ briefly.
//   - request thread (RequestThread): the state-changing handlers, one at a time.
//   - acquisition thread (Acquisition): frames -> OnFrame -> CapturePipeline::Process.
//   - calibration worker (CalibrationWorker) and its ThreadPool; assess worker (AssessWorker).
//   - write thread (WriteQueue): the session's writes (a kept view's PNG, then the session),
//     posted by CapturePipeline; it takes mu_ itself, so nothing waits for it holding mu_.
//   - main thread: Create, Start, Shutdown, --once.
//   mu_, the service mutex, guards the state machine (state, since, failure, candidate,
//   active, history size) AND all the state of the pieces without threads (CapturePipeline,
//   VerificationRunner); methods named ...Locked are called with it held, and it is never held
//   across detection, PNG encoding, Calibrate, the activation's writes or a sink call. The
//   leaf locks below it (taken with or without mu_, never while waiting for anything):
//   Acquisition's figures, CalibrationWorker's progress, EventQueue's queue, RequestThread's
//   queue, StateStore's index. changed_ (with mu_) wakes WaitForState/WaitForCaptureComplete.
//   Events are queued where they happen and flushed (in order) once no service lock is held.
//
// Status (Status(), the `status` reply): see daemon/service_status.h. A request whose handling
// throws (a bug) is answered with an `internal` error naming the exception; a frame whose
// processing throws is counted as invalid: neither ends the daemon.
//
// Persistence (daemon/state_store.h, under config.state_dir): the session (kept views) is
// saved after every kept view (by the write thread; `save` waits for it before activating,
// Shutdown() before returning) and restored by Create(), so a restarted daemon resumes its
// capture; a finished calibration is saved as the candidate; `save` activates it, keeping the
// earlier active calibrations as history; the verification trend is kept by the store.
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

#include <nlohmann/json.hpp>

#include "core/calibration_document.h"
#include "core/capture_scheduler.h"
#include "daemon/acquisition.h"
#include "daemon/assess_worker.h"
#include "daemon/calibration_worker.h"
#include "daemon/capture_pipeline.h"
#include "daemon/config.h"
#include "daemon/request_thread.h"
#include "daemon/service_events.h"
#include "daemon/service_status.h"
#include "daemon/verification_runner.h"
#include "daemon/write_queue.h"
#include "drivers/frame_source.h"
#include "protocol/control_protocol.h"
#include "protocol/status.h"

namespace calibd {

class StateStore;
class ThreadPool;

// Fewest kept views `calibrate` accepts (Zhang's closed form needs three; the quality gate
// judges whether the views are enough for a result that is used).
inline constexpr int kMinViewsToCalibrate = 3;

// A reason of a result's verdict as text: VerdictReasonText, core/quality_gate.h.

// Test hooks: called on the named thread at the named point, so a test can hold a request in
// progress (and show that others are answered meanwhile). Empty in the daemon.
struct ServiceHooks {
  // On the request thread, in `save`, after the candidate was read and before the store
  // activates it (no service lock held).
  std::function<void()> before_activate;
  // On the calibration worker, after Calibrate returned and before the state changes (a
  // `cancel` waits for that change).
  std::function<void()> after_calibrate;
  // On the request thread, in `cancel`, after the worker was asked to stop and before the
  // reply waits for it to have stopped.
  std::function<void()> after_stop_requested;
};

class CalibrationService : private Acquisition::Listener, private CapturePipeline::Host {
 public:
  // Receives every event (kind, data) from any of the service's threads; must not block for
  // long and must not call back into the service (ControlServer::Publish qualifies).
  using EventSink = EventQueue::Sink;
  // Receives one request's complete reply message, once, from any thread.
  using ReplyFn = std::function<void(nlohmann::json reply)>;

  // Opens the state directory and restores the session, the candidate, the active
  // calibration and the verification trend. The source is opened later, by Start(). nullptr
  // with *error when the state directory cannot be used or the capture options are invalid.
  static std::unique_ptr<CalibrationService> Create(const Config& config,
                                                    std::unique_ptr<FrameSource> source,
                                                    EventSink sink, std::string* error,
                                                    ServiceHooks hooks = {});
  ~CalibrationService() override;
  CalibrationService(const CalibrationService&) = delete;
  CalibrationService& operator=(const CalibrationService&) = delete;

  // Starts the acquisition thread.
  void Start();
  // Cancels a running calibration, stops acquisition, answers the requests still queued,
  // saves the session and joins every thread. Idempotent; the destructor calls it.
  void Shutdown();

  // One request from a peer (permission already checked by the caller, see ControlServer;
  // `subscribe` is the server's own). `reply` gets the complete reply message: before this
  // returns for the read-only commands, later from the request thread for the others.
  void HandleRequest(const ControlRequest& request, ReplyFn reply);
  // The same, waiting for the reply (tests, --once, the fuzz targets). Not from the request
  // thread.
  nlohmann::json HandleRequest(const ControlRequest& request);

  // The status (the `status` reply and the `status` member of `state` events): typed, and as
  // its JSON (to_json of the same, serialized once).
  protocol::Status TypedStatus() const;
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

  // The latest candidate and the active calibration (null when none): shared, never changed
  // once made.
  std::shared_ptr<const CalibrationDocument> Candidate() const;
  std::shared_ptr<const CalibrationDocument> Active() const;

  // SIGHUP (daemon/run_command.cpp): the period of the daemon's own verification
  // (VerifyConfig::every_s, s, 0 = only on request), in force from the next frame on.
  void SetVerifyEverySeconds(double every_s);
  // The HTTP server's page and token file, shown in status (daemon/run_command.cpp, once it
  // listens).
  void SetHttpStatus(protocol::HttpStatus http);
  // The MQTT client's figures, shown in status: called under the service's lock, so it may
  // take only a leaf lock (MqttPublisher::stats()). Set before Start(), cleared before the
  // client goes.
  void SetMqttStatusSource(std::function<protocol::MqttStatus()> source);
  // The operator page's live view (daemon/live_view.h): the latest frame as JSON; marks it
  // watched, so that frames are offered for the next 2 s. Any thread.
  std::string LiveViewJson();

 private:
  CalibrationService(const Config& config, std::unique_ptr<FrameSource> source, EventSink sink,
                     ServiceHooks hooks);
  bool Open(std::string* error);

  // Acquisition::Listener (the acquisition thread).
  void OnOpened(int64_t recording_frames) override;
  std::string OnFrame(const Frame& frame) override;
  void OnEnded(uint64_t frames) override;
  void OnSecond() override;
  void OnCycle() override;
  // CapturePipeline::Host (with mu_ held).
  CapturePipeline::Use FrameUseLocked() override;
  void FeedVerificationLocked(const CaptureFrame& frame, const ImageSize& size, bool moving,
                              const BoardDetection& detection) override;
  void KeptViewsChangedLocked() override;

  // The workers' ends (their threads).
  void OnCalibrationFinished(const CalibrationResult& result, bool stop_requested);
  void OnAssessed(const CalibrationResult& result, uint64_t serial, int views, bool stopped);

  // Under mu_: changes the state, logs, and queues the `state` event.
  void SetStateLocked(ServiceState next, const std::string& why);
  protocol::Status StatusLocked() const;
  bool PeriodicVerificationDueLocked() const;

  // The handlers: read-only ones (any thread) and state-changing ones (request thread).
  nlohmann::json ReadOnlyReply(const ControlRequest& request);
  nlohmann::json StateChangingReply(const ControlRequest& request);
  nlohmann::json Save(const ControlRequest& request);
  // Runs `handler` and turns an exception into an `internal` error reply; flushes events.
  nlohmann::json Guarded(const ControlRequest& request,
                         nlohmann::json (CalibrationService::*handler)(const ControlRequest&));

  Config config_;
  std::unique_ptr<FrameSource> source_;
  ServiceHooks hooks_;
  EventQueue events_;
  std::unique_ptr<StateStore> store_;
  std::unique_ptr<ThreadPool> pool_;

  mutable std::mutex mu_;
  mutable std::condition_variable changed_;
  // The state machine (guarded by mu_).
  ServiceState state_ = ServiceState::kIdle;
  std::string state_since_;
  std::string error_;  // why the last calibration failed
  ServiceState state_before_verify_ = ServiceState::kIdle;
  // Results (guarded by mu_; shared so a reply is built from them without the lock).
  std::shared_ptr<const CalibrationDocument> candidate_;  // the latest result, null when none
  std::shared_ptr<const CalibrationDocument> active_;     // the store's Active()
  int history_size_ = 0;
  // status.counters' calibrations (by outcome: kCalibrationOutcomes) and activations since
  // the start (guarded by mu_).
  std::map<std::string, uint64_t> calibrations_;
  uint64_t activations_ = 0;
  std::optional<protocol::HttpStatus> http_;           // guarded by mu_
  std::function<protocol::MqttStatus()> mqtt_status_;  // guarded by mu_
  LiveView live_;                                      // its own lock

  // The pieces (declared after what they refer to; destroyed before it).
  std::unique_ptr<WriteQueue> writes_;                // the session's writes, in order
  std::unique_ptr<CapturePipeline> pipeline_;         // state under mu_
  std::unique_ptr<VerificationRunner> verification_;  // state under mu_
  std::unique_ptr<CalibrationWorker> worker_;
  std::unique_ptr<AssessWorker> assess_;
  std::unique_ptr<Acquisition> acquisition_;
  std::unique_ptr<RequestThread> requests_;
  std::atomic<bool> shut_down_{false};
};

}  // namespace calibd
