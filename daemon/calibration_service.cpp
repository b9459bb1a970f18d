#include "daemon/calibration_service.h"

#include <cmath>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <set>
#include <type_traits>

#include <spdlog/spdlog.h>
#include <opencv2/imgcodecs.hpp>

#include "core/board_detector.h"
#include "core/calibration.h"
#include "core/calibration_document.h"
#include "core/export.h"
#include "core/verification.h"
#include "runtime/atomic_file.h"
#include "daemon/state_store.h"
#include "runtime/thread_pool.h"
#include "drivers/pixel_conversion.h"
#include "drivers/replay_source.h"

namespace calibd {

using nlohmann::json;

namespace {

std::string UtcNow() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t t = std::chrono::system_clock::to_time_t(now);
  const int ms = static_cast<int>(
      std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() %
      1000);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[80];
  std::snprintf(buf, sizeof(buf), "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, ms);
  return buf;
}

json Error(const ControlRequest& request, ControlErrorCode code, std::string message) {
  return ErrorReply(request.id, ControlError{code, std::move(message)});
}

const char* const kParamNames[CameraIntrinsics::kNumParams] = {"fx", "fy", "skew", "cx", "cy",
                                                                "k1", "k2", "p1",   "p2", "k3"};

// A member of a document that came from a file (or a peer), or `fallback` when it is missing
// or of another type: status and the replies built from documents are answered whatever a
// file held (json::value throws on a type mismatch).
template <typename T>
T FieldOr(const json& doc, const char* key, T fallback) {
  if (!doc.is_object()) return fallback;
  const auto it = doc.find(key);
  if (it == doc.end()) return fallback;
  if constexpr (std::is_same_v<T, std::string>) {
    if (!it->is_string()) return fallback;
  } else if constexpr (std::is_same_v<T, bool>) {
    if (!it->is_boolean()) return fallback;
  } else {
    static_assert(std::is_arithmetic_v<T>);
    if (!it->is_number()) return fallback;
  }
  return it->get<T>();
}
std::string FieldOr(const json& doc, const char* key, const char* fallback) {
  return FieldOr<std::string>(doc, key, std::string(fallback));
}

// The text of an exception for a log line or a reply: at most 200 bytes.
std::string WhatOf(const std::exception& e) {
  std::string what = e.what();
  if (what.size() > 200) what = what.substr(0, 200) + "...";
  return what;
}

}  // namespace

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

std::unique_ptr<CalibrationService> CalibrationService::Create(const Config& config,
                                                               std::unique_ptr<FrameSource> source,
                                                               EventSink sink,
                                                               std::string* error) {
  std::unique_ptr<CalibrationService> s(new CalibrationService());
  s->config_ = config;
  s->source_ = std::move(source);
  s->sink_ = std::move(sink);
  std::string err;
  StateStoreOptions store_options;
  store_options.history_keep = config.state.history_keep;
  auto store = StateStore::Open(config.state_dir, store_options, &err);
  if (!store) {
    *error = err;
    return nullptr;
  }
  s->store_ = std::make_unique<StateStore>(std::move(*store));
  // What a crash or damage left behind and Open() cleaned up, finished or set aside.
  const StateStore::Recovery& recovery = s->store_->recovery();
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
                 recovery.pruned.size(), config.state.history_keep, recovery.pruned.back());
  }
  if (!recovery.problem.empty()) spdlog::warn("state: {}", recovery.problem);
  s->pool_ = std::make_unique<ThreadPool>(0);
  s->state_since_ = UtcNow();

  // Restore what a previous run left. The store checked each file through its codec, and
  // moved a damaged or wrong-typed one aside (nothing is deleted); the daemon starts without
  // it and says so, naming the file and the field.
  err.clear();
  if (auto session = s->store_->LoadSession(&err)) {
    std::string why;
    if (auto restored = CaptureScheduler::FromSessionJson(*session, &why)) {
      s->scheduler_.emplace(std::move(*restored));
      s->session_size_ = s->scheduler_->ToCalibrationData().image_size;
      spdlog::info("resumed the capture session: {} kept views from {}",
                   s->scheduler_->kept().size(), config.state_dir);
    } else {  // not expected: LoadSession checked it with FromSessionJson
      spdlog::error("state: the capture session cannot be resumed ({}); starting empty", why);
    }
  } else if (!err.empty()) {
    spdlog::error("state: {}; starting without a capture session", err);
  }
  err.clear();
  if (auto candidate = s->store_->LoadCandidate(&err)) {
    s->candidate_ = std::move(*candidate);
  } else if (!err.empty()) {
    spdlog::error("state: {}; starting without a candidate", err);
  }
  if (const std::shared_ptr<const json> active = s->store_->Active()) {
    s->active_ = *active;
    spdlog::info("active calibration {} (RMS {} px)", s->active_.value("id", "?"),
                 s->active_.value("rms_px", 0.0));
  }
  err.clear();
  if (auto trend = s->store_->LoadVerificationTrend(&err)) {
    s->verification_trend_ = std::move(*trend);
    if (!s->verification_trend_.empty()) s->verification_ = s->verification_trend_.back();
  } else if (!err.empty()) {
    spdlog::error("state: {}; a new verification trend starts", err);
  }
  s->history_size_ = static_cast<int>(s->store_->HistorySize());
  return s;
}

CalibrationService::~CalibrationService() { Shutdown(); }

