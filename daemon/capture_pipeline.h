// The capture pipeline: what happens to each frame, without threads of its own. Called by the
// acquisition thread (daemon/acquisition.h, through the service) with every frame:
//
//   CheckFrameImage -> (not wanted: prefilter reset, done) -> gray -> motion prefilter
//     -> detection (still frames only). A chessboard: DetectBoard (capturing: LocateBoard, then
//     the X-junction fit only when CaptureScheduler::NeedsRefinement says the frame can be
//     kept). A ChArUco board: DetectCharuco and BoardDetectionFromCharuco, whose corners are
//     always fitted (there is no located-only stage, and the chessboard's refiner never runs
//     on them), with their ids: views of any part of the board -> verification
//     (VerificationRunner, through the
//     Host) or the CaptureScheduler -> pending images -> `view` events -> a kept view's write,
//     posted to the WriteQueue (daemon/write_queue.h): its PNG, StateStore::SaveSessionImage,
//     then the session (StateStore::SaveSession), on the queue's thread.
//
// It owns the capture session: the scheduler (created at the first frame, which gives its
// image size, or restored from the state directory: a chessboard's, or a ChArUco board's,
// CaptureScheduler(const CharucoBoardSpec&, ...)), the images of frames the scheduler may
// still keep, the session-size check and the session-save retry.
//
// Locking: all its state is guarded by the SERVICE mutex `mu` given at construction (see
// daemon/calibration_service.h); a method whose name ends in Locked is called with it held,
// and so are the Host's methods. Process() takes it itself, in short sections: the gray
// conversion, the prefilter and DetectBoard run without it, so a `status` request is answered
// meanwhile. Process() is called by one thread at a time (the acquisition thread); the
// prefilter is that thread's alone.
// Writes: the session is snapshotted under the service mutex (with a kept view's image) and
// posted to the write queue, whose one thread encodes the PNG (30-100 ms) and writes and
// fsyncs the files without the service mutex, in the order of the snapshots. session_io_mu_
// is held while the session's files are written or cleared. It is taken with the service
// mutex held (never the other way round): a write checks under the service mutex that no
// `reset` came since its snapshot, takes io, and only then releases the service mutex, so no
// file is written after a `reset` cleared them. A frame that keeps a view waits (without
// locks) while kMaxQueuedWrites writes are pending.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "core/board_detector.h"
#include "core/capture_scheduler.h"
#include "daemon/live_view.h"
#include "daemon/service_events.h"
#include "daemon/service_status.h"
#include "drivers/frame_source.h"

namespace calibd {

class StateStore;
class WriteQueue;

class CapturePipeline {
 public:
  // What a frame is for.
  enum class Use { kNone, kCapture, kVerify };

  // The service's side, called with the service mutex held.
  class Host {
   public:
    virtual ~Host() = default;
    // What frames are for now (capturing: kCapture; verifying, or a periodic verification
    // due: kVerify). Asked before detection and again after it (the state may have changed
    // while detecting).
    virtual Use FrameUseLocked() = 0;
    // A frame for the verification (VerificationRunner::FeedLocked).
    virtual void FeedVerificationLocked(const CaptureFrame& frame, const ImageSize& size,
                                        bool moving, const BoardDetection& detection) = 0;
    // The kept views changed (a view was kept): an intermediate calibration may be due.
    virtual void KeptViewsChangedLocked() = 0;
  };

  // `writes` runs the session's writes; it outlives the pipeline. The target: `board`, and
  // when `charuco` is set the ChArUco board (whose ChessboardEquivalent() `board` must be, as
  // Config holds them).
  CapturePipeline(const BoardSpec& board, const std::optional<CharucoBoardSpec>& charuco,
                  const CaptureSchedulerOptions& options, std::mutex& mu,
                  std::condition_variable& changed, StateStore* store, WriteQueue* writes,
                  EventQueue* events, Host* host);
  // Waits for the writes still queued (without the service mutex).
  ~CapturePipeline();
  CapturePipeline(const CapturePipeline&) = delete;
  CapturePipeline& operator=(const CapturePipeline&) = delete;

