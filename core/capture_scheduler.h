// The capture scheduler: picks sharp, still, diverse board views out of a live stream of
// frames, and says at any moment what the collected set still lacks.
//
// The caller detects the board in every frame it can process (core/board_detector.h) and feeds
// the detection with the frame's timestamp, one frame at a time, in time order. Per frame:
//  0. Optionally, before detection: a MotionPrefilter (below) sees that the image changed
//     since the previous frame; the caller then skips detection and calls FeedMoving()
//     (`moving`).
//  1. No board (kNoBoard) -> rejected `no_board`; board at the border (kTouchesBorder) ->
//     `border`; corner refinement failed or invalid input -> `detection_failed`. A chessboard
//     scheduler takes whole views only (every corner; a chessboard must stay whole in view);
//     a ChArUco scheduler (built from a CharucoBoardSpec) takes a view of any part of the
//     board, its corners named by BoardDetection::corner_ids (BoardDetectionFromCharuco), with
//     at least min_corners corners not all on one line of the board; anything else is
//     `detection_failed`.
//  2. Motion: the largest displacement of any corner since the previous detection, over the
//     corners both detections hold (by id), scaled to one frame interval at nominal_fps (so
//     dropped frames do not hide motion), px/frame. Above max_motion_px_per_frame -> `moving`,
//     and the still run restarts. A change in the set of corners seen ends the still run
//     too (the board or an occluder moved): the frame starts a new one; except when every
//     corner that came or went lies within kBorderFlickerSquares square sizes of the image border
//     (a still board pushed partly out of the image: its corners at the detector's border margin
//     come and go with the noise) and the corners seen in every frame of the run still make a view.
//     A run's window mean and its kept view hold the corners seen in every frame of it.
//  3. Stillness window: consecutive still detections (no gap longer than max_gap_s) of one
//     set of corners form a run. A frame is eligible once its successor is still too (still on both
//     sides). Once the run spans still_window_s and min_still_frames frames, its sharpest eligible
//     frame (largest BoardDetection::sharpness_per_px) is the candidate of that hold. Frames of the
//     run that lose to a sharper one are `duplicate` (or `blurred`, see 4); frames still pending
//     when the board moves off before the window is full are `moving` (not held still long enough);
//     frames after the hold's candidate was decided are `duplicate`.
//  4. Sharpness gate on the candidate: sharpness_per_px is the contrast-normalized edge slope,
//     independent of exposure and board size, so one threshold works for every pose:
//     below min_sharpness_per_px -> `blurred`. Within the window, frames below
//     window_sharpness_ratio x the window's sharpest are `blurred` as well (a shaking hand).
//  5. Novelty: the candidate is described by its position (board centre, normalized image
//     coordinates), apparent size (sqrt of the board's image area over the image area) and
//     signed tilt (two angles of the board normal: about the image's vertical axis, + = the
//     board's right side turned away from the camera, and about its horizontal axis, + = the
//     bottom turned away), estimated from the homography of board corners to pixels under a
//     nominal pinhole camera (for a partial view, of the corners seen: the whole board's
//     outline is where that homography puts it, so the same pose seen partly covered or
//     partly out of the image has the same descriptor, core/view_descriptor.h). It is a `duplicate`
//     if some kept view is within position_step, size_step and tilt_step_deg on every axis at once;
//     otherwise it is kept, with a reason listing what it adds. The kept corners are the window's
//     mean (average_window_corners), the image reference that of the sharpest frame.
//  6. At most one view is kept per hold: after a keep, the scheduler waits for the board to
//     move before it considers another candidate.
// The kept frame may be an earlier frame of the window than the one just fed: Feed() returns
// its frame_id. At most MaxPendingFrames() = 2 frames are pending at any time (the run's
// sharpest frame so far and its newest); the caller holds their images until
// FrameDecision::settled or ::kept names them, and may free every other image at once.
//
// Coverage: the image is divided into coverage_cols x coverage_rows cells; a cell is covered
// once a kept view has at least min_corners_per_cell corners in it (any of the board's
// corners: a ChArUco view pushed partly out of the image reaches its corners and edges). The outer
// ring of cells (image corners and edges) is reported separately: distortion is pinned down there.
// Readiness (IsReady()) holds when all of: num kept >= min_views, coverage >= min_coverage,
// border coverage >= min_border_coverage, every one of the four tilt directions (left_away,
// right_away, top_away, bottom_away: the side turned away from the camera) has a view tilted
// by at least min_tilt_deg, the kept apparent sizes span a ratio
// >= min_size_ratio, and, when max_focal_std_fraction or max_principal_std_px > 0, an
// intermediate calibration's uncertainty reported with SetCalibrationUncertainty() is within
// the limits (core computes no uncertainty itself; the caller reports it).
//
// Files: this header holds the scheduler (core/capture_scheduler.cpp); the pose descriptor is
// core/view_descriptor.h, the guidance core/capture_guidance.h (CaptureScheduler::Guidance()
// is in capture_guidance.cpp), the prefilter core/motion_prefilter.h, and the session document
// (SessionToJson, FromSessionJson) core/capture_session.cpp. Including this header includes
// them all.
//
// Core has no threads and writes no files: the scheduler is a value updated by Feed(). Frames
// the caller cannot process in time should be dropped before detection (keep the latest frame
// only); the timestamps account for the gap.
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/board.h"
#include "core/board_detector.h"
#include "core/calibration.h"
#include "core/calibration_data.h"
#include "core/camera_model.h"
#include "core/capture_guidance.h"
#include "core/charuco_board.h"
#include "core/charuco_detector.h"
#include "core/internal/enum_names.h"
#include "core/motion_prefilter.h"
#include "core/view_descriptor.h"