void CalibrationService::Start() {
  acquisition_ = std::jthread([this](std::stop_token stop) { AcquisitionLoop(stop); });
}

void CalibrationService::Shutdown() {
  if (shut_down_.exchange(true)) return;
  worker_.request_stop();
  acquisition_.request_stop();
  if (worker_.joinable()) worker_.join();
  if (acquisition_.joinable()) acquisition_.join();
  assess_.request_stop();  // only the acquisition thread starts it: none can start now
  if (assess_.joinable()) assess_.join();
  {
    std::lock_guard lock(mu_);
    SaveSessionLocked();
  }
  FlushEvents();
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
  if (!scheduler_) return false;
  const int kept = static_cast<int>(scheduler_->kept().size());
  if (scheduler_->IsReady()) return true;
  if (kept < kMinViewsToCalibrate) return false;
  // A recording cannot show more than it holds: once it ended, or once a whole pass through
  // it kept nothing new, capture is as complete as it will get.
  return source_ended_ ||
         (recording_frames_ > 0 && frames_since_kept_ > recording_frames_);
}

bool CalibrationService::WaitForCaptureComplete(std::chrono::milliseconds timeout) const {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (!CaptureComplete()) {
    std::unique_lock lock(mu_);
    if (changed_.wait_until(lock, deadline) == std::cv_status::timeout) break;
  }
  return CaptureComplete();
}

json CalibrationService::Candidate() const {
  std::lock_guard lock(mu_);
  return candidate_;
}

json CalibrationService::Active() const {
  std::lock_guard lock(mu_);
  return active_;
}

void CalibrationService::SetStateLocked(ServiceState next, const std::string& why) {
  if (next == state_) return;
  const ServiceState previous = state_;
  state_ = next;
  state_since_ = UtcNow();
  spdlog::info("state {} -> {}: {}", ServiceStateName(previous), ServiceStateName(next), why);
  QueueEventLocked("state", {{"state", ServiceStateName(next)},
                             {"previous", ServiceStateName(previous)},
                             {"reason", why},
                             {"status", StatusLocked()}});
  changed_.notify_all();
}

void CalibrationService::QueueEventLocked(const std::string& kind, json data) {
  events_.emplace_back(kind, std::move(data));
}

void CalibrationService::FlushEvents() {
  std::lock_guard sink_lock(sink_mu_);
  std::vector<std::pair<std::string, json>> events;
  {
    std::lock_guard lock(mu_);
    events.swap(events_);
  }
  if (!sink_) return;
  for (const auto& [kind, data] : events) sink_(kind, data);
}

void CalibrationService::SaveSessionLocked() {
  if (!scheduler_) return;
  std::string error;
  if (!store_->SaveSession(scheduler_->SessionToJson(), &error)) {
    // Retried once a second: logged when it first fails (or fails otherwise), not each time.
    if (error != session_save_error_) spdlog::error("cannot save the capture session: {}", error);
    session_save_error_ = error.empty() ? "cannot save the capture session" : error;
    return;
  }
  if (!session_save_error_.empty()) spdlog::info("the capture session is saved again");
  session_save_error_.clear();
}

void CalibrationService::CountInvalidFrameLocked(uint64_t frame_id, const std::string& why) {
  ++frames_invalid_;
  last_invalid_ = "frame " + std::to_string(frame_id) + ": " + why;
  if (why != logged_invalid_) {
    spdlog::error("camera: refused {} (frames like it are counted in status, camera.invalid)",
                  last_invalid_);
    logged_invalid_ = why;
  }
}

// ---------------------------------------------------------------------------------------
// Status.

json CalibrationService::ResultSummaryLocked() const {
  if (candidate_.is_null()) return nullptr;
  if (!candidate_.is_object()) return nullptr;
  const auto views = candidate_.find("views");
  json s = {{"rms_px", FieldOr(candidate_, "rms_px", 0.0)},
            {"method", FieldOr(candidate_, "method", "")},
            {"termination", FieldOr(candidate_, "termination", "")},
            {"finished_at", FieldOr(candidate_, "finished_at", "")},
            {"views", views != candidate_.end() && views->is_array() ? views->size() : 0}};
  if (candidate_.contains("verdict")) s["verdict"] = candidate_["verdict"];
  if (candidate_.contains("verdict_reasons")) s["verdict_reasons"] = candidate_["verdict_reasons"];
  if (candidate_.contains("validation") && candidate_["validation"].is_object()) {
    const json& v = candidate_["validation"];
    if (v.contains("held_out_rms_px")) s["held_out_rms_px"] = v["held_out_rms_px"];
  }
  if (candidate_.contains("intrinsics")) s["intrinsics"] = candidate_["intrinsics"];
  return s;
}