  // Writes queued or running when a frame that keeps a view returns: up to this many kept
  // images (2 MB each at 1624x1234) wait for the disk.
  static constexpr size_t kMaxQueuedWrites = 8;

  // The acquisition thread: one frame. Returns "" or why the frame was refused before
  // detection (CheckFrameImage: empty, too large, a type its pixel format contradicts).
  std::string Process(const Frame& frame);
  // The operator page's live view, offered a frame when it wants one (before Process() runs).
  void SetLiveView(LiveView* live) { live_ = live; }

  // "" when a stored session's scheduler is of this pipeline's target, else why not (naming
  // both boards): a session of another board must not be resumed (its corners and ids are of
  // that board). Two ChArUco boards are the same when squares, sizes and dictionary are:
  // their layouts then describe the same board (the legacy one is valid only where it is the
  // OpenCV 4.6 one).
  std::string SessionTargetMismatch(const CaptureScheduler& session) const;

  // --- With the service mutex held. ---
  // A session restored from the state directory (before the first frame), of this
  // pipeline's target (SessionTargetMismatch).
  void RestoreLocked(CaptureScheduler scheduler);
  // start_capture: the frames-since-kept count and the size error start afresh.
  void StartCaptureLocked();
  // stop_capture, calibrate, the end of a recording: settles the still window
  // (CaptureScheduler::Flush) and frees its frames' images.
  void FlushLocked();
  // The source is open: a replay's length in frames (0 for a live camera).
  void SetRecordingFramesLocked(int64_t frames) { recording_frames_ = frames; }
  // A replay without looping has ended; `capturing`: flush the still window.
  void RecordingEndedLocked(bool capturing);
  // Posts a write of the session; a failure is shown in the snapshot (session_save_error)
  // once it has run.
  void SaveSessionLocked();
  // Once a second: the retry of a failed session save.
  void RetrySessionSaveLocked();
  // reset: removes the session's files from the store (waiting for a write in progress),
  // then drops the session and invalidates views being encoded and intermediate calibrations
  // running. False with *error when the files cannot be removed (nothing is dropped then).
  bool ResetLocked(std::string* error);

  int NumKeptLocked() const;
  // The kept views as calibration input (NumKeptLocked() > 0).
  CalibrationData CalibrationDataLocked() const;
  // The scheduler is ready, or (a replay) the recording cannot show more: what --once waits
  // for. Needs at least `min_views` kept views in the second case.
  bool CaptureCompleteLocked(int min_views) const;
  CaptureSnapshot SnapshotLocked() const;
  // Totals since the daemon started (status.counters): the views every session's scheduler
  // kept and the frames it rejected, by reason, counted from what each of its calls changed
  // (so they agree with capture.kept and capture.rejected; a restored session's earlier ones
  // are not counted again, and `reset` does not lower them).
  uint64_t ViewsKeptTotalLocked() const { return views_kept_total_; }
  const std::map<std::string, uint64_t>& ViewsRejectedTotalLocked() const {
    return views_rejected_total_;
  }
  // status.camera.latency: Process()'s time over the latest kLatencyWindow frames; none
  // before the first frame.
  std::optional<protocol::FrameLatency> LatencyLocked() const;
  static constexpr size_t kLatencyWindow = 300;

  // Readiness by uncertainty: true (with the data, the session serial and the number of
  // views) when an intermediate calibration should start now: the scheduler needs one, at
  // least `min_views` are kept, and they changed since the last one. Marks it running.
  bool TakeAssessmentLocked(int min_views, CalibrationData* data, uint64_t* serial, int* views);
  // Its result (on the assess worker, with the mutex held); ignored after a reset or when it
  // was `cancelled` (shutdown).
  void ApplyAssessmentLocked(const CalibrationResult& result, uint64_t serial, int views,
                             bool cancelled);

