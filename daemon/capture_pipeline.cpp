#include "daemon/capture_pipeline.h"

#include <chrono>
#include <cstdio>
#include <set>
#include <vector>

#include <spdlog/spdlog.h>
#include <opencv2/imgcodecs.hpp>

#include "daemon/state_store.h"
#include "daemon/write_queue.h"
#include "drivers/pixel_conversion.h"

namespace calibd {

namespace {

// A kept view's image is saved in the state dir (StateStore::SaveSessionImage); its name
// there, relative to the state dir, is the view's `image`.
std::string ImageName(uint64_t frame_id) { return "frame" + std::to_string(frame_id) + ".png"; }

// 30 rather than 30.000000, as the configuration writes it.
std::string FormatMm(double mm) {
  char text[32];
  std::snprintf(text, sizeof text, "%.10g", mm);
  return text;
}

}  // namespace

CapturePipeline::CapturePipeline(const BoardSpec& board,
                                 const std::optional<CharucoBoardSpec>& charuco,
                                 const CaptureSchedulerOptions& options, std::mutex& mu,
                                 std::condition_variable& changed, StateStore* store,
                                 WriteQueue* writes, EventQueue* events, Host* host)
    : board_(charuco ? charuco->ChessboardEquivalent() : board),
      charuco_(charuco),
      options_(options),
      mu_(mu),
      changed_(changed),
      store_(store),
      writes_(writes),
      events_(events),
      host_(host) {}

CapturePipeline::~CapturePipeline() { writes_->Drain(); }

std::string CapturePipeline::SessionTargetMismatch(const CaptureScheduler& session) const {
  auto describe = [](const BoardSpec& b, const std::optional<CharucoBoardSpec>& c) {
    if (c) return c->Describe();
    return "chessboard " + std::to_string(b.cols) + "x" + std::to_string(b.rows) +
           " inner corners of " + FormatMm(b.square_mm) + " mm";
  };
  const BoardSpec& b = session.board();
  const std::optional<CharucoBoardSpec>& c = session.charuco();
  bool same = c.has_value() == charuco_.has_value();
  if (same && c) {
    same = c->squares_x == charuco_->squares_x && c->squares_y == charuco_->squares_y &&
           c->square_mm == charuco_->square_mm && c->marker_mm == charuco_->marker_mm &&
           c->dictionary == charuco_->dictionary;
  } else if (same) {
    same = b.cols == board_.cols && b.rows == board_.rows && b.square_mm == board_.square_mm;
  }
  if (same) return "";
  return "the session is of the " + describe(b, c) + ", the configuration's board is the " +
         describe(board_, charuco_);
}

void CapturePipeline::RestoreLocked(CaptureScheduler scheduler) {
  scheduler_.emplace(std::move(scheduler));
  session_size_ = scheduler_->ToCalibrationData().image_size;
}

void CapturePipeline::StartCaptureLocked() {
  frames_since_kept_ = 0;
  capture_error_.clear();
}

void CapturePipeline::FlushLocked() {
  if (!scheduler_) return;
  const std::map<RejectReason, int> rejected_before = scheduler_->rejected();
  const size_t kept_before = scheduler_->kept().size();
  const FrameDecision d = scheduler_->Flush();
  CountLocked(rejected_before, kept_before);
  std::optional<cv::Mat> image = TakeSettledImagesLocked(d, nullptr, 0);
  if (d.kept) WriteSessionLocked(d.kept->frame_id, std::move(image));
}

std::optional<cv::Mat> CapturePipeline::TakeSettledImagesLocked(const FrameDecision& d,
                                                                const cv::Mat* current,
                                                                uint64_t current_id) {
  std::optional<cv::Mat> kept;
  if (d.kept) {
    const auto it = pending_images_.find(d.kept->frame_id);
    if (it != pending_images_.end()) {
      kept = std::move(it->second);
    } else if (current != nullptr && d.kept->frame_id == current_id) {
      // A copy: frames share the source's small buffer pool, and the write comes later.
      kept = current->clone();
    }
  }
  for (const auto& [id, reason] : d.settled) pending_images_.erase(id);
  if (d.kept) pending_images_.erase(d.kept->frame_id);
  return kept;
}

void CapturePipeline::CountLocked(const std::map<RejectReason, int>& rejected_before,
                                  size_t kept_before) {
  const size_t kept = scheduler_->kept().size();
  if (kept > kept_before) views_kept_total_ += kept - kept_before;
  for (const auto& [reason, count] : scheduler_->rejected()) {
    const auto it = rejected_before.find(reason);
    const int before = it == rejected_before.end() ? 0 : it->second;
    if (count > before) views_rejected_total_[RejectReasonName(reason)] += count - before;
  }
}

void CapturePipeline::RecordLatency(std::chrono::steady_clock::duration took) {
  const double ms = std::chrono::duration<double, std::milli>(took).count();
  std::lock_guard lock(mu_);
  if (latency_ms_.size() < kLatencyWindow) {
    latency_ms_.push_back(ms);
  } else {
    latency_ms_[latency_next_] = ms;
    latency_next_ = (latency_next_ + 1) % kLatencyWindow;
  }
  ++frames_processed_;
  processing_total_ms_ += ms;
}

std::optional<protocol::FrameLatency> CapturePipeline::LatencyLocked() const {
  return FrameLatencyOf(latency_ms_, frames_processed_, processing_total_ms_);
}

void CapturePipeline::RecordingEndedLocked(bool capturing) {
  source_ended_ = true;
  if (capturing) FlushLocked();
  changed_.notify_all();
}

void CapturePipeline::SaveSessionLocked() {
  if (scheduler_) WriteSessionLocked(0, std::nullopt);
}

void CapturePipeline::WriteSessionLocked(uint64_t kept_frame_id, std::optional<cv::Mat> image) {
  // The session as of now (it names every view kept so far, whose images were posted before
  // this one: the queue keeps their order).
  nlohmann::json session = scheduler_->SessionToJson();
  const uint64_t seq = ++save_seq_;
  const uint64_t serial = session_serial_;
  const bool posted = writes_->Post(
      [this, seq, serial, kept_frame_id, image = std::move(image), session = std::move(session)] {
        // The image first, then the session that names it (a crash in between leaves an image no
        // session names). Encoding takes 30-100 ms: without any lock. Huffman coding only
        // (no LZ77 match search): at 1624x1234, 31 against 40 ms of CPU and 0.93 against
        // 1.08 MB for a rendered view, 4.6 against 6.1 ms and 0.14 against 0.15 MB for
        // OpenCV's left01.jpg; lossless either way.
        const std::vector<int> params = {cv::IMWRITE_PNG_COMPRESSION, 1, cv::IMWRITE_PNG_STRATEGY,
                                         cv::IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY};
        std::vector<uchar> png;
        std::string error;
        if (image && !cv::imencode(".png", *image, png, params)) {
          error = "cannot encode the image of frame " + std::to_string(kept_frame_id) + " as PNG";
        }
        std::unique_lock lock(mu_);
        if (serial != session_serial_) return;  // `reset` meanwhile: the session is gone
        std::string save_error;
        {
          // Taken before the service mutex is released: a `reset` waits for these writes, and
          // clears the files only after them (see the header).
          std::lock_guard io(session_io_mu_);
          lock.unlock();
          if (image && error.empty()) {
            store_->SaveSessionImage(ImageName(kept_frame_id), std::string(png.begin(), png.end()),
                                     &error);
          }
          if (!store_->SaveSession(session, &save_error) && save_error.empty()) {
            save_error = "cannot save the capture session";
          }
        }
        // On failure the view (its corners) stays; only its picture is missing from later reports.
        if (image && !error.empty()) {
          spdlog::error("kept view {}: its image was not saved: {}", kept_frame_id, error);
        }
        lock.lock();
        RecordSaveLocked(seq, save_error);
        changed_.notify_all();
      });
  if (!posted) {  // not expected: the service stops the queue after the last frame
    RecordSaveLocked(seq, "the capture session was not saved: the daemon is stopping");
  }
}

void CapturePipeline::RecordSaveLocked(uint64_t seq, const std::string& error) {
  if (seq < save_recorded_) return;  // a newer write's outcome is already shown
  save_recorded_ = seq;
  if (!error.empty()) {
    // Retried once a second: logged when it first fails (or fails otherwise), not each time.
    if (error != session_save_error_) spdlog::error("cannot save the capture session: {}", error);
    session_save_error_ = error;
    return;
  }
  if (!session_save_error_.empty()) spdlog::info("the capture session is saved again");
  session_save_error_.clear();
}

void CapturePipeline::RetrySessionSaveLocked() {
  // Not while a write is queued: its outcome is what the retry would find out.
  if (!session_save_error_.empty() && writes_->Pending() == 0) SaveSessionLocked();
}

bool CapturePipeline::ResetLocked(std::string* error) {
  {
    std::lock_guard io(session_io_mu_);
    if (!store_->ClearSession(error)) return false;
  }
  scheduler_.reset();
  pending_images_.clear();
  ++session_serial_;
  session_serial_seen_.store(session_serial_);
  assessed_views_ = 0;
  capture_error_.clear();
  session_save_error_.clear();  // the session is gone: nothing left unsaved
  return true;
}

int CapturePipeline::NumKeptLocked() const {
  return scheduler_ ? static_cast<int>(scheduler_->kept().size()) : 0;
}

CalibrationData CapturePipeline::CalibrationDataLocked() const {
  return scheduler_ ? scheduler_->ToCalibrationData() : CalibrationData{};
}

bool CapturePipeline::CaptureCompleteLocked(int min_views) const {
  if (!scheduler_) return false;
  if (scheduler_->IsReady()) return true;
  if (NumKeptLocked() < min_views) return false;
  // A recording cannot show more than it holds: once it ended, or once a whole pass through
  // it kept nothing new, capture is as complete as it will get.
  return source_ended_ || (recording_frames_ > 0 && frames_since_kept_ > recording_frames_);
}

CaptureSnapshot CapturePipeline::SnapshotLocked() const {
  CaptureSnapshot s;
  s.target = options_.min_views;
  if (scheduler_) {
    s.guidance = scheduler_->Guidance();
    if (scheduler_->NeedsCalibrationUncertainty() && scheduler_->focal_std_fraction() >= 0) {
      s.has_uncertainty = true;
      s.uncertainty_views = assessed_views_;
      s.focal_std_fraction = scheduler_->focal_std_fraction();
      s.principal_std_px = scheduler_->principal_std_px();
      s.max_focal_std_fraction = options_.max_focal_std_fraction;
      s.max_principal_std_px = options_.max_principal_std_px;
    }
  }
  s.frames_wrong_size = frames_wrong_size_;
  s.detections_reused = detections_reused_;
  s.fits_skipped = fits_skipped_;
  s.error = capture_error_;
  s.session_save_error = session_save_error_;
  return s;
}

bool CapturePipeline::TakeAssessmentLocked(int min_views, CalibrationData* data, uint64_t* serial,
                                           int* views) {
  if (!scheduler_ || !scheduler_->NeedsCalibrationUncertainty() || assessing_) return false;
  const int kept = NumKeptLocked();
  if (kept < min_views || kept == assessed_views_) return false;
  assessing_ = true;
  *data = scheduler_->ToCalibrationData();
  *serial = session_serial_;
  *views = kept;
  return true;
}

void CapturePipeline::ApplyAssessmentLocked(const CalibrationResult& r, uint64_t serial, int views,
                                            bool cancelled) {
  assessing_ = false;
  if (cancelled || serial != session_serial_ || !scheduler_) return;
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
}

std::string CapturePipeline::Process(const Frame& frame) {
  // The frame's processing time (status.camera.latency), recorded however this returns:
  // declared first, so it is destroyed last, once every lock below is released and the live
  // view has had its frame.
  struct LatencyRecorder {
    CapturePipeline* pipeline;
    std::chrono::steady_clock::time_point started;
    ~LatencyRecorder() { pipeline->RecordLatency(std::chrono::steady_clock::now() - started); }
  } recorder{this, std::chrono::steady_clock::now()};
  // What no camera should deliver (empty, huge, a type its pixel format contradicts) is
  // refused here, before anything that would abort or throw on it.
  const std::string invalid = CheckFrameImage(frame.image, frame.pixel_format);
  if (!invalid.empty()) return invalid;
  const int64_t now_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                             std::chrono::steady_clock::now().time_since_epoch())
                             .count();
  const bool live = live_ != nullptr && live_->Wanted(now_ns);
  Use use;
  // The ChArUco detector's fewest corners: the session's scheduler's (a restored one keeps its
  // own), so that no view it could take is refused before it sees it.
  CharucoDetectorOptions charuco_options;
  {
    std::lock_guard lock(mu_);
    use = host_->FrameUseLocked();
    if (scheduler_ && charuco_) charuco_options.min_corners = scheduler_->min_corners();
  }
  if (use == Use::kNone) {
    prefilter_.Reset();
    if (!live) return "";
  }
  const cv::Mat gray = (IsBayer(frame.pixel_format) || frame.pixel_format == PixelFormat::kBgr8)
                           ? ToGray8(frame.image, frame.pixel_format)
                           : frame.image;
  // The live view's frame, offered when this function returns: after the service mutex is
  // released (the guard is destroyed after the locks below).
  struct LiveOffer {
    LiveView* view;
    const cv::Mat& image;
    int64_t now_ns;
    std::optional<LiveFrameInfo> info;
    ~LiveOffer() {
      if (view != nullptr && info && image.type() == CV_8UC1) view->Offer(image, *info, now_ns);
    }
  } offer{live ? live_ : nullptr, gray, now_ns, std::nullopt};
  if (use == Use::kNone) {
    offer.info.emplace();
    offer.info->frame_id = frame.frame_id;
    offer.info->state = "not capturing";
    return "";
  }
  const ImageSize size{gray.cols, gray.rows};
  const CaptureFrame cf{
      frame.frame_id, static_cast<double>(frame.host_timestamp_ns) * 1e-9,
      std::string(StateStore::kSessionImagesFolder) + "/" + ImageName(frame.frame_id)};
  // Detection runs without the lock: status requests are answered meanwhile.
  const bool moving = prefilter_.Changed(gray);
  // A frame unchanged since the reference (a frame whose detection the scheduler rejected
  // as a duplicate of a decided hold, or as boardless) gets the reference's detection: fed
  // again, it gets the same decision, so the detection (about 12 ms at 1624x1234, most of a
  // frame's cost) would only repeat itself. Only consecutive frames, within max_gap_s.
  if (moving ||
      (reference_ &&
       (use != Use::kCapture || reference_->session_serial != session_serial_seen_.load() ||
        cf.timestamp_s - reference_->last_timestamp_s > options_.max_gap_s ||
        !(cf.timestamp_s >= reference_->last_timestamp_s) ||
        prefilter_.LastDiffersFrom(reference_->reduced)))) {
    reference_.reset();
  }
  const bool reused = !moving && reference_.has_value();
  BoardDetection detection;
  // The session a located-only detection was judged in (NeedsRefinement).
  std::optional<uint64_t> located_in_session;
  if (reused) {
    detection = reference_->detection;
    reference_->last_timestamp_s = cf.timestamp_s;
  } else if (!moving && charuco_) {
    // Every corner DetectCharuco gives is fitted: no located-only stage to skip, and the
    // chessboard's refiner has nothing to do (NeedsRefinement is always true for ChArUco).
    detection = BoardDetectionFromCharuco(DetectCharuco(gray, *charuco_, charuco_options));
  } else if (!moving && use == Use::kCapture) {
    // The X-junction fit (about 60% of a detection) only where the scheduler can use it.
    LocatedBoard located = LocateBoard(gray, board_, DetectorOptions{});
    bool refine = true;
    if (located.detection.found) {
      std::lock_guard lock(mu_);
      if (scheduler_ && host_->FrameUseLocked() == Use::kCapture &&
          !scheduler_->NeedsRefinement(cf, located.detection.corners_px)) {
        refine = false;
        located_in_session = session_serial_;
      }
    }
    detection = refine ? RefineLocatedBoard(std::move(located), board_, DetectorOptions{})
                       : std::move(located.detection);
  } else if (!moving) {
    detection = DetectBoard(gray, board_, DetectorOptions{});
  }