json CalibrationService::StatusLocked() const {
  json camera = {{"source", CameraSourceName(config_.camera.source)},
                 {"connected", camera_connected_},
                 {"state", SourceStateName(camera_state_)},
                 {"frames", frames_},
                 {"incomplete", camera_stats_.num_incomplete},
                 {"skipped", camera_stats_.num_skipped},
                 {"underruns", camera_stats_.num_underruns},
                 {"unreadable", camera_stats_.num_unreadable},
                 {"invalid", frames_invalid_},
                 {"fps", std::round(fps_ * 100.0) / 100.0}};
  if (!camera_error_.empty()) camera["error"] = camera_error_;
  if (!camera_stats_.last_unreadable.empty()) {
    camera["last_unreadable"] = camera_stats_.last_unreadable;
  }
  if (!last_invalid_.empty()) camera["last_invalid"] = last_invalid_;

  json capture = {{"kept", 0},
                  {"target", config_.capture_options.min_views},
                  {"coverage", 0.0},
                  {"border_coverage", 0.0},
                  {"ready", false},
                  {"missing", json::array()},
                  {"rejected", json::object()},
                  {"frames_seen", 0}};
  if (scheduler_) {
    const CaptureGuidance g = scheduler_->Guidance();
    capture["kept"] = g.num_kept;
    capture["coverage"] = g.coverage;
    capture["border_coverage"] = g.border_coverage;
    capture["ready"] = g.ready;
    capture["missing"] = g.missing;
    capture["rejected"] = g.rejected;
    capture["frames_seen"] = g.frames_seen;
    if (g.next_pose.valid) capture["next_pose"] = g.next_pose.text;
    if (scheduler_->NeedsCalibrationUncertainty() && scheduler_->focal_std_fraction() >= 0) {
      capture["uncertainty"] = {{"views", assessed_views_},
                                {"focal_std_fraction", scheduler_->focal_std_fraction()},
                                {"principal_std_px", scheduler_->principal_std_px()}};
    }
  } else {
    capture["missing"] = json::array({"no frame seen yet"});
  }
  capture["frames_wrong_size"] = frames_wrong_size_;
  if (!capture_error_.empty()) capture["error"] = capture_error_;
  if (!session_save_error_.empty()) capture["session_save_error"] = session_save_error_;

  json optimizer = {{"method", CalibrationMethodName(config_.calibration.method)},
                    {"running", optimizer_running_},
                    {"phase", progress_.phase},
                    {"iteration", progress_.iteration},
                    {"iterations", progress_.iterations},
                    {"best_fitness", progress_.best_sse_px2},
                    {"evaluations", progress_.num_evaluations}};

  json active = nullptr;
  if (active_.is_object()) {
    active = {{"id", FieldOr(active_, "id", "")},
              {"activated_at", FieldOr(active_, "activated_at", "")},
              {"rms_px", FieldOr(active_, "rms_px", 0.0)}};
    if (active_.contains("verdict")) active["verdict"] = active_["verdict"];
  }
  json status = {{"state", ServiceStateName(state_)},
                 {"state_since", state_since_},
                 {"camera", camera},
                 {"capture", capture},
                 {"optimizer", optimizer},
                 {"result", ResultSummaryLocked()},
                 {"active", active},
                 {"history", history_size_},
                 {"verification", VerificationSummary(verification_)}};
  if (state_ == ServiceState::kVerifying && verify_scheduler_) {
    status["verification_progress"] = {{"kept", verify_scheduler_->kept().size()},
                                       {"target", config_.verify.views}};
  }
  // Not "error": a reply reserves it for failures, and status is an ok reply.
  if (state_ == ServiceState::kFailed && !error_.empty()) status["failure"] = {{"message", error_}};
  return status;
}

json CalibrationService::Status() const {
  std::lock_guard lock(mu_);
  return StatusLocked();
}

// ---------------------------------------------------------------------------------------
// Acquisition.

void CalibrationService::AcquisitionLoop(std::stop_token stop) {
  bool opened = false;
  bool started = false;
  while (!stop.stop_requested()) {
    if (!opened) {
      const calibd::Status s = source_->Open();
      if (!s.ok()) {
        {
          std::lock_guard lock(mu_);
          if (camera_error_ != s.error) spdlog::warn("camera: {}", s.error);
          camera_error_ = s.error;
          camera_connected_ = false;
          camera_state_ = source_->State();
          changed_.notify_all();
        }
        // A missing camera is a state, not a failure: try again in a second.
        for (int i = 0; i < 10 && !stop.stop_requested(); ++i) {
          std::this_thread::sleep_for(std::chrono::milliseconds(100));
        }
        continue;
      }
      opened = true;
      if (auto* replay = dynamic_cast<ReplaySource*>(source_.get())) {
        std::lock_guard lock(mu_);
        recording_frames_ = static_cast<int64_t>(replay->Files().size());
      }
    }
    if (!started) {
      const calibd::Status s = source_->Start();
      if (!s.ok()) {
        std::lock_guard lock(mu_);
        if (camera_error_ != s.error) spdlog::warn("camera: {}", s.error);
        camera_error_ = s.error;
        camera_connected_ = false;
        std::this_thread::sleep_for(std::chrono::milliseconds(500));
        continue;
      }
      started = true;
      std::lock_guard lock(mu_);
      camera_error_.clear();
      spdlog::info("camera streaming ({})", CameraSourceName(config_.camera.source));
    }
    Frame frame;
    const WaitStatus w = source_->WaitForFrame(std::chrono::milliseconds(100), &frame);
    {
      std::lock_guard lock(mu_);
      camera_stats_ = source_->Statistics();
      camera_state_ = source_->State();
      camera_connected_ = camera_state_ == SourceState::kStreaming;
      if (w == WaitStatus::kEnded && !source_ended_) {
        source_ended_ = true;
        spdlog::info("the recording has ended after {} frames", frames_);
        if (scheduler_ && state_ == ServiceState::kCapturing) {
          const FrameDecision d = scheduler_->Flush();
          if (d.kept) SaveSessionLocked();
        }
        changed_.notify_all();
      }
    }
    if (w == WaitStatus::kEnded) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
      continue;
    }
    {
      // The status once a second, for dashboards that subscribe instead of polling.
      const auto now = std::chrono::steady_clock::now();
      std::lock_guard lock(mu_);
      if (now - last_status_event_ >= std::chrono::seconds(1)) {
        last_status_event_ = now;
        if (!session_save_error_.empty()) SaveSessionLocked();  // the retry of a failed save
        QueueEventLocked("status", StatusLocked());
      }
    }
    if (w == WaitStatus::kFrame) {
      try {
        ProcessFrame(frame);
      } catch (const std::exception& e) {
        // Not expected (CheckFrameImage refuses what OpenCV would throw on), but a frame
        // must never end the daemon: it is counted as invalid, and the next one comes.
        std::lock_guard lock(mu_);
        CountInvalidFrameLocked(frame.frame_id, "processing it failed: " + WhatOf(e));
      }
    }
    FlushEvents();
  }
  if (started) source_->Stop();
}