 private:
  const BoardSpec board_;
  const std::optional<CharucoBoardSpec> charuco_;
  const CaptureSchedulerOptions options_;
  std::mutex& mu_;
  std::condition_variable& changed_;
  StateStore* const store_;
  WriteQueue* const writes_;
  EventQueue* const events_;
  Host* const host_;
  LiveView* live_ = nullptr;

  // With the service mutex held: adds what one scheduler call changed since `rejected_before`
  // and `kept_before` (the scheduler's counts before it) to the daemon's totals.
  void CountLocked(const std::map<RejectReason, int>& rejected_before, size_t kept_before);
  // Takes the service mutex: one frame's processing time.
  void RecordLatency(std::chrono::steady_clock::duration took);

  // With the service mutex held: the outcome of the session write of snapshot `seq` (an
  // older one than already recorded is ignored).
  void RecordSaveLocked(uint64_t seq, const std::string& error);
  // With the service mutex held: drops the images of the frames `d` settled and returns the
  // kept one's (pending, or a copy of `current` when it is that frame, `current_id`, the
  // frame just fed; none when neither is it).
  std::optional<cv::Mat> TakeSettledImagesLocked(const FrameDecision& d, const cv::Mat* current,
                                                 uint64_t current_id);
  // With the service mutex held: posts the write of a snapshot of the session, after the
  // image of the view kept at `kept_frame_id` when there is one.
  void WriteSessionLocked(uint64_t kept_frame_id, std::optional<cv::Mat> image);

  MotionPrefilter prefilter_;  // the acquisition thread only
  // The frame whose detection later unchanged frames reuse (see Process), the acquisition
  // thread only; session_serial is the session it was fed to.
  struct Reference {
    cv::Mat reduced;  // the prefilter's reduced image of it
    BoardDetection detection;
    uint64_t session_serial = 0;
    double last_timestamp_s = 0.0;  // of the latest frame that reused it
  };
  std::optional<Reference> reference_;
  // session_serial_, for the acquisition thread to see a `reset` before it reuses a
  // detection (the check under the mutex catches one that comes while it detects).
  std::atomic<uint64_t> session_serial_seen_{0};

  // Guarded by the service mutex.
  std::optional<CaptureScheduler> scheduler_;
  ImageSize session_size_;            // the scheduler's image size, once it exists
  std::string capture_error_;         // frames of another size than the session's
  std::string logged_capture_error_;  // the last one logged (each is logged once)
  uint64_t frames_wrong_size_ = 0;
  uint64_t detections_reused_ = 0;
  uint64_t fits_skipped_ = 0;       // detections the scheduler judged without the X-junction fit
  std::string session_save_error_;  // why the last session save failed; "" after a success
  int64_t recording_frames_ = 0;    // a replay's length in frames, 0 for a live camera
  bool source_ended_ = false;
  int64_t frames_since_kept_ = 0;  // frames fed since the last kept view
  uint64_t session_serial_ = 0;    // bumped when the session is discarded (`reset`)
  uint64_t save_seq_ = 0;          // session snapshots taken for a write
  uint64_t save_recorded_ = 0;     // the newest whose outcome is in session_save_error_
  std::mutex session_io_mu_;       // see "Locking" above
  std::map<uint64_t, cv::Mat> pending_images_;  // frames the scheduler may still keep
  bool assessing_ = false;                      // an intermediate calibration is running
  int assessed_views_ = 0;                      // kept views the last one saw (0: none yet)
  uint64_t views_kept_total_ = 0;               // see ViewsKeptTotalLocked
  std::map<std::string, uint64_t> views_rejected_total_;
  std::vector<double> latency_ms_;  // a ring of the latest kLatencyWindow processing times
  size_t latency_next_ = 0;         // where the next one goes once the ring is full
  uint64_t frames_processed_ = 0;
  double processing_total_ms_ = 0.0;
};

}  // namespace calibd