namespace calibd {

struct CaptureSchedulerOptions {
  // --- stillness ---
  // Largest corner displacement between consecutive frames for the board to count as still,
  // px per frame interval at nominal_fps, > 0. Corner noise is about 0.02-0.05 px; a board
  // moving at 0.5 px/frame smears 0.25 px over a half-frame exposure.
  double max_motion_px_per_frame = 0.5;
  // Nominal frame rate used to scale displacements to one frame interval, fps, > 0.
  double nominal_fps = 30.0;
  // Shortest still run before its sharpest frame is considered, s, >= 0, and at least this
  // many frames, >= 2.
  double still_window_s = 0.15;
  int min_still_frames = 4;
  // A larger gap between consecutive frames ends the still run, s, > 0.
  double max_gap_s = 0.5;
  // The kept view's corners are the mean over the window's still, sharp frames (the image
  // kept is the sharpest frame's): the corner noise drops by sqrt(frames averaged), about 2x
  // for a 0.15 s window at 30 fps. false = the sharpest frame's own corners.
  bool average_window_corners = true;

  // --- sharpness ---
  // Candidate rejected as `blurred` below this BoardDetection::sharpness_per_px, 1/px, >= 0.
  // About 0.45 for a well-focused edge with 0.8 px optical blur, 0.2 at 2 px blur.
  double min_sharpness_per_px = 0.25;
  // Frames of a still window below this fraction of the window's sharpest are `blurred`,
  // in [0, 1].
  double window_sharpness_ratio = 0.85;

  // --- novelty ---
  // A candidate is a duplicate of a kept view when it is within all of these of it: board
  // centre within position_step (fraction of the image width and height, > 0), apparent size
  // within a factor size_step (> 1), and both tilt angles within tilt_step_deg (> 0).
  double position_step = 0.12;
  double size_step = 1.25;
  double tilt_step_deg = 12.0;
  // Nominal focal length for the tilt estimate, px, >= 0. 0 = the image width (a 53 degree
  // horizontal field of view); the tilt is insensitive to moderate errors here.
  double nominal_focal_px = 0.0;