void CalibrationService::ProcessFrame(const Frame& frame) {
  bool capturing;
  bool periodic = false;
  // What no camera should deliver (empty, huge, a type its pixel format contradicts) is
  // refused here, before anything that would abort or throw on it.
  const std::string invalid = CheckFrameImage(frame.image, frame.pixel_format);
  {
    std::lock_guard lock(mu_);
    ++frames_;
    if (!invalid.empty()) {
      CountInvalidFrameLocked(frame.frame_id, invalid);
      changed_.notify_all();
      return;
    }
    if (last_frame_ns_ > 0 && frame.host_timestamp_ns > last_frame_ns_) {
      const double instant = 1e9 / static_cast<double>(frame.host_timestamp_ns - last_frame_ns_);
      fps_ = fps_ == 0.0 ? instant : 0.9 * fps_ + 0.1 * instant;
    }
    last_frame_ns_ = frame.host_timestamp_ns;
    capturing = state_ == ServiceState::kCapturing || state_ == ServiceState::kVerifying;
    periodic = !capturing && PeriodicVerificationDueLocked();
  }
  if (!capturing && !periodic) {
    prefilter_.Reset();
    return;
  }
  const cv::Mat gray = (IsBayer(frame.pixel_format) || frame.pixel_format == PixelFormat::kBgr8)
                           ? ToGray8(frame.image, frame.pixel_format)
                           : frame.image;
  const ImageSize size{gray.cols, gray.rows};
  // A kept view's image is saved in the state dir (StateStore::SaveSessionImage); its name
  // there, relative to the state dir, is the view's `image`.
  auto image_name = [](uint64_t id) { return "frame" + std::to_string(id) + ".png"; };
  const CaptureFrame cf{frame.frame_id, static_cast<double>(frame.host_timestamp_ns) * 1e-9,
                        std::string(StateStore::kSessionImagesFolder) + "/" +
                            image_name(frame.frame_id)};
  // Detection runs without the lock: status requests are answered meanwhile.
  const bool moving = prefilter_.Changed(gray);
  BoardDetection detection;
  if (!moving) detection = DetectBoard(gray, config_.board, DetectorOptions{});

  std::unique_lock lock(mu_);
  if (state_ == ServiceState::kVerifying || (periodic && PeriodicVerificationDueLocked())) {
    FeedVerificationLocked(cf, size, moving, detection);
    return;
  }
  if (state_ != ServiceState::kCapturing) return;  // stopped while detecting
  if (!scheduler_) {
    scheduler_.emplace(config_.board, size, config_.capture_options);
    session_size_ = size;
  }
  if (!(session_size_ == size)) {
    const ImageSize& expected = session_size_;
    const std::string e = "frames are " + std::to_string(size.width) + "x" +
                          std::to_string(size.height) + " but the session was captured at " +
                          std::to_string(expected.width) + "x" + std::to_string(expected.height) +
                          ": `reset` starts a new session";
    // Logged once per kind: a stream that alternates sizes must not flood the log.
    if (logged_capture_error_ != e) spdlog::error("{}", e);
    logged_capture_error_ = e;
    capture_error_ = e;
    ++frames_wrong_size_;
    changed_.notify_all();
    return;
  }
  capture_error_.clear();  // a frame of the session's size: the mismatch is over
  const FrameDecision d = moving ? scheduler_->FeedMoving(cf) : scheduler_->Feed(cf, detection);
  ++frames_since_kept_;
  // The images of frames the scheduler may still keep (at most MaxPendingFrames()), until it
  // settles them; the kept one is written below.
  for (const auto& [id, reason] : d.settled) pending_images_.erase(id);
  cv::Mat kept_image;
  if (d.kept) {
    const auto it = pending_images_.find(d.kept->frame_id);
    if (it != pending_images_.end()) {
      kept_image = std::move(it->second);
      pending_images_.erase(it);
    } else if (d.kept->frame_id == cf.frame_id) {
      kept_image = gray;
    }
  }
  // A copy: frames share the source's small buffer pool, which must not be held for long.
  if (d.pending) pending_images_[cf.frame_id] = gray.clone();
  // Per frame only the cheap figures; the full guidance when a view was kept.
  const int num_kept = static_cast<int>(scheduler_->kept().size());
  const double coverage = scheduler_->coverage();
  std::set<uint64_t> reported;
  for (const auto& [id, reason] : d.settled) {
    QueueEventLocked("view", {{"frame", id},
                              {"kept", false},
                              {"reason", RejectReasonName(reason)},
                              {"kept_count", num_kept},
                              {"coverage", coverage}});
    reported.insert(id);
  }
  if (d.rejected != RejectReason::kNone && !reported.count(cf.frame_id)) {
    QueueEventLocked("view", {{"frame", cf.frame_id},
                              {"kept", false},
                              {"reason", RejectReasonName(d.rejected)},
                              {"kept_count", num_kept},
                              {"coverage", coverage}});
  }
  if (d.kept) {
    const CaptureGuidance g = scheduler_->Guidance();
    frames_since_kept_ = 0;
    // The target is not a limit: more views are kept while they add something.
    spdlog::info("{} {} kept, {} wanted (frame {}): {}", g.num_kept,
                 g.num_kept == 1 ? "view" : "views", config_.capture_options.min_views,
                 d.kept->frame_id, d.kept->reason);
    QueueEventLocked("view", {{"frame", d.kept->frame_id},
                              {"kept", true},
                              {"reason", d.kept->reason},
                              {"kept_count", g.num_kept},
                              {"coverage", g.coverage},
                              {"ready", g.ready},
                              {"missing", g.missing}});
    if (kept_image.empty()) {  // not expected: the scheduler names only frames it was fed
      spdlog::error("kept view {} has no image to save", d.kept->frame_id);
      SaveSessionLocked();
    }
  }
  MaybeAssessLocked();
  changed_.notify_all();
  if (kept_image.empty()) return;

  // The image first, then the session that names it (a crash in between leaves an image no
  // session names). Encoding takes 30-100 ms: not under the lock.
  const uint64_t serial = session_serial_;
  lock.unlock();
  std::vector<uchar> png;
  std::string error;
  if (!cv::imencode(".png", kept_image, png, {cv::IMWRITE_PNG_COMPRESSION, 1})) {
    error = "cannot encode the image of frame " + std::to_string(d.kept->frame_id) + " as PNG";
  }
  lock.lock();
  if (serial != session_serial_) return;  // `reset` meanwhile: the view is gone
  if (error.empty()) {
    store_->SaveSessionImage(image_name(d.kept->frame_id), std::string(png.begin(), png.end()),
                             &error);
  }
  // On failure the view (its corners) stays; only its picture is missing from later reports.
  if (!error.empty()) {
    spdlog::error("kept view {}: its image was not saved: {}", d.kept->frame_id, error);
  }
  SaveSessionLocked();
  changed_.notify_all();
}