  // What the live view shows of this frame: its state, the corners, the board's outline.
  auto describe = [&](const std::string& state) {
    if (!live) return;
    LiveFrameInfo& info = offer.info.emplace();
    info.frame_id = frame.frame_id;
    info.state = state;
    if (detection.found) {
      info.corners_px = detection.corners_px;
      info.outline_px = LiveOutline(board_, detection.corners_px, detection.corner_ids);
    }
  };
  std::unique_lock lock(mu_);
  use = host_->FrameUseLocked();  // the state may have changed while detecting
  if (reused &&
      (use != Use::kCapture || reference_->session_serial != session_serial_ || !scheduler_)) {
    // The capture ended or the session was reset meanwhile: the reference belongs to the
    // old one. This frame is dropped as frames are when the state changes while detecting.
    reference_.reset();
    describe(use == Use::kVerify ? "verifying" : "not capturing");
    return "";
  }
  if (located_in_session &&
      (use != Use::kCapture || *located_in_session != session_serial_ || !scheduler_ ||
       scheduler_->NeedsRefinement(cf, detection.corners_px))) {
    // The state changed since the scheduler said the fit was not needed (a reset, the end of
    // the capture, a flush): dropped, as frames are when the state changes while detecting.
    describe(use == Use::kVerify ? "verifying" : use == Use::kCapture ? "" : "not capturing");
    return "";
  }
  if (use == Use::kVerify) {
    host_->FeedVerificationLocked(cf, size, moving, detection);
    describe(moving ? "moving" : "verifying");
    return "";
  }
  if (use != Use::kCapture) {  // stopped while detecting
    describe("not capturing");
    return "";
  }
  if (!scheduler_) {
    if (charuco_) {
      scheduler_.emplace(*charuco_, size, options_);
    } else {
      scheduler_.emplace(board_, size, options_);
    }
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
    return "";
  }
  capture_error_.clear();  // a frame of the session's size: the mismatch is over
  const std::map<RejectReason, int> rejected_before = scheduler_->rejected();
  const size_t kept_before = scheduler_->kept().size();
  const FrameDecision d = moving ? scheduler_->FeedMoving(cf) : scheduler_->Feed(cf, detection);
  CountLocked(rejected_before, kept_before);
  if (located_in_session) ++fits_skipped_;
  if (reused) {
    ++detections_reused_;
  } else if (!moving && !d.kept && !d.pending &&
             (d.rejected == RejectReason::kDuplicate || d.rejected == RejectReason::kNoBoard)) {
    reference_ = Reference{prefilter_.LastReduced(), detection, session_serial_, cf.timestamp_s};
  } else {
    reference_.reset();
  }
  if (live) {
    describe(d.kept                              ? "kept"
             : moving                            ? "moving"
             : d.pending                         ? "holding still"
             : d.rejected != RejectReason::kNone ? RejectReasonName(d.rejected)
                                                 : "");
    const CaptureGuidance g = scheduler_->Guidance();
    for (const auto& r : g.missing_regions) {
      offer.info->missing.push_back({r.u0, r.v0, r.u1, r.v1, r.name});
    }
    if (g.next_pose.valid) {
      offer.info->has_next_pose = true;
      offer.info->next_u_px = g.next_pose.center_u_px;
      offer.info->next_v_px = g.next_pose.center_v_px;
      offer.info->next_size = g.next_pose.size;
      offer.info->next_tilt_x_deg = g.next_pose.tilt_x_deg;
      offer.info->next_tilt_y_deg = g.next_pose.tilt_y_deg;
      offer.info->next_text = g.next_pose.text;
    }
    offer.info->kept = g.num_kept;
    offer.info->target = g.min_views;
  }
  ++frames_since_kept_;
  // The images of frames the scheduler may still keep (at most MaxPendingFrames()), until it
  // settles them; the kept one is written by the write queue.
  std::optional<cv::Mat> kept_image = TakeSettledImagesLocked(d, &gray, cf.frame_id);
  // A copy: frames share the source's small buffer pool, which must not be held for long.
  if (d.pending) pending_images_[cf.frame_id] = gray.clone();
  // Per frame only the cheap figures; the full guidance when a view was kept.
  const int num_kept = NumKeptLocked();
  const double coverage = scheduler_->coverage();
  std::set<uint64_t> reported;
  for (const auto& [id, reason] : d.settled) {
    events_->Queue("view", RejectedViewEventData(id, reason, num_kept, coverage));
    reported.insert(id);
  }
  if (d.rejected != RejectReason::kNone && !reported.count(cf.frame_id)) {
    events_->Queue("view", RejectedViewEventData(cf.frame_id, d.rejected, num_kept, coverage));
  }
  if (d.kept) {
    const CaptureGuidance g = scheduler_->Guidance();
    frames_since_kept_ = 0;
    // The target is not a limit: more views are kept while they add something.
    spdlog::info("{} {} kept, {} wanted (frame {}): {}", g.num_kept,
                 g.num_kept == 1 ? "view" : "views", options_.min_views, d.kept->frame_id,
                 d.kept->reason);
    events_->Queue("view", KeptViewEventData(*d.kept, g));
    if (!kept_image) {  // not expected: the scheduler names only frames it was fed
      spdlog::error("kept view {} has no image to save", d.kept->frame_id);
    }
    WriteSessionLocked(d.kept->frame_id, std::move(kept_image));
  }
  host_->KeptViewsChangedLocked();
  changed_.notify_all();
  if (d.kept) {
    // A disk that cannot keep up holds up this thread (the camera's frames are then skipped
    // and counted), rather than queued images growing without bound.
    lock.unlock();
    writes_->WaitForRoom(kMaxQueuedWrites);
  }
  return "";
}

}  // namespace calibd