  // --- coverage and readiness ---
  // Coverage grid over the image, cells across and down, each in [2, 64].
  int coverage_cols = 8;
  int coverage_rows = 6;
  // Corners of one kept view a cell needs to count as covered, >= 1.
  int min_corners_per_cell = 1;
  // Readiness: kept views >= min_views (>= 1); fraction of cells covered >= min_coverage and
  // of outer-ring cells >= min_border_coverage (each in [0, 1]); each tilt direction reached
  // by min_tilt_deg (in [0, 80]); largest over smallest apparent size >= min_size_ratio (>= 1).
  int min_views = 10;
  double min_coverage = 0.8;
  double min_border_coverage = 0.7;
  double min_tilt_deg = 20.0;
  double min_size_ratio = 1.4;
  // Readiness by uncertainty (0 = not required, > 0 = required): the largest standard
  // deviation of fx, fy as a fraction of their value, and of cx, cy in px, from an
  // intermediate calibration (SetCalibrationUncertainty).
  double max_focal_std_fraction = 0.0;
  double max_principal_std_px = 0.0;
  // Tilts up to this are sought by the guidance, deg, in [min_tilt_deg, 80]; larger tilts
  // are not requested (corner detection degrades beyond ~50 deg).
  double target_tilt_deg = 40.0;

  // Every violated rule, one line each, naming field, value and rule
  // ("capture.min_still_frames = 1: must be >= 2"); empty when valid.
  std::vector<std::string> Validate() const;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(CaptureSchedulerOptions, max_motion_px_per_frame, nominal_fps,
                                   still_window_s, min_still_frames, max_gap_s,
                                   average_window_corners, min_sharpness_per_px,
                                   window_sharpness_ratio, position_step, size_step, tilt_step_deg,
                                   nominal_focal_px, coverage_cols, coverage_rows,
                                   min_corners_per_cell, min_views, min_coverage,
                                   min_border_coverage, min_tilt_deg, min_size_ratio,
                                   max_focal_std_fraction, max_principal_std_px, target_tilt_deg)

// Why a frame was rejected. kNone: not rejected (kept, or still pending in a still window).
enum class RejectReason {
  kNone,
  kMoving,           // the board moved (or was not held still for the window)
  kBlurred,          // below the sharpness gate
  kDuplicate,        // a pose already collected (or another frame of a hold already used)
  kNoBoard,          // no board found
  kBorder,           // the board touches the image border
  kDetectionFailed,  // corner refinement failed or the detection was invalid
};
inline constexpr internal::EnumName<RejectReason> kRejectReasonNames[] = {
    {RejectReason::kNone, "none"},
    {RejectReason::kMoving, "moving"},
    {RejectReason::kBlurred, "blurred"},
    {RejectReason::kDuplicate, "duplicate"},
    {RejectReason::kNoBoard, "no_board"},
    {RejectReason::kBorder, "border"},
    {RejectReason::kDetectionFailed, "detection_failed"}};
CALIBD_ENUM_JSON(RejectReason, kRejectReasonNames)
const char* RejectReasonName(RejectReason reason);

// A kept view, as saved in a session.
struct CapturedView {
  std::uint64_t frame_id = 0;
  double timestamp_s = 0.0;
  // How the caller refers to the stored image (a file name, a database key); the scheduler
  // only carries it. Empty when the caller gave none.
  std::string image;
  // The window mean when average_window_corners (see num_frames_averaged); in canonical order
  // when corner_ids is empty, otherwise corner corner_ids[k] is corners_px[k].
  std::vector<Eigen::Vector2d> corners_px;
  // The board corners seen, increasing (a ChArUco scheduler's views always carry them, whole
  // ones too); empty: every corner in canonical order (a chessboard view).
  std::vector<int> corner_ids;
  int num_frames_averaged = 1;
  // The frames whose corners were averaged, in time order (frame_id alone when not averaged).
  std::vector<std::uint64_t> averaged_frame_ids;
  double sharpness_per_px = 0.0;     // of the frame kept
  double motion_px_per_frame = 0.0;  // largest of the window's frame-to-frame motions
  ViewDescriptor descriptor;
  std::string reason;  // what it added, e.g. "first view" or "new cells 5 (top-left), tilt left"
};

// The per-frame answer of Feed().
struct FrameDecision {
  // This frame's fate so far: kNone while it waits in a still window (or when it was kept).
  RejectReason rejected = RejectReason::kNone;
  bool pending = false;              // in the current still window; may still be kept
  double motion_px_per_frame = 0.0;  // measured on this frame, 0 for the first of a run
  // Set when this call kept a view (this frame or an earlier one of the window).
  std::optional<CapturedView> kept;
  // Frames that were pending and are now rejected (this frame included when it was settled
  // in the same call): frame id and reason. With `kept`, lets a caller free their images.
  std::vector<std::pair<std::uint64_t, RejectReason>> settled;
};

// Input for one frame.
struct CaptureFrame {
  std::uint64_t frame_id = 0;  // the caller's id, returned in CapturedView
  double timestamp_s = 0.0;    // exposure time, s, increasing
  std::string image;           // the caller's reference for this frame's image (optional)
};

class CaptureScheduler {
 public:
  // Aborts on invalid options or board (programmer error: check Validate() first) or an empty
  // image size.
  CaptureScheduler(const BoardSpec& board, const ImageSize& image_size,
                   const CaptureSchedulerOptions& options = CaptureSchedulerOptions());
  // A scheduler for a ChArUco board: views of any part of it with at least `min_corners`
  // corners (>= 4; CharucoDetectorOptions::min_corners, 6 by default) not on one line of the
  // board. Its board() is charuco.ChessboardEquivalent(). Aborts as above, or on an invalid
  // board or min_corners.
  CaptureScheduler(const CharucoBoardSpec& charuco, const ImageSize& image_size,
                   const CaptureSchedulerOptions& options = CaptureSchedulerOptions(),
                   int min_corners = CharucoDetectorOptions().min_corners);