void CalibrationService::MaybeAssessLocked() {
  if (!scheduler_ || !scheduler_->NeedsCalibrationUncertainty() || assessing_) return;
  const int views = static_cast<int>(scheduler_->kept().size());
  if (views < kMinViewsToCalibrate || views == assessed_views_) return;
  // The previous run has finished (assessing_ is false): its thread only returns now.
  if (assess_.joinable()) assess_.join();
  assessing_ = true;
  assess_ =
      std::jthread([this, data = scheduler_->ToCalibrationData(), serial = session_serial_,
                    views](std::stop_token stop) { AssessWorker(stop, data, serial, views); });
}

void CalibrationService::AssessWorker(std::stop_token stop, CalibrationData data, uint64_t serial,
                                      int views) {
  CalibrationResult r;
  try {
    r = Calibrate(data, CaptureScheduler::IntermediateCalibrationOptions(), nullptr, {}, stop);
  } catch (const std::exception& e) {
    r = CalibrationResult{};  // not usable: no uncertainty this time
    r.error = "the intermediate calibration failed unexpectedly: " + WhatOf(e);
  }
  std::lock_guard lock(mu_);
  assessing_ = false;
  if (stop.stop_requested() || serial != session_serial_ || !scheduler_) return;
  assessed_views_ = views;  // tried: not again until the kept views change
  if (scheduler_->SetCalibrationUncertainty(r)) {
    spdlog::info(
        "intermediate calibration of {} views: focal length std {:.3g}%, principal point std "
        "{:.3g} px",
        views, 100.0 * scheduler_->focal_std_fraction(), scheduler_->principal_std_px());
  } else {
    spdlog::warn("intermediate calibration of {} views gave no uncertainty: {}", views,
                 !r.error.empty() ? r.error : r.uncertainty.error);
  }
  changed_.notify_all();
  // Events are left to the next frame's flush: FlushEvents here could wait for mu_ while
  // the acquisition thread, holding it, joins this thread.
}

// ---------------------------------------------------------------------------------------
// Verification: fresh views of the board, in a scheduler of their own, checked against the
// active calibration (core/verification.h) once enough are kept.

void CalibrationService::SetVerifyEverySeconds(double every_s) {
  std::lock_guard lock(mu_);
  config_.verify.every_s = every_s;
}

bool CalibrationService::PeriodicVerificationDueLocked() const {
  if (config_.verify.every_s <= 0.0 || active_.is_null()) return false;
  if (state_ != ServiceState::kIdle && state_ != ServiceState::kDone &&
      state_ != ServiceState::kFailed) {
    return false;
  }
  return last_verification_ == std::chrono::steady_clock::time_point{} ||
         std::chrono::steady_clock::now() - last_verification_ >=
             std::chrono::duration<double>(config_.verify.every_s);
}

