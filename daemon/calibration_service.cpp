#include "daemon/calibration_service.h"

#include <filesystem>
#include <future>
#include <vector>

#include <spdlog/spdlog.h>

#include "core/calibration_document.h"
#include "core/export.h"
#include "core/quality_gate.h"
#include "daemon/state_store.h"
#include "runtime/thread_pool.h"

namespace calibd {

using nlohmann::json;

namespace {

json Error(const ControlRequest& request, ControlErrorCode code, std::string message) {
  return ErrorReply(request.id, ControlError{code, std::move(message)});
}

// The text of an exception for a log line or a reply: at most 200 bytes.
std::string WhatOf(const std::exception& e) {
  std::string what = e.what();
  if (what.size() > 200) what = what.substr(0, 200) + "...";
  return what;
}

bool IsReadOnly(ControlCommand command) {
  return command == ControlCommand::kStatus || command == ControlCommand::kSubscribe ||
         command == ControlCommand::kGetResult || command == ControlCommand::kGetActive;
}

}  // namespace

CalibrationService::CalibrationService(const Config& config, std::unique_ptr<FrameSource> source,
                                       EventSink sink, ServiceHooks hooks)
    : config_(config),
      source_(std::move(source)),
      hooks_(std::move(hooks)),
      events_(std::move(sink)) {}

std::unique_ptr<CalibrationService> CalibrationService::Create(const Config& config,
                                                               std::unique_ptr<FrameSource> source,
                                                               EventSink sink, std::string* error,
                                                               ServiceHooks hooks) {
  std::unique_ptr<CalibrationService> s(
      new CalibrationService(config, std::move(source), std::move(sink), std::move(hooks)));
  if (!s->Open(error)) return nullptr;
  return s;
}

bool CalibrationService::Open(std::string* error) {
  std::string err;
  StateStoreOptions store_options;
  store_options.history_keep = config_.state.history_keep;
  auto store = StateStore::Open(config_.state_dir, store_options, &err);
  if (!store) {
    *error = err;
    return false;
  }
  store_ = std::make_unique<StateStore>(std::move(*store));
  // What a crash or damage left behind and Open() cleaned up, finished or set aside.
  const StateStore::Recovery& recovery = store_->recovery();
  for (const auto& removed : recovery.removed) {
    spdlog::warn("state: removed the leftover {} of an interrupted write", removed);
  }
  if (!recovery.rolled_forward.empty()) {
    spdlog::warn("state: finished the interrupted activation of {}", recovery.rolled_forward);
  }
  for (const auto& line : recovery.set_aside) spdlog::error("state: damaged calibration: {}", line);
  if (!recovery.damaged_active.empty()) {
    if (recovery.active_now.empty()) {
      spdlog::error(
          "state: the active calibration {} is damaged and history holds no intact "
          "one: no calibration is active",
          recovery.damaged_active);
    } else {
      spdlog::error(
          "state: the active calibration {} is damaged; the newest intact one in "
          "history, {}, is active instead",
          recovery.damaged_active, recovery.active_now);
    }
  }
  if (!recovery.index_rebuilt.empty()) {
    spdlog::warn("state: rebuilt the history index from the folders: {}", recovery.index_rebuilt);
  }
  if (!recovery.pruned.empty()) {
    spdlog::info("state: removed {} calibrations beyond state.history_keep = {} (oldest {})",
                 recovery.pruned.size(), config_.state.history_keep, recovery.pruned.back());
  }
  if (!recovery.problem.empty()) spdlog::warn("state: {}", recovery.problem);
  pool_ = std::make_unique<ThreadPool>(0, /*background=*/true);
  state_since_ = UtcNowIso();
  writes_ = std::make_unique<WriteQueue>();
  pipeline_ = std::make_unique<CapturePipeline>(
      config_.board, config_.charuco, config_.capture_options, mu_, changed_, store_.get(),
      writes_.get(), &events_, static_cast<CapturePipeline::Host*>(this));
  pipeline_->SetLiveView(&live_);
  VerificationRunner::Options verify;
  verify.board = config_.board;
  verify.charuco = config_.charuco;
  verify.capture = config_.capture_options;
  verify.views = config_.verify.views;
  verify.every_s = config_.verify.every_s;
  verification_ = std::make_unique<VerificationRunner>(verify, store_.get(), &events_);
  worker_ = std::make_unique<CalibrationWorker>(
      config_.calibration, config_.select_model, pool_.get(), &events_,
      [this](const CalibrationResult& r, bool stopped) { OnCalibrationFinished(r, stopped); },
      hooks_.after_calibrate);
  assess_ = std::make_unique<AssessWorker>(
      [this](const CalibrationResult& r, uint64_t serial, int views, bool stopped) {
        OnAssessed(r, serial, views, stopped);
      });
  acquisition_ = std::make_unique<Acquisition>(source_.get(), config_.camera.source,
                                               static_cast<Acquisition::Listener*>(this));
  requests_ = std::make_unique<RequestThread>();

  // Restore what a previous run left. The store checked each file through its codec, and
  // moved a damaged or wrong-typed one aside (nothing is deleted); the daemon starts without
  // it and says so, naming the file and the field.
  std::lock_guard lock(mu_);
  err.clear();
  if (auto session = store_->LoadSession(&err)) {
    std::string why;
    std::optional<CaptureScheduler> restored = CaptureScheduler::FromSessionJson(*session, &why);
    const std::string mismatch = restored ? pipeline_->SessionTargetMismatch(*restored) : "";
    if (restored && !mismatch.empty()) {
      // Its corners (and ids) are of another board: resuming it would calibrate a mixture.
      // Set aside whole, never deleted, so that it can be looked at or restored by hand; when
      // even that fails the daemon does not start (the next kept view would overwrite it).
      std::vector<std::string> moved;
      std::string aside_error;
      if (!store_->SetSessionAside(".other-board-", &moved, &aside_error)) {
        *error = "the stored capture session cannot be resumed (" + mismatch +
                 ") and cannot be set aside: " + aside_error;
        return false;
      }
      std::string where;
      for (const auto& m : moved) where += (where.empty() ? "" : ", ") + m;
      spdlog::error(
          "state: the stored capture session ({} kept views) is not resumed: {}; set aside as {}; "
          "a new session starts",
          restored->kept().size(), mismatch, where);
    } else if (restored) {
      const size_t kept = restored->kept().size();
      const std::string target =
          restored->charuco() ? restored->charuco()->Describe() : std::string("chessboard");
      pipeline_->RestoreLocked(std::move(*restored));
      spdlog::info("resumed the capture session: {} kept views of the {} from {}", kept, target,
                   config_.state_dir);
    } else {  // not expected: LoadSession checked it with FromSessionJson
      spdlog::error("state: the capture session cannot be resumed ({}); starting empty", why);
    }
  } else if (!err.empty()) {
    spdlog::error("state: {}; starting without a capture session", err);
  }
  err.clear();
  if (auto candidate = store_->LoadCandidateDocument(&err)) {
    candidate_ = std::make_shared<const CalibrationDocument>(std::move(*candidate));
  } else if (!err.empty()) {
    spdlog::error("state: {}; starting without a candidate", err);
  }
  if (std::shared_ptr<const CalibrationDocument> active = store_->Active()) {
    active_ = std::move(active);
    spdlog::info("active calibration {} (RMS {} px)", active_->id, active_->rms_px);
  }
  err.clear();
  if (auto trend = store_->LoadVerificationTrend(&err)) {
    // The file's codec: the store checked every entry strictly; the protocol's reader types it.
    std::vector<protocol::VerificationSummary> summaries(trend->begin(), trend->end());
    verification_->RestoreLocked(std::move(summaries));
  } else if (!err.empty()) {
    spdlog::error("state: {}; a new verification trend starts", err);
  }
  history_size_ = static_cast<int>(store_->HistorySize());
  return true;
}

CalibrationService::~CalibrationService() { Shutdown(); }

void CalibrationService::Start() { acquisition_->Start(); }

void CalibrationService::Shutdown() {
  if (shut_down_.exchange(true)) return;
  if (!requests_) return;  // Open() failed: no thread was started
  // The worker first, so a `cancel` waiting on the request thread is answered promptly; then
  // the requests still queued are answered without acting; a `calibrate` that was running
  // may have started a new worker: stopped again.
  worker_->RequestStop();
  requests_->Stop();
  worker_->RequestStop();
  worker_->Join();
  acquisition_->Stop();
  assess_->Stop();  // only the acquisition thread starts it: none can start now
  {
    std::lock_guard lock(mu_);
    pipeline_->SaveSessionLocked();
  }
  writes_->Stop();  // runs every write still queued: no kept view is lost
  events_.Flush();
  pool_.reset();
}

ServiceState CalibrationService::state() const {
  std::lock_guard lock(mu_);
  return state_;
}

ServiceState CalibrationService::WaitForState(std::initializer_list<ServiceState> states,
                                              std::chrono::milliseconds timeout) const {
  std::unique_lock lock(mu_);
  changed_.wait_for(lock, timeout, [&] {
    for (ServiceState s : states) {
      if (state_ == s) return true;
    }
    return false;
  });
  return state_;
}

bool CalibrationService::CaptureComplete() const {
  std::lock_guard lock(mu_);
  return pipeline_->CaptureCompleteLocked(kMinViewsToCalibrate);
}

bool CalibrationService::WaitForCaptureComplete(std::chrono::milliseconds timeout) const {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (!CaptureComplete()) {
    std::unique_lock lock(mu_);
    if (changed_.wait_until(lock, deadline) == std::cv_status::timeout) break;
  }
  return CaptureComplete();
}

std::shared_ptr<const CalibrationDocument> CalibrationService::Candidate() const {
  std::lock_guard lock(mu_);
  return candidate_;
}

std::shared_ptr<const CalibrationDocument> CalibrationService::Active() const {
  std::lock_guard lock(mu_);
  return active_;
}

void CalibrationService::SetVerifyEverySeconds(double every_s) {
  std::lock_guard lock(mu_);
  config_.verify.every_s = every_s;
  verification_->SetEverySecondsLocked(every_s);
}

void CalibrationService::SetStateLocked(ServiceState next, const std::string& why) {
  if (next == state_) return;
  const ServiceState previous = state_;
  state_ = next;
  state_since_ = UtcNowIso();
  spdlog::info("state {} -> {}: {}", ServiceStateName(previous), ServiceStateName(next), why);
  events_.Queue("state", StateEventData(next, previous, why, StatusLocked()));
  changed_.notify_all();
}

// ---------------------------------------------------------------------------------------
// Status.

protocol::Status CalibrationService::StatusLocked() const {
  StatusInputs in;
  in.state = state_;
  in.state_since = state_since_;
  in.failure = error_;
  in.source = config_.camera.source;
  in.camera = acquisition_->Figures();
  in.capture = pipeline_->SnapshotLocked();
  in.method = config_.calibration.method;
  in.select_model = config_.select_model;
  in.model = config_.calibration.model;
  in.optimizer = worker_->snapshot();
  in.candidate = candidate_.get();
  in.active = active_.get();
  in.history = history_size_;
  in.verification = verification_->SummaryLocked();
  if (state_ == ServiceState::kVerifying)
    in.verification_progress = verification_->ProgressLocked();
  in.http = http_;
  in.counters.views_kept = pipeline_->ViewsKeptTotalLocked();
  in.counters.views_rejected = pipeline_->ViewsRejectedTotalLocked();
  in.counters.calibrations = calibrations_;
  in.counters.activations = activations_;
  in.counters.verifications = verification_->CountsLocked();
  in.latency = pipeline_->LatencyLocked();
  if (mqtt_status_) in.mqtt = mqtt_status_();
  return BuildStatus(in);
}

std::string CalibrationService::LiveViewJson() {
  return live_.Json(std::chrono::duration_cast<std::chrono::nanoseconds>(
                        std::chrono::steady_clock::now().time_since_epoch())
                        .count());
}

void CalibrationService::SetHttpStatus(protocol::HttpStatus http) {
  std::lock_guard lock(mu_);
  http_ = std::move(http);
}

void CalibrationService::SetMqttStatusSource(std::function<protocol::MqttStatus()> source) {
  std::lock_guard lock(mu_);
  mqtt_status_ = std::move(source);
}

protocol::Status CalibrationService::TypedStatus() const {
  std::lock_guard lock(mu_);
  return StatusLocked();
}

json CalibrationService::Status() const { return TypedStatus(); }

// ---------------------------------------------------------------------------------------
// The acquisition thread's calls (Acquisition::Listener) and the pipeline's (Host).

void CalibrationService::OnOpened(int64_t recording_frames) {
  std::lock_guard lock(mu_);
  pipeline_->SetRecordingFramesLocked(recording_frames);
}

std::string CalibrationService::OnFrame(const Frame& frame) { return pipeline_->Process(frame); }

void CalibrationService::OnEnded(uint64_t /*frames*/) {
  std::lock_guard lock(mu_);
  pipeline_->RecordingEndedLocked(state_ == ServiceState::kCapturing);
}

void CalibrationService::OnSecond() {
  std::lock_guard lock(mu_);
  pipeline_->RetrySessionSaveLocked();
  events_.Queue("status", StatusLocked());
}

void CalibrationService::OnCycle() {
  {
    std::lock_guard lock(mu_);
    changed_.notify_all();
  }
  events_.Flush();
}

bool CalibrationService::PeriodicVerificationDueLocked() const {
  const bool state_allows = state_ == ServiceState::kIdle || state_ == ServiceState::kDone ||
                            state_ == ServiceState::kFailed;
  return verification_->PeriodicDueLocked(state_allows, active_ != nullptr);
}

CapturePipeline::Use CalibrationService::FrameUseLocked() {
  if (state_ == ServiceState::kCapturing) return CapturePipeline::Use::kCapture;
  if (state_ == ServiceState::kVerifying || PeriodicVerificationDueLocked()) {
    return CapturePipeline::Use::kVerify;
  }
  return CapturePipeline::Use::kNone;
}

void CalibrationService::FeedVerificationLocked(const CaptureFrame& frame, const ImageSize& size,
                                                bool moving, const BoardDetection& detection) {
  const bool requested = state_ == ServiceState::kVerifying;
  const bool finished =
      verification_->FeedLocked(requested, active_, frame, size, moving, detection);
  if (finished && state_ == ServiceState::kVerifying) {
    SetStateLocked(state_before_verify_, "verification finished");
  }
}

void CalibrationService::KeptViewsChangedLocked() {
  CalibrationData data;
  uint64_t serial = 0;
  int views = 0;
  if (pipeline_->TakeAssessmentLocked(kMinViewsToCalibrate, &data, &serial, &views)) {
    assess_->Start(std::move(data), serial, views);
  }
}

// ---------------------------------------------------------------------------------------
// The workers' ends.

void CalibrationService::OnAssessed(const CalibrationResult& result, uint64_t serial, int views,
                                    bool stopped) {
  std::lock_guard lock(mu_);
  pipeline_->ApplyAssessmentLocked(result, serial, views, stopped);
  // Events are left to the next frame's flush: flushing here could wait for the sink while
  // the acquisition thread, holding mu_, joins this thread.
}

void CalibrationService::OnCalibrationFinished(const CalibrationResult& result,
                                               bool stop_requested) {
  // The candidate: the result's document (no JSON in between) and when it finished.
  CalibrationDocument doc = DocumentFromResult(result);
  doc.finished_at = UtcNowIso();
  {
    std::lock_guard lock(mu_);
    worker_->MarkFinished();
    if (stop_requested || result.termination == CalibrationTermination::kCancelled) {
      ++calibrations_["cancelled"];
      SetStateLocked(ServiceState::kIdle, "calibration cancelled");
    } else if (!result.usable) {
      ++calibrations_["failed"];
      error_ = result.error.empty() ? "the calibration produced no usable result" : result.error;
      SetStateLocked(ServiceState::kFailed, error_);
    } else {
      ++calibrations_[doc.verdict];  // the quality gate's "pass" or "fail"
      candidate_ = std::make_shared<const CalibrationDocument>(std::move(doc));
      std::string error;
      if (!store_->SaveCandidateDocument(*candidate_, &error)) {
        spdlog::error("cannot save the candidate calibration: {}", error);
      }
      spdlog::info("calibration finished: {}", result.BriefReport());
      events_.Queue("result", ResultEventData(*candidate_));
      SetStateLocked(ServiceState::kDone, result.BriefReport());
    }
  }
  events_.Flush();
}

// ---------------------------------------------------------------------------------------
// Requests.

json CalibrationService::Guarded(const ControlRequest& request,
                                 json (CalibrationService::*handler)(const ControlRequest&)) {
  json reply;
  try {
    reply = (this->*handler)(request);
  } catch (const std::exception& e) {
    // A bug, but one request's: the daemon answers it and goes on. "unexpected" marks it for
    // the fuzz target (tools/fuzz/daemon_request_fuzz.h), which treats it as a finding.
    spdlog::error("{}: unexpected exception: {}", ControlCommandName(request.command), WhatOf(e));
    reply = Error(request, ControlErrorCode::kInternal,
                  std::string("unexpected exception while handling ") +
                      ControlCommandName(request.command) + ": " + WhatOf(e));
  }
  events_.Flush();
  return reply;
}

void CalibrationService::HandleRequest(const ControlRequest& request, ReplyFn reply) {
  if (IsReadOnly(request.command)) {
    reply(Guarded(request, &CalibrationService::ReadOnlyReply));
    return;
  }
  requests_->Post([this, request, reply = std::move(reply)](bool shutting_down) {
    if (shutting_down) {
      reply(Error(request, ControlErrorCode::kInvalidState,
                  std::string("the daemon is shutting down: ") +
                      ControlCommandName(request.command) + " was not run"));
      return;
    }
    reply(Guarded(request, &CalibrationService::StateChangingReply));
  });
}

json CalibrationService::HandleRequest(const ControlRequest& request) {
  auto promise = std::make_shared<std::promise<json>>();
  std::future<json> future = promise->get_future();
  HandleRequest(request, [promise](json reply) { promise->set_value(std::move(reply)); });
  return future.get();
}

json CalibrationService::ReadOnlyReply(const ControlRequest& request) {
  switch (request.command) {
    case ControlCommand::kStatus:
      return OkReply(request.id, Status());

    case ControlCommand::kSubscribe:
      // The control server answers subscriptions itself; reaching here means a caller
      // without a connection (a test, --once), where there is nothing to subscribe.
      return Error(request, ControlErrorCode::kInvalidState,
                   "subscribe needs a connection to the control socket");

    case ControlCommand::kGetResult: {
      // The documents are shared and never changed once made: the reply is built from them
      // without the service mutex.
      std::shared_ptr<const CalibrationDocument> candidate, active;
      {
        std::lock_guard lock(mu_);
        candidate = candidate_;
        active = active_;
      }
      if (candidate) {
        return OkReply(request.id, {{"source", "candidate"}, {"result", json(*candidate)}});
      }
      if (active) return OkReply(request.id, {{"source", "active"}, {"result", json(*active)}});
      return Error(request, ControlErrorCode::kInvalidState,
                   "no calibration yet: capture views (start_capture), then calibrate");
    }

    case ControlCommand::kGetActive: {
      // Not under mu_ (the frame path's lock), and no file is read: the store keeps the
      // active document and the history index in memory, under a lock of its own.
      const std::shared_ptr<const CalibrationDocument> active = store_->Active();
      if (!active) {
        return Error(request, ControlErrorCode::kInvalidState,
                     "no active calibration: calibrate, then save");
      }
      json history = json::array();
      for (const auto& h : store_->History()) {
        history.push_back({{"id", h.id},
                           {"activated_at", h.activated_at},
                           {"rms_px", h.rms_px ? json(*h.rms_px) : json(nullptr)},
                           {"verdict", h.verdict},
                           {"active", h.active}});
      }
      // The folder holds calibration.{json,yaml} and, when saved with them, the views' images
      // (session_images/): what `calibctl report` reads when it can.
      const std::string folder = store_->CalibrationFolder(active->id);
      // The verification trend (the latest 100, oldest first), for the page's chart.
      json trend = json::array();
      {
        std::lock_guard lock(mu_);
        const auto& all = verification_->trend();
        for (size_t i = all.size() > 100 ? all.size() - 100 : 0; i < all.size(); ++i) {
          trend.push_back(all[i]);
        }
      }
      return OkReply(request.id, {{"result", json(*active)},
                                  {"history", history},
                                  {"folder", folder},
                                  {"verification_trend", trend}});
    }

    default:
      break;
  }
  return Error(request, ControlErrorCode::kInternal, "unhandled command");
}

json CalibrationService::StateChangingReply(const ControlRequest& request) {
  switch (request.command) {
    case ControlCommand::kVerify: {
      std::lock_guard lock(mu_);
      if (state_ == ServiceState::kCapturing || state_ == ServiceState::kCalibrating ||
          state_ == ServiceState::kVerifying) {
        return Error(request, ControlErrorCode::kInvalidState,
                     std::string("cannot verify while ") + ServiceStateName(state_));
      }
      if (!active_) {
        return Error(request, ControlErrorCode::kInvalidState,
                     "no active calibration to verify: calibrate, then save");
      }
      verification_->BeginRequestLocked(active_);
      state_before_verify_ = state_;
      SetStateLocked(
          ServiceState::kVerifying,
          "verify: show the board in " + std::to_string(verification_->views()) + " still poses");
      return OkReply(request.id, {{"state", "verifying"}, {"views", verification_->views()}});
    }

    case ControlCommand::kStartCapture: {
      std::lock_guard lock(mu_);
      if (state_ == ServiceState::kCapturing) {
        return Error(request, ControlErrorCode::kInvalidState, "already capturing");
      }
      if (state_ == ServiceState::kCalibrating) {
        return Error(request, ControlErrorCode::kInvalidState,
                     "calibrating: cancel first, or wait for the result");
      }
      pipeline_->StartCaptureLocked();
      verification_->CancelLocked();  // a periodic verification gives way
      SetStateLocked(ServiceState::kCapturing, "start_capture");
      return OkReply(request.id, {{"state", ServiceStateName(state_)}});
    }

    case ControlCommand::kStopCapture: {
      std::lock_guard lock(mu_);
      if (state_ != ServiceState::kCapturing) {
        return Error(request, ControlErrorCode::kInvalidState,
                     std::string("not capturing (state ") + ServiceStateName(state_) + ")");
      }
      pipeline_->FlushLocked();
      SetStateLocked(ServiceState::kIdle, "stop_capture");
      return OkReply(request.id, {{"state", ServiceStateName(state_)}});
    }

    case ControlCommand::kCalibrate: {
      CalibrationData data;
      {
        std::lock_guard lock(mu_);
        if (state_ == ServiceState::kCalibrating) {
          return Error(request, ControlErrorCode::kInvalidState, "already calibrating");
        }
        const int kept = pipeline_->NumKeptLocked();
        if (kept < kMinViewsToCalibrate) {
          return Error(request, ControlErrorCode::kInvalidState,
                       "only " + std::to_string(kept) + " views kept; calibrating needs at least " +
                           std::to_string(kMinViewsToCalibrate) +
                           " (start_capture and show the board)");
        }
        if (state_ == ServiceState::kCapturing) pipeline_->FlushLocked();
        data = pipeline_->CalibrationDataLocked();
        worker_->Prepare();
        error_.clear();
        SetStateLocked(ServiceState::kCalibrating,
                       "calibrate: " + std::to_string(data.views.size()) + " views");
      }
      // The previous worker (if any) has finished: its state is no longer calibrating.
      worker_->Start(std::move(data));
      return OkReply(request.id, {{"state", "calibrating"}});
    }

    case ControlCommand::kCancel: {
      {
        std::lock_guard lock(mu_);
        if (state_ == ServiceState::kCapturing) {
          SetStateLocked(ServiceState::kIdle, "cancel");
          return OkReply(request.id, {{"state", ServiceStateName(state_)}});
        }
        if (state_ == ServiceState::kVerifying) {
          verification_->CancelLocked();
          SetStateLocked(state_before_verify_, "verification cancelled");
          return OkReply(request.id, {{"state", ServiceStateName(state_)}});
        }
        if (state_ != ServiceState::kCalibrating) {
          return Error(request, ControlErrorCode::kInvalidState,
                       std::string("nothing to cancel (state ") + ServiceStateName(state_) + ")");
        }
      }
      worker_->RequestStop();
      if (hooks_.after_stop_requested) hooks_.after_stop_requested();
      // The worker honours the stop within one optimizer iteration; reply once it has. This
      // waits on the request thread only: the control server answers others meanwhile. (The
      // bound is for a worker that never stops, a bug: the reply then says "calibrating".)
      return OkReply(
          request.id,
          {{"state", ServiceStateName(WaitForState(
                         {ServiceState::kIdle, ServiceState::kDone, ServiceState::kFailed},
                         std::chrono::seconds(60)))}});
    }

    case ControlCommand::kSave:
      return Save(request);

    case ControlCommand::kReset: {
      std::lock_guard lock(mu_);
      if (state_ == ServiceState::kCalibrating) {
        return Error(request, ControlErrorCode::kInvalidState, "calibrating: cancel first");
      }
      std::string error;
      if (!pipeline_->ResetLocked(&error) || !store_->ClearCandidate(&error)) {
        return Error(request, ControlErrorCode::kInternal, error);
      }
      candidate_.reset();
      error_.clear();
      worker_->ResetProgress();
      SetStateLocked(ServiceState::kIdle, "reset");
      return OkReply(request.id, {{"state", "idle"}});
    }

    default:
      break;
  }
  return Error(request, ControlErrorCode::kInternal, "unhandled command");
}

json CalibrationService::Save(const ControlRequest& request) {
  // The checks and a reference to the candidate under mu_; the export, the activation's
  // writes and fsyncs without it. Nothing else can change the candidate meanwhile: only the
  // requests (run one at a time on this thread) and a calibration (which needs `calibrate`)
  // do.
  std::shared_ptr<const CalibrationDocument> candidate;
  {
    std::lock_guard lock(mu_);
    if (state_ == ServiceState::kCalibrating) {
      return Error(request, ControlErrorCode::kInvalidState, "calibrating: wait for the result");
    }
    candidate = candidate_;
  }
  if (!candidate) {
    return Error(request, ControlErrorCode::kInvalidState,
                 "no candidate calibration to save: calibrate first");
  }
  // A document without a verdict (of an older version) counts as passed.
  const bool passed = candidate->verdict.empty() || candidate->verdict == "pass";
  if (!passed && !request.force) {
    std::string reasons;
    for (const VerdictReason& r : candidate->verdict_reasons) {
      reasons += (reasons.empty() ? "" : "; ") + r.Message();
    }
    return Error(request, ControlErrorCode::kInvalidState,
                 "the candidate failed the quality gate (" + reasons +
                     "); the active calibration is unchanged. save with force to use it anyway");
  }
  const std::string yaml = ToOpenCvYaml(ExportCalibrationFromDocument(*candidate));
  CalibrationDocument doc = *candidate;
  if (request.force && !passed) doc.forced = true;
  // The views' pictures go into the history folder with it (for later reports): the ones
  // still being written are waited for.
  writes_->Drain();
  std::vector<std::string> images;
  const std::string prefix = std::string(StateStore::kSessionImagesFolder) + "/";
  for (const CalibrationDocumentView& v : doc.views) {
    if (v.name.rfind(prefix, 0) != 0) continue;
    const std::string name = v.name.substr(prefix.size());
    if (std::filesystem::is_regular_file(store_->SessionImagesPath() + "/" + name)) {
      images.push_back(name);
    } else {
      spdlog::warn("activating without the image of view {}: {} is missing", v.name,
                   store_->SessionImagesPath() + "/" + name);
    }
  }
  if (hooks_.before_activate) hooks_.before_activate();
  std::string error;
  const auto id = store_->Activate(doc, yaml, &error, images);
  std::lock_guard lock(mu_);
  // The store's active document is what `active` names, even after a failed fsync.
  if (std::shared_ptr<const CalibrationDocument> active = store_->Active()) {
    active_ = std::move(active);
  }
  history_size_ = static_cast<int>(store_->HistorySize());
  if (!id) return Error(request, ControlErrorCode::kInternal, error);
  ++activations_;
  if (!error.empty()) spdlog::warn("state: {}", error);  // the activation stands
  spdlog::info("activated calibration {} (RMS {} px)", *id, candidate->rms_px);
  events_.Queue("result",
                ResultEventData(*candidate, *id, active_ ? active_->activated_at : std::string()));
  return OkReply(request.id, {{"active",
                               {{"id", *id},
                                {"activated_at", active_ ? active_->activated_at : ""},
                                {"rms_px", active_ ? active_->rms_px : 0.0}}},
                              {"history", history_size_}});
}

}  // namespace calibd