  const BoardSpec& board() const { return board_; }
  // The ChArUco board this scheduler was built for; empty for a chessboard.
  const std::optional<CharucoBoardSpec>& charuco() const { return charuco_; }
  // Fewest corners of a usable view: the board's for a chessboard.
  int min_corners() const { return min_corners_; }

  // Feeds one frame's detection. Timestamps must not decrease (a frame out of order is
  // rejected as kDetectionFailed and otherwise ignored). A found detection that is
  // located_only (LocateBoard's, for which NeedsRefinement said false) is judged by its corners'
  // motion alone: moving, or a `duplicate` that ends the hold's chances (it is never pending;
  // the hold counts as decided, as after a candidate). Motion is measured between detections
  // of one kind only (located-only or fitted: they differ by up to about 0.5 px on a
  // defocused board); the first frame after a change of kind counts as still.
  FrameDecision Feed(const CaptureFrame& frame, const BoardDetection& detection);

  // Whether `frame`, whose board LocateBoard found at these corners (canonical order,
  // cornerSubPix precision), needs the X-junction fit before Feed(), i.e. whether it can
  // become (or join the corner mean of) a kept view. Not when Feed() would reject it whatever
  // its fitted corners and sharpness:
  //  - it is out of order;
  //  - its hold was decided already (step 3: the frames after the candidate are duplicates);
  //  - it starts a hold (no frame of the run pending) at a pose within 0.8 x the novelty steps
  //    of a kept view (SamePose, margin 0.8: the located corners are within about 0.1 px of
  //    the fitted ones, so such a hold cannot come out novel).
  // A wrong corner count answers true (Feed rejects the frame), and so does a ChArUco
  // scheduler whatever the corners (DetectCharuco fits every corner it gives: there is no
  // located-only stage to save). The capture path asks this
  // between LocateBoard and RefineLocatedBoard: on a line that holds poses already collected,
  // most still frames need no fit.
  bool NeedsRefinement(const CaptureFrame& frame,
                       const std::vector<Eigen::Vector2d>& located_corners_px) const;
  static constexpr double kLocatedDuplicateMargin = 0.8;
  // A ChArUco corner within this many local square sizes (its distance to the nearest other
  // corner) of the image border may come and go between frames of a still board (the
  // detector leaves out corners within its border margin, and a marker cut by the border is
  // found in one frame and not the next, taking its corners' predictions with it): such a
  // change does not end a still run (step 2).
  static constexpr double kBorderFlickerSquares = 2.0;
  // The detection Feed() needs for `frame`, at the least cost: LocateBoard, then
  // RefineLocatedBoard only when NeedsRefinement. For a caller that holds no lock between the
  // two stages (the daemon asks under its lock in between instead).
  // A ChArUco scheduler runs DetectCharuco (CharucoDetectorOptions with this scheduler's
  // min_corners; `options` is the chessboard's and unused) and BoardDetectionFromCharuco.
  BoardDetection DetectFor(const CaptureFrame& frame, const cv::Mat& image,
                           const DetectorOptions& options = DetectorOptions()) const;
  // The same with the ChArUco detector's options (min_corners is this scheduler's); on a
  // chessboard scheduler the same as DetectFor(frame, image).
  BoardDetection DetectFor(const CaptureFrame& frame, const cv::Mat& image,
                           const CharucoDetectorOptions& options) const;