void CalibrationService::FeedVerificationLocked(const CaptureFrame& frame, const ImageSize& size,
                                                bool moving, const BoardDetection& detection) {
  if (state_ != ServiceState::kVerifying && verification_trigger_ != "periodic") {
    // A periodic verification starts: it reads the active calibration as `verify` does.
    std::string error;
    if (!CalibrationDocumentFromJson(active_, &active_document_, &error)) {
      spdlog::error("periodic verification: the active calibration cannot be read: {}", error);
      last_verification_ = std::chrono::steady_clock::now();
      return;
    }
    active_size_ = active_document_.image_size;
    verify_scheduler_.reset();
    verification_trigger_ = "periodic";
  }
  if (!verify_scheduler_) {
    if (!(size == active_size_)) {
      FinishVerificationLocked(nullptr, "frames are " + std::to_string(size.width) + "x" +
                                            std::to_string(size.height) +
                                            " but the active calibration is for " +
                                            std::to_string(active_size_.width) + "x" +
                                            std::to_string(active_size_.height));
      return;
    }
    verify_scheduler_.emplace(config_.board, size, config_.capture_options);
  }
  const FrameDecision d =
      moving ? verify_scheduler_->FeedMoving(frame) : verify_scheduler_->Feed(frame, detection);
  if (!d.kept) return;
  const int kept = static_cast<int>(verify_scheduler_->kept().size());
  spdlog::info("verification: kept fresh view {} of {}", kept, config_.verify.views);
  QueueEventLocked("view", {{"frame", d.kept->frame_id},
                            {"kept", true},
                            {"verification", true},
                            {"reason", d.kept->reason},
                            {"kept_count", kept}});
  if (kept < config_.verify.views) return;
  const CalibrationData fresh = verify_scheduler_->ToCalibrationData();
  const VerificationResult r = VerifyCalibration(active_document_, fresh, VerificationOptions{});
  json doc = r;
  doc["verified_at"] = UtcNow();
  doc["views"] = kept;
  doc["trigger"] = verification_trigger_;
  FinishVerificationLocked(doc, r.usable ? "" : r.error);
}

void CalibrationService::FinishVerificationLocked(const json& result, const std::string& error) {
  verify_scheduler_.reset();
  verification_trigger_.clear();
  last_verification_ = std::chrono::steady_clock::now();
  if (!error.empty() || result.is_null()) {
    verification_ = {{"verdict", nullptr}, {"error", error}, {"verified_at", UtcNow()}};
    spdlog::error("verification failed: {}", error);
  } else {
    verification_ = result;
    spdlog::info("verification: {} ({} fresh views)", result.value("verdict", "?"),
                 result.value("views", 0));
    // The trend: every verification's summary, newest last, kept in the state directory.
    verification_trend_.push_back(VerificationSummary(result));
    while (verification_trend_.size() > 500) verification_trend_.erase(verification_trend_.begin());
    std::string write_error;
    if (!WriteFileAtomically(config_.state_dir + "/verification_trend.json",
                             json({{"schema", "calibd.verification_trend/1"},
                                   {"verifications", verification_trend_}})
                                     .dump(1) + "\n",
                             &write_error)) {
      spdlog::error("cannot save the verification trend: {}", write_error);
    }
  }
  QueueEventLocked("drift", VerificationSummary(verification_));
  if (state_ == ServiceState::kVerifying) {
    SetStateLocked(state_before_verify_, "verification finished");
  }
}

json CalibrationService::VerificationSummary(const json& v) {
  if (!v.is_object()) return nullptr;
  json s = {{"verdict", v.value("verdict", json(nullptr))},
            {"verified_at", FieldOr(v, "verified_at", "")},
            {"calibration_id", FieldOr(v, "calibration_id", "")}};
  if (v.contains("error") && !v["error"].is_null() && v["error"] != "") s["error"] = v["error"];
  if (v.contains("reasons")) s["reasons"] = v["reasons"];
  if (v.contains("views")) s["views"] = v["views"];
  if (v.contains("trigger")) s["trigger"] = v["trigger"];
  if (v.contains("residuals") && v["residuals"].is_object()) {
    s["residual_rms_px"] = FieldOr(v["residuals"], "rms_px", 0.0);
    s["residual_ratio"] = FieldOr(v["residuals"], "residual_ratio", 0.0);
  }
  if (v.contains("refit") && FieldOr(v["refit"], "run", false)) {
    s["significance_sigma"] = FieldOr(v["refit"], "significance_sigma", 0.0);
    s["projection_rms_px"] = FieldOr(v["refit"], "projection_rms_px", 0.0);
  }
  return s;
}

// ---------------------------------------------------------------------------------------
// Calibration worker.

void CalibrationService::CalibrationWorker(std::stop_token stop, CalibrationData data) {
  spdlog::info("calibrating: {} views, method {}", data.views.size(),
               CalibrationMethodName(config_.calibration.method));
  auto callback = [&](const CalibrationProgress& p) {
    const auto now = std::chrono::steady_clock::now();
    bool publish = false;
    {
      std::lock_guard lock(mu_);
      progress_ = p;
      if (now - last_progress_event_ >= std::chrono::milliseconds(100)) {
        last_progress_event_ = now;
        json params = json::object();
        for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) params[kParamNames[i]] = p.params[i];
        QueueEventLocked("progress", {{"phase", p.phase},
                                      {"iteration", p.iteration},
                                      {"iterations", p.iterations},
                                      {"best_fitness", p.best_sse_px2},
                                      {"evaluations", p.num_evaluations},
                                      {"parameters", params}});
        publish = true;
      }
    }
    if (publish) FlushEvents();
  };
  CalibrationResult result;
  try {
    result = Calibrate(data, config_.calibration, pool_.get(), callback, stop);
  } catch (const std::exception& e) {
    // A bug in core, but the daemon goes on: the calibration failed, and says so.
    result = CalibrationResult{};
    result.termination = CalibrationTermination::kFailed;
    result.error = "the calibration failed unexpectedly: " + WhatOf(e);
  }
  json doc = result;
  doc["finished_at"] = UtcNow();
  {
    std::lock_guard lock(mu_);
    optimizer_running_ = false;
    if (stop.stop_requested() || result.termination == CalibrationTermination::kCancelled) {
      SetStateLocked(ServiceState::kIdle, "calibration cancelled");
    } else if (!result.usable) {
      error_ = result.error.empty() ? "the calibration produced no usable result" : result.error;
      SetStateLocked(ServiceState::kFailed, error_);
    } else {
      candidate_ = doc;
      std::string error;
      if (!store_->SaveCandidate(candidate_, &error)) {
        spdlog::error("cannot save the candidate calibration: {}", error);
      }
      spdlog::info("calibration finished: {}", result.BriefReport());
      QueueEventLocked("result", {{"result", ResultSummaryLocked()}});
      SetStateLocked(ServiceState::kDone, result.BriefReport());
    }
  }
  FlushEvents();
}

// ---------------------------------------------------------------------------------------
// Requests.

json CalibrationService::HandleRequest(const ControlRequest& request) {
  std::lock_guard request_lock(request_mu_);
  json reply;
  try {
    reply = Reply(request);
  } catch (const std::exception& e) {
    // A bug, but one request's: the daemon answers it and goes on. "unexpected" marks it for
    // the fuzz target (tools/fuzz/daemon_request_fuzz.h), which treats it as a finding.
    spdlog::error("{}: unexpected exception: {}", ControlCommandName(request.command), WhatOf(e));
    reply = Error(request, ControlErrorCode::kInternal,
                  std::string("unexpected exception while handling ") +
                      ControlCommandName(request.command) + ": " + WhatOf(e));
  }
  FlushEvents();
  return reply;
}