  // A frame that was not detected because the caller saw it move (MotionPrefilter): rejected
  // as `moving`, ends the still run.
  FrameDecision FeedMoving(const CaptureFrame& frame);

  // Ends the current still run as if the board moved (stop, end of a recording): its pending
  // frames are `moving` (a full window was evaluated when it filled: none is kept here).
  FrameDecision Flush();

  bool IsReady() const;
  CaptureGuidance Guidance() const;
  // Fraction of coverage cells covered by the kept views, [0, 1] (Guidance().coverage, without
  // building the rest of the guidance: cheap enough for every frame).
  double coverage() const;
  const std::vector<CapturedView>& kept() const { return kept_; }
  // The largest number of frames pending at once (images the caller must hold): 2.
  static constexpr int MaxPendingFrames() { return 2; }
  int frames_seen() const { return frames_seen_; }
  const std::map<RejectReason, int>& rejected() const { return rejected_; }

  // Readiness by uncertainty: standard deviations from an intermediate calibration (fx, fy
  // as fractions of their value; cx, cy in px).
  void SetCalibrationUncertainty(double focal_std_fraction, double principal_std_px);
  // The same from an intermediate calibration of the kept views (Calibrate() with
  // IntermediateCalibrationOptions()): the larger of std(fx) / fx and std(fy) / fy, and of
  // std(cx) and std(cy). Returns false, and changes nothing, when the result is not usable or
  // carries no uncertainty (its error says why).
  bool SetCalibrationUncertainty(const CalibrationResult& result);
  // Whether readiness asks for an intermediate calibration's uncertainty
  // (max_focal_std_fraction or max_principal_std_px > 0), and what was last reported
  // (negative: nothing yet).
  bool NeedsCalibrationUncertainty() const {
    return options_.max_focal_std_fraction > 0 || options_.max_principal_std_px > 0;
  }
  double focal_std_fraction() const { return focal_std_fraction_; }
  double principal_std_px() const { return principal_std_px_; }
  // Options for that intermediate calibration: LM with the uncertainty and the fixing of
  // undetermined parameters, without outlier rejection or held-out validation (the kept views
  // passed the scheduler's gates; the final calibration does the rest).
  static CalibrationOptions IntermediateCalibrationOptions();

  // The kept views as calibration input (names = CapturedView::image, or "frame<id>"), each
  // with its corner_ids when it has them, and the ChArUco definition (CalibrationData::charuco)
  // for a ChArUco scheduler.
  CalibrationData ToCalibrationData() const;

  // The descriptor of a set of corners in this scheduler's image: every corner in canonical
  // order when `corner_ids` is empty, otherwise corner corner_ids[k] at corners_px[k].
  ViewDescriptor Describe(const std::vector<Eigen::Vector2d>& corners_px,
                          const std::vector<int>& corner_ids = {}) const;
  // The novelty rule: a and b are the same pose when they are within margin x position_step,
  // a factor size_step^margin in size and margin x tilt_step_deg on both tilts, all at once
  // (margin 1: the scheduler's own duplicate test).
  static bool SamePose(const ViewDescriptor& a, const ViewDescriptor& b,
                       const CaptureSchedulerOptions& options, double margin = 1.0);