json CalibrationService::Reply(const ControlRequest& request) {
  switch (request.command) {
    case ControlCommand::kStatus:
      return OkReply(request.id, Status());

    case ControlCommand::kSubscribe:
      // The control server answers subscriptions itself; reaching here means a caller
      // without a connection (a test, --once), where there is nothing to subscribe.
      return Error(request, ControlErrorCode::kInvalidState,
                   "subscribe needs a connection to the control socket");

    case ControlCommand::kGetResult: {
      std::lock_guard lock(mu_);
      if (!candidate_.is_null()) return OkReply(request.id, {{"source", "candidate"}, {"result", candidate_}});
      if (!active_.is_null()) return OkReply(request.id, {{"source", "active"}, {"result", active_}});
      return Error(request, ControlErrorCode::kInvalidState,
                   "no calibration yet: capture views (start_capture), then calibrate");
    }

    case ControlCommand::kGetActive: {
      // Not under mu_ (the frame path's lock), and no file is read: the store keeps the
      // active document and the history index in memory, under a lock of its own.
      const std::shared_ptr<const json> active = store_->Active();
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
      const std::string folder = store_->CalibrationFolder(active->value("id", std::string()));
      return OkReply(request.id, {{"result", *active}, {"history", history}, {"folder", folder}});
    }

    case ControlCommand::kVerify: {
      std::lock_guard lock(mu_);
      if (state_ == ServiceState::kCapturing || state_ == ServiceState::kCalibrating ||
          state_ == ServiceState::kVerifying) {
        return Error(request, ControlErrorCode::kInvalidState,
                     std::string("cannot verify while ") + ServiceStateName(state_));
      }
      if (active_.is_null()) {
        return Error(request, ControlErrorCode::kInvalidState,
                     "no active calibration to verify: calibrate, then save");
      }
      std::string error;
      if (!CalibrationDocumentFromJson(active_, &active_document_, &error)) {
        return Error(request, ControlErrorCode::kInternal,
                     "the active calibration cannot be read: " + error);
      }
      active_size_ = active_document_.image_size;
      verify_scheduler_.reset();
      verification_trigger_ = "request";
      state_before_verify_ = state_;
      SetStateLocked(ServiceState::kVerifying,
                     "verify: show the board in " + std::to_string(config_.verify.views) +
                         " still poses");
      return OkReply(request.id, {{"state", "verifying"}, {"views", config_.verify.views}});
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
      frames_since_kept_ = 0;
      capture_error_.clear();
      verify_scheduler_.reset();  // a periodic verification gives way
      verification_trigger_.clear();
      SetStateLocked(ServiceState::kCapturing, "start_capture");
      return OkReply(request.id, {{"state", ServiceStateName(state_)}});
    }

    case ControlCommand::kStopCapture: {
      std::lock_guard lock(mu_);
      if (state_ != ServiceState::kCapturing) {
        return Error(request, ControlErrorCode::kInvalidState,
                     std::string("not capturing (state ") + ServiceStateName(state_) + ")");
      }
      if (scheduler_ && scheduler_->Flush().kept) SaveSessionLocked();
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
        const int kept = scheduler_ ? static_cast<int>(scheduler_->kept().size()) : 0;
        if (kept < kMinViewsToCalibrate) {
          return Error(request, ControlErrorCode::kInvalidState,
                       "only " + std::to_string(kept) + " views kept; calibrating needs at least " +
                           std::to_string(kMinViewsToCalibrate) + " (start_capture and show the board)");
        }
        if (state_ == ServiceState::kCapturing && scheduler_->Flush().kept) SaveSessionLocked();
        data = scheduler_->ToCalibrationData();
        progress_ = CalibrationProgress{};
        optimizer_running_ = true;
        error_.clear();
        SetStateLocked(ServiceState::kCalibrating,
                       "calibrate: " + std::to_string(data.views.size()) + " views");
      }
      // The previous worker (if any) has finished: its state is no longer calibrating.
      if (worker_.joinable()) worker_.join();
      worker_ = std::jthread(
          [this, data = std::move(data)](std::stop_token stop) { CalibrationWorker(stop, data); });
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
          verify_scheduler_.reset();
          SetStateLocked(state_before_verify_, "verification cancelled");
          return OkReply(request.id, {{"state", ServiceStateName(state_)}});
        }
        if (state_ != ServiceState::kCalibrating) {
          return Error(request, ControlErrorCode::kInvalidState,
                       std::string("nothing to cancel (state ") + ServiceStateName(state_) + ")");
        }
      }
      worker_.request_stop();
      // The worker honours the stop within one optimizer iteration; reply once it has.
      WaitForState({ServiceState::kIdle, ServiceState::kDone, ServiceState::kFailed},
                   std::chrono::seconds(5));
      return OkReply(request.id, {{"state", ServiceStateName(state())}});
    }

    case ControlCommand::kSave: {
      std::lock_guard lock(mu_);
      if (state_ == ServiceState::kCalibrating) {
        return Error(request, ControlErrorCode::kInvalidState, "calibrating: wait for the result");
      }
      if (candidate_.is_null()) {
        return Error(request, ControlErrorCode::kInvalidState,
                     "no candidate calibration to save: calibrate first");
      }
      if (FieldOr(candidate_, "verdict", "pass") != "pass" && !request.force) {
        std::string reasons;
        if (candidate_.contains("verdict_reasons") && candidate_["verdict_reasons"].is_array()) {
          for (const auto& r : candidate_["verdict_reasons"]) {
            reasons += (reasons.empty() ? "" : "; ") + VerdictReasonText(r);
          }
        }
        return Error(request, ControlErrorCode::kInvalidState,
                     "the candidate failed the quality gate (" + reasons +
                         "); the active calibration is unchanged. save with force to use it anyway");
      }
      std::string error;
      CalibrationDocument candidate;
      if (!CalibrationDocumentFromJson(candidate_, &candidate, &error)) {
        return Error(request, ControlErrorCode::kInternal,
                     "the candidate calibration cannot be read: " + error);
      }
      const std::string yaml = ToOpenCvYaml(ExportCalibrationFromDocument(candidate));
      json doc = candidate_;
      if (request.force && FieldOr(candidate_, "verdict", "pass") != "pass") doc["forced"] = true;
      // The views' pictures go into the history folder with it (for later reports).
      std::vector<std::string> images;
      const std::string prefix = std::string(StateStore::kSessionImagesFolder) + "/";
      for (const auto& v : doc.value("views", json::array())) {
        const std::string image = v.is_object() ? v.value("image", std::string()) : "";
        if (image.rfind(prefix, 0) != 0) continue;
        const std::string name = image.substr(prefix.size());
        if (std::filesystem::is_regular_file(store_->SessionImagesPath() + "/" + name)) {
          images.push_back(name);
        } else {
          spdlog::warn("activating without the image of view {}: {} is missing", image,
                       store_->SessionImagesPath() + "/" + name);
        }
      }
      const auto id = store_->Activate(doc, yaml, &error, images);
      // The store's active document is what `active` names, even after a failed fsync.
      if (const std::shared_ptr<const json> active = store_->Active()) active_ = *active;
      history_size_ = static_cast<int>(store_->HistorySize());
      if (!id) return Error(request, ControlErrorCode::kInternal, error);
      if (!error.empty()) spdlog::warn("state: {}", error);  // the activation stands
      spdlog::info("activated calibration {} (RMS {} px)", *id, candidate_.value("rms_px", 0.0));
      QueueEventLocked("result", {{"activated", *id}, {"result", ResultSummaryLocked()}});
      return OkReply(request.id, {{"active", {{"id", *id},
                                              {"activated_at", active_.value("activated_at", "")},
                                              {"rms_px", active_.value("rms_px", 0.0)}}},
                                  {"history", history_size_}});
    }

    case ControlCommand::kReset: {
      std::lock_guard lock(mu_);
      if (state_ == ServiceState::kCalibrating) {
        return Error(request, ControlErrorCode::kInvalidState, "calibrating: cancel first");
      }
      std::string error;
      if (!store_->ClearSession(&error) || !store_->ClearCandidate(&error)) {
        return Error(request, ControlErrorCode::kInternal, error);
      }
      scheduler_.reset();
      pending_images_.clear();
      ++session_serial_;
      assessed_views_ = 0;
      candidate_ = nullptr;
      capture_error_.clear();
      session_save_error_.clear();  // the session is gone: nothing left unsaved
      error_.clear();
      progress_ = CalibrationProgress{};
      SetStateLocked(ServiceState::kIdle, "reset");
      return OkReply(request.id, {{"state", "idle"}});
    }
  }
  return Error(request, ControlErrorCode::kInternal, "unhandled command");
}

}  // namespace calibd