  // Session document ("schema": "calibd.capture_session/1"): board, image_size, options,
  // views (CapturedView fields; corners as [[u, v], ...]; corner_ids only when the view has
  // them), frames_seen, rejected counts; for a ChArUco scheduler also "charuco" (the
  // CharucoBoardSpec, whose chessboard equivalent is "board") and "min_corners".
  nlohmann::json SessionToJson() const;
  // Restores a session saved by SessionToJson (kept views, coverage and counts); the still
  // window starts empty. Returns nullopt and sets *error (naming the field, e.g. "capture
  // session: views[3].corners_px[7][0]: expected a number, got \"x\"") on a malformed
  // document: bad schema, board (sides in [3, kMaxBoardSideCorners]), image size (sides in
  // [1, 100000]), options (every key, of its type, valid), views (every field of its type;
  // corners inside the image; corner_ids, when present, one per corner, in the board's range,
  // increasing, and only in a ChArUco session, whose views need at least min_corners of them
  // not on one line; a chessboard view holds every corner), the ChArUco definition (valid,
  // matching the board; views with corner_ids need it) or counts. Never throws, whatever the
  // JSON holds.
  static std::optional<CaptureScheduler> FromSessionJson(const nlohmann::json& j,
                                                         std::string* error);

 private:
  struct Pending {
    CaptureFrame frame;
    std::vector<Eigen::Vector2d> corners_px;
    std::vector<int> corner_ids;  // increasing; empty = every corner in canonical order
    double sharpness_per_px = 0.0;
    double motion_px_per_frame = 0.0;
  };
  void Count(RejectReason reason);
  void Settle(const Pending& p, RejectReason reason, FrameDecision* d);
  void EndRun(FrameDecision* d);
  void Evaluate(FrameDecision* d);
  void AddKept(const CapturedView& view);
  std::vector<int> CellsOf(const std::vector<Eigen::Vector2d>& corners_px) const;
  // The corners of a found detection as this scheduler takes them (sorted by id; ids cleared
  // for a chessboard's whole view), or false when it cannot use them (step 1).
  bool UsableCorners(const BoardDetection& det, std::vector<Eigen::Vector2d>* corners_px,
                     std::vector<int>* corner_ids) const;

  BoardSpec board_;
  std::optional<CharucoBoardSpec> charuco_;
  int min_corners_ = 0;
  ImageSize image_size_;
  CaptureSchedulerOptions options_;
  std::vector<CapturedView> kept_;
  std::vector<int> cell_hits_;  // per cell (row-major): kept views covering it
  std::map<RejectReason, int> rejected_;
  int frames_seen_ = 0;
  double focal_std_fraction_ = -1.0, principal_std_px_ = -1.0;

  // The current still run: its sharpest frame confirmed still on both sides (best_), its
  // newest frame (still towards its predecessor, successor unknown), its length and start.
  std::optional<Pending> best_;
  std::optional<Pending> newest_;
  int run_frames_ = 0;
  double run_start_s_ = 0.0;
  bool run_used_ = false;        // this hold's candidate was evaluated (kept or not)
  double run_max_motion_ = 0.0;  // largest frame-to-frame motion inside the run
  // Sum of the corners of the run's sharp frames, by corner id.
  std::vector<Eigen::Vector2d> run_sum_;
  // The corners every frame of the run holds, increasing (empty: every corner, a chessboard).
  std::vector<int> run_corner_ids_;
  // Whether `p`, whose corners differ from the previous detection's, continues the run: every
  // corner that came or went lies near the image border (kBorderFlickerSquares), and the run's
  // corners in `p` still make a view (ChArUco only).
  bool BorderFlickerOnly(const Pending& p) const;
  int run_sum_frames_ = 0;
  std::vector<std::uint64_t> run_sum_ids_;  // their frame ids
  void AddToSum(const Pending& p);
  // The previous detection (for motion) and the previous frame's time.
  std::optional<std::vector<Eigen::Vector2d>> last_corners_;
  std::vector<int> last_corner_ids_;        // theirs
  bool last_corners_located_only_ = false;  // they came from a located-only detection
  double last_timestamp_s_ = 0.0;
  bool have_last_timestamp_ = false;
};

}  // namespace calibd
