#include "core/capture_scheduler.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iterator>
#include <limits>

#include "core/internal/option_checks.h"

namespace calibd {
namespace {

using internal::FormatG;

[[noreturn]] void Die(const std::string& what) {
  std::fprintf(stderr, "%s:%d: CaptureScheduler: %s\n", __FILE__, __LINE__, what.c_str());
  std::abort();
}

}  // namespace

const char* RejectReasonName(RejectReason reason) {
  return internal::NameOf(kRejectReasonNames, reason, "none");
}

std::vector<std::string> CaptureSchedulerOptions::Validate() const {
  internal::OptionChecks c("capture.");
  auto finite = [](double v) { return std::isfinite(v); };
  c.Require(max_motion_px_per_frame > 0 && finite(max_motion_px_per_frame),
            "max_motion_px_per_frame", max_motion_px_per_frame, "must be > 0");
  c.Require(nominal_fps > 0 && finite(nominal_fps), "nominal_fps", nominal_fps, "must be > 0");
  c.Require(still_window_s >= 0 && finite(still_window_s), "still_window_s", still_window_s,
            "must be >= 0");
  c.Require(min_still_frames >= 2, "min_still_frames", min_still_frames, "must be >= 2");
  c.Require(max_gap_s > 0 && finite(max_gap_s), "max_gap_s", max_gap_s, "must be > 0");
  c.Require(min_sharpness_per_px >= 0 && finite(min_sharpness_per_px), "min_sharpness_per_px",
            min_sharpness_per_px, "must be >= 0");
  c.Require(window_sharpness_ratio >= 0 && window_sharpness_ratio <= 1, "window_sharpness_ratio",
            window_sharpness_ratio, "must be in [0, 1]");
  c.Require(position_step > 0 && finite(position_step), "position_step", position_step,
            "must be > 0");
  c.Require(size_step > 1 && finite(size_step), "size_step", size_step, "must be > 1");
  c.Require(tilt_step_deg > 0 && finite(tilt_step_deg), "tilt_step_deg", tilt_step_deg,
            "must be > 0");
  c.Require(nominal_focal_px >= 0 && finite(nominal_focal_px), "nominal_focal_px", nominal_focal_px,
            "must be >= 0");
  c.Require(coverage_cols >= 2 && coverage_cols <= 64, "coverage_cols", coverage_cols,
            "must be in [2, 64]");
  c.Require(coverage_rows >= 2 && coverage_rows <= 64, "coverage_rows", coverage_rows,
            "must be in [2, 64]");
  c.Require(min_corners_per_cell >= 1, "min_corners_per_cell", min_corners_per_cell,
            "must be >= 1");
  c.Require(min_views >= 1, "min_views", min_views, "must be >= 1");
  c.Require(min_coverage >= 0 && min_coverage <= 1, "min_coverage", min_coverage,
            "must be in [0, 1]");
  c.Require(min_border_coverage >= 0 && min_border_coverage <= 1, "min_border_coverage",
            min_border_coverage, "must be in [0, 1]");
  c.Require(min_tilt_deg >= 0 && min_tilt_deg <= 80, "min_tilt_deg", min_tilt_deg,
            "must be in [0, 80]");
  c.Require(min_size_ratio >= 1 && finite(min_size_ratio), "min_size_ratio", min_size_ratio,
            "must be >= 1");
  c.Require(max_focal_std_fraction >= 0 && finite(max_focal_std_fraction), "max_focal_std_fraction",
            max_focal_std_fraction, "must be >= 0");
  c.Require(max_principal_std_px >= 0 && finite(max_principal_std_px), "max_principal_std_px",
            max_principal_std_px, "must be >= 0");
  c.Require(target_tilt_deg >= min_tilt_deg && target_tilt_deg <= 80, "target_tilt_deg",
            target_tilt_deg,
            "must be in [capture.min_tilt_deg = " + FormatG(min_tilt_deg) + ", 80]");
  return c.Take();
}

CaptureScheduler::CaptureScheduler(const CharucoBoardSpec& charuco, const ImageSize& image_size,
                                   const CaptureSchedulerOptions& options, int min_corners)
    : CaptureScheduler(charuco.ChessboardEquivalent(), image_size, options) {
  const auto errors = charuco.Validate();
  if (!errors.empty()) Die("invalid ChArUco board: " + errors.front());
  if (min_corners < 4 || min_corners > board_.NumCorners()) {
    Die("min_corners = " + std::to_string(min_corners) + ": must be in [4, " +
        std::to_string(board_.NumCorners()) + "]");
  }
  charuco_ = charuco;
  min_corners_ = min_corners;
}

CaptureScheduler::CaptureScheduler(const BoardSpec& board, const ImageSize& image_size,
                                   const CaptureSchedulerOptions& options)
    : board_(board), min_corners_(board.NumCorners()), image_size_(image_size), options_(options) {
  const auto errors = options.Validate();
  if (!errors.empty()) Die("invalid options: " + errors.front());
  const auto board_errors = board.Validate();
  if (!board_errors.empty()) Die("invalid board: " + board_errors.front());
  if (image_size.width <= 0 || image_size.height <= 0) Die("empty image size");
  cell_hits_.assign(options.coverage_cols * options.coverage_rows, 0);
  for (const auto& [r, name] : kRejectReasonNames) {
    if (r != RejectReason::kNone) rejected_[r] = 0;
  }
}

ViewDescriptor CaptureScheduler::Describe(const std::vector<Eigen::Vector2d>& corners,
                                          const std::vector<int>& ids) const {
  return DescribeView(board_, image_size_, options_.nominal_focal_px, corners, ids);
}

bool CaptureScheduler::UsableCorners(const BoardDetection& det,
                                     std::vector<Eigen::Vector2d>* corners,
                                     std::vector<int>* ids) const {
  corners->clear();
  ids->clear();
  if (!det.found) return false;
  const int n = static_cast<int>(det.corners_px.size());
  if (det.corner_ids.empty()) {  // every corner in canonical order
    if (n != board_.NumCorners()) return false;
    *corners = det.corners_px;
    if (charuco_) {
      ids->resize(n);
      for (int k = 0; k < n; ++k) (*ids)[k] = k;
    }
    return true;
  }
  if (static_cast<int>(det.corner_ids.size()) != n) return false;
  std::vector<int> order(n);
  for (int k = 0; k < n; ++k) order[k] = k;
  std::sort(order.begin(), order.end(),
            [&](int a, int b) { return det.corner_ids[a] < det.corner_ids[b]; });
  for (int k = 0; k < n; ++k) {
    const int id = det.corner_ids[order[k]];
    if (id < 0 || id >= board_.NumCorners() || (k > 0 && id == ids->back())) return false;
    ids->push_back(id);
    corners->push_back(det.corners_px[order[k]]);
  }
  if (!charuco_) {  // a chessboard view holds every corner: its ids are 0 .. n - 1
    if (n != board_.NumCorners()) return false;
    ids->clear();
    return true;
  }
  if (n < min_corners_) return false;
  // Not on one line of the board (no pose, no homography for the descriptor).
  const CalibrationView view = CalibrationData::PartialView(board_, "", *ids, *corners);
  return view.DegenerateReason().empty();
}

std::vector<int> CaptureScheduler::CellsOf(const std::vector<Eigen::Vector2d>& corners) const {
  std::vector<int> per_cell(cell_hits_.size(), 0);
  const int cols = options_.coverage_cols, rows = options_.coverage_rows;
  for (const auto& c : corners) {
    const int col = std::clamp(
        static_cast<int>(std::floor((c.x() + 0.5) / image_size_.width * cols)), 0, cols - 1);
    const int row = std::clamp(
        static_cast<int>(std::floor((c.y() + 0.5) / image_size_.height * rows)), 0, rows - 1);
    ++per_cell[row * cols + col];
  }
  std::vector<int> cells;
  for (size_t i = 0; i < per_cell.size(); ++i) {
    if (per_cell[i] >= options_.min_corners_per_cell) cells.push_back(static_cast<int>(i));
  }
  return cells;
}

void CaptureScheduler::Count(RejectReason reason) { ++rejected_[reason]; }

void CaptureScheduler::Settle(const Pending& p, RejectReason reason, FrameDecision* d) {
  Count(reason);
  d->settled.emplace_back(p.frame.frame_id, reason);
}

void CaptureScheduler::AddToSum(const Pending& p) {
  // By corner id (every frame of the run holds the run's corners, run_corner_ids_).
  if (run_sum_.empty()) run_sum_.assign(board_.NumCorners(), Eigen::Vector2d::Zero());
  for (size_t i = 0; i < p.corners_px.size(); ++i) {
    run_sum_[p.corner_ids.empty() ? i : p.corner_ids[i]] += p.corners_px[i];
  }
  ++run_sum_frames_;
  run_sum_ids_.push_back(p.frame.frame_id);
}

void CaptureScheduler::EndRun(FrameDecision* d) {
  // Whatever is still pending was not held still for the whole window.
  if (best_) Settle(*best_, RejectReason::kMoving, d);
  if (newest_) Settle(*newest_, RejectReason::kMoving, d);
  best_.reset();
  newest_.reset();
  run_frames_ = 0;
  run_used_ = false;
  run_max_motion_ = 0.0;
  run_sum_.clear();
  run_sum_frames_ = 0;
  run_sum_ids_.clear();
  run_corner_ids_.clear();
}

FrameDecision CaptureScheduler::Feed(const CaptureFrame& frame, const BoardDetection& det) {
  FrameDecision d;
  ++frames_seen_;
  if (have_last_timestamp_ && !(frame.timestamp_s >= last_timestamp_s_)) {
    d.rejected = RejectReason::kDetectionFailed;
    Count(d.rejected);
    return d;
  }
  const double dt = have_last_timestamp_ ? frame.timestamp_s - last_timestamp_s_ : 0.0;
  if (have_last_timestamp_ && dt > options_.max_gap_s) {
    EndRun(&d);
    last_corners_.reset();
  }
  have_last_timestamp_ = true;
  last_timestamp_s_ = frame.timestamp_s;

  Pending p;
  const bool usable = UsableCorners(det, &p.corners_px, &p.corner_ids);
  if (!usable) {
    EndRun(&d);
    last_corners_.reset();
    switch (det.failure) {
      case DetectionFailure::kNoBoard:
        d.rejected = RejectReason::kNoBoard;
        break;
      case DetectionFailure::kTouchesBorder:
        d.rejected = RejectReason::kBorder;
        break;
      default:
        d.rejected = RejectReason::kDetectionFailed;
        break;
    }
    Count(d.rejected);
    return d;
  }

  p.frame = frame;
  p.sharpness_per_px = det.sharpness_per_px;
  bool still = true;
  const bool same_corners = last_corners_ && last_corner_ids_ == p.corner_ids;
  // The motion between a located-only detection and a fitted one is not measured: the two
  // estimators differ by up to about 0.5 px on a defocused board. The next frame's is.
  if (last_corners_ && last_corners_located_only_ == det.located_only) {
    double disp = 0.0;
    if (same_corners) {
      for (size_t i = 0; i < p.corners_px.size(); ++i) {
        disp = std::max(disp, (p.corners_px[i] - (*last_corners_)[i]).norm());
      }
    } else {  // over the corners both hold (both id lists increase)
      size_t a = 0, b = 0;
      while (a < p.corner_ids.size() && b < last_corner_ids_.size()) {
        if (p.corner_ids[a] < last_corner_ids_[b]) {
          ++a;
        } else if (p.corner_ids[a] > last_corner_ids_[b]) {
          ++b;
        } else {
          disp = std::max(disp, (p.corners_px[a++] - (*last_corners_)[b++]).norm());
        }
      }
    }
    // Scale to one nominal frame interval, so that dropped frames do not hide motion.
    const double interval = 1.0 / options_.nominal_fps;
    p.motion_px_per_frame = dt > 0 ? disp * interval / dt : disp;
    still = p.motion_px_per_frame <= options_.max_motion_px_per_frame;
  }
  d.motion_px_per_frame = p.motion_px_per_frame;
  const bool had_last = last_corners_.has_value();
  const bool flicker = had_last && !same_corners && run_frames_ > 0 && BorderFlickerOnly(p);
  last_corners_ = p.corners_px;
  last_corner_ids_ = p.corner_ids;
  last_corners_located_only_ = det.located_only;
  // Another set of corners in view: the board or an occluder moved. The run ends (its pending
  // frames were not held for the window) and this frame, if still, starts the next. Unless
  // the only corners that came or went lie near the image border (kBorderFlickerSquares) and the
  // run's corners seen in every frame so far still make a view: a still board pushed out of
  // the image has corners at the detector's border margin that come and go with the noise.
  if (had_last && !same_corners && !flicker) EndRun(&d);

  if (!still) {
    EndRun(&d);
    d.rejected = RejectReason::kMoving;
    Count(d.rejected);
    return d;
  }
  if (run_used_) {  // this hold was decided already
    d.rejected = RejectReason::kDuplicate;
    Count(d.rejected);
    return d;
  }
  if (det.located_only) {
    // Located only: a hold at a pose already collected (NeedsRefinement). Frames of the run
    // still pending (a caller that did not ask) end with it, as when the board moves.
    EndRun(&d);
    run_used_ = true;
    d.rejected = RejectReason::kDuplicate;
    Count(d.rejected);
    return d;
  }
  if (run_frames_ == 0) {
    run_corner_ids_ = p.corner_ids;
  } else if (run_corner_ids_ != p.corner_ids) {
    std::vector<int> common;
    std::set_intersection(run_corner_ids_.begin(), run_corner_ids_.end(), p.corner_ids.begin(),
                          p.corner_ids.end(), std::back_inserter(common));
    run_corner_ids_ = std::move(common);
  }
  if (run_frames_ == 0) {
    run_start_s_ = frame.timestamp_s;
    run_max_motion_ = 0.0;
  } else {
    run_max_motion_ = std::max(run_max_motion_, p.motion_px_per_frame);
  }
  ++run_frames_;
  // The previous newest frame is now still on both sides: it competes for the hold.
  if (newest_) {
    if (!best_) {
      best_ = std::move(newest_);
    } else {
      const bool newer_wins = newest_->sharpness_per_px > best_->sharpness_per_px;
      Pending& winner = newer_wins ? *newest_ : *best_;
      Pending& loser = newer_wins ? *best_ : *newest_;
      const RejectReason why =
          loser.sharpness_per_px < options_.window_sharpness_ratio * winner.sharpness_per_px
              ? RejectReason::kBlurred
              : RejectReason::kDuplicate;
      Settle(loser, why, &d);
      if (why == RejectReason::kDuplicate) AddToSum(loser);
      if (newer_wins) best_ = std::move(newest_);
    }
    newest_.reset();
  }
  newest_ = std::move(p);
  d.pending = true;
  if (best_ && run_frames_ >= options_.min_still_frames &&
      frame.timestamp_s - run_start_s_ >= options_.still_window_s - 1e-9) {
    Evaluate(&d);
  }
  return d;
}

bool CaptureScheduler::BorderFlickerOnly(const Pending& p) const {
  if (!charuco_ || !last_corners_) return false;
  const double w = image_size_.width, h = image_size_.height;
  // Within kBorderFlickerSquares local square sizes (the distance to the nearest other corner
  // of its detection) of the image border.
  auto near_border = [&](const std::vector<Eigen::Vector2d>& all, size_t k) {
    const Eigen::Vector2d& c = all[k];
    double spacing = std::numeric_limits<double>::infinity();
    for (size_t i = 0; i < all.size(); ++i) {
      if (i != k) spacing = std::min(spacing, (all[i] - c).norm());
    }
    const double to_border = std::min({c.x(), c.y(), w - 1 - c.x(), h - 1 - c.y()});
    return to_border < kBorderFlickerSquares * spacing;
  };
  // The corners that came or went (both id lists increase).
  size_t a = 0, b = 0;
  while (a < p.corner_ids.size() || b < last_corner_ids_.size()) {
    if (b == last_corner_ids_.size() ||
        (a < p.corner_ids.size() && p.corner_ids[a] < last_corner_ids_[b])) {
      if (!near_border(p.corners_px, a++)) return false;
    } else if (a == p.corner_ids.size() || p.corner_ids[a] > last_corner_ids_[b]) {
      if (!near_border(*last_corners_, b++)) return false;
    } else {
      ++a;
      ++b;
    }
  }
  // The corners every frame of the run holds, this one included, still make a view.
  std::vector<int> ids;
  std::vector<Eigen::Vector2d> corners;
  for (size_t i = 0, j = 0; i < p.corner_ids.size() && j < run_corner_ids_.size();) {
    if (p.corner_ids[i] < run_corner_ids_[j]) {
      ++i;
    } else if (p.corner_ids[i] > run_corner_ids_[j]) {
      ++j;
    } else {
      ids.push_back(p.corner_ids[i]);
      corners.push_back(p.corners_px[i]);
      ++i;
      ++j;
    }
  }
  if (static_cast<int>(ids.size()) < min_corners_) return false;
  return CalibrationData::PartialView(board_, "", ids, corners).DegenerateReason().empty();
}

bool CaptureScheduler::NeedsRefinement(const CaptureFrame& frame,
                                       const std::vector<Eigen::Vector2d>& located) const {
  if (charuco_ || static_cast<int>(located.size()) != board_.NumCorners()) return true;
  // The state Feed() would judge this frame in (a frame out of order is rejected whatever).
  if (have_last_timestamp_ && !(frame.timestamp_s >= last_timestamp_s_)) return false;
  const double dt = have_last_timestamp_ ? frame.timestamp_s - last_timestamp_s_ : 0.0;
  const bool gap = have_last_timestamp_ && dt > options_.max_gap_s;  // ends the run
  if (!gap && run_used_) return false;                               // the hold was decided
  if ((!gap && run_frames_ > 0) || kept_.empty()) return true;
  const ViewDescriptor desc = Describe(located);
  for (const auto& k : kept_) {
    if (SamePose(desc, k.descriptor, options_, kLocatedDuplicateMargin)) return false;
  }
  return true;
}

BoardDetection CaptureScheduler::DetectFor(const CaptureFrame& frame, const cv::Mat& image,
                                           const CharucoDetectorOptions& options) const {
  if (!charuco_) return DetectFor(frame, image);
  CharucoDetectorOptions o = options;
  o.min_corners = min_corners_;
  return BoardDetectionFromCharuco(DetectCharuco(image, *charuco_, o));
}

BoardDetection CaptureScheduler::DetectFor(const CaptureFrame& frame, const cv::Mat& image,
                                           const DetectorOptions& options) const {
  if (charuco_) return DetectFor(frame, image, CharucoDetectorOptions());
  LocatedBoard located = LocateBoard(image, board_, options);
  if (!located.detection.found || NeedsRefinement(frame, located.detection.corners_px)) {
    return RefineLocatedBoard(std::move(located), board_, options);
  }
  return std::move(located.detection);
}

FrameDecision CaptureScheduler::FeedMoving(const CaptureFrame& frame) {
  FrameDecision d;
  ++frames_seen_;
  if (have_last_timestamp_ && !(frame.timestamp_s >= last_timestamp_s_)) {
    d.rejected = RejectReason::kDetectionFailed;
    Count(d.rejected);
    return d;
  }
  have_last_timestamp_ = true;
  last_timestamp_s_ = frame.timestamp_s;
  EndRun(&d);
  last_corners_.reset();
  d.rejected = RejectReason::kMoving;
  Count(d.rejected);
  return d;
}

FrameDecision CaptureScheduler::Flush() {
  FrameDecision d;
  EndRun(&d);
  last_corners_.reset();
  return d;
}

void CaptureScheduler::Evaluate(FrameDecision* d) {
  run_used_ = true;
  Pending cand = std::move(*best_);
  best_.reset();
  // The newest frame of the run (the frame being fed) is not a candidate: its successor is
  // unknown. It belongs to the same hold, so it shares the hold's fate.
  auto settle_newest = [&](RejectReason r) {
    if (!newest_) return;
    Settle(*newest_, r, d);
    newest_.reset();
    d->rejected = r;
    d->pending = false;
  };
  if (cand.sharpness_per_px < options_.min_sharpness_per_px) {
    Settle(cand, RejectReason::kBlurred, d);
    settle_newest(RejectReason::kBlurred);
    return;
  }
  // The window mean, described and stored (so a reloaded session describes it the same).
  int num_averaged = 1;
  std::vector<std::uint64_t> averaged_ids = {cand.frame.frame_id};
  if (options_.average_window_corners) {
    AddToSum(cand);
    if (newest_ &&
        newest_->sharpness_per_px >= options_.window_sharpness_ratio * cand.sharpness_per_px) {
      AddToSum(*newest_);
    }
    cand.corners_px.clear();
    if (run_corner_ids_.empty()) {  // every corner, canonical order
      for (const auto& c : run_sum_) cand.corners_px.push_back(c / run_sum_frames_);
    } else {
      for (const int id : run_corner_ids_)
        cand.corners_px.push_back(run_sum_[id] / run_sum_frames_);
    }
    cand.corner_ids = run_corner_ids_;
    num_averaged = run_sum_frames_;
    averaged_ids = run_sum_ids_;
    std::sort(averaged_ids.begin(), averaged_ids.end());
  } else if (cand.corner_ids != run_corner_ids_) {  // the run's corners only
    std::vector<Eigen::Vector2d> corners;
    for (size_t a = 0, b = 0; a < cand.corner_ids.size() && b < run_corner_ids_.size(); ++a) {
      if (cand.corner_ids[a] == run_corner_ids_[b]) {
        corners.push_back(cand.corners_px[a]);
        ++b;
      }
    }
    cand.corners_px = std::move(corners);
    cand.corner_ids = run_corner_ids_;
  }
  const ViewDescriptor desc = Describe(cand.corners_px, cand.corner_ids);
  for (const auto& k : kept_) {
    if (SamePose(desc, k.descriptor, options_)) {
      Settle(cand, RejectReason::kDuplicate, d);
      settle_newest(RejectReason::kDuplicate);
      return;
    }
  }
  // Kept: say what it adds.
  std::vector<std::string> adds;
  if (kept_.empty()) adds.push_back("first view");
  int new_cells = 0;
  for (int c : CellsOf(cand.corners_px)) new_cells += cell_hits_[c] == 0 ? 1 : 0;
  if (new_cells > 0) adds.push_back(std::to_string(new_cells) + " new coverage cells");
  for (const auto& t : kTiltDirections) {
    const double tilt = TiltAlong(desc, t);
    if (tilt < options_.min_tilt_deg) continue;
    bool had = false;
    for (const auto& k : kept_) had = had || TiltAlong(k.descriptor, t) >= options_.min_tilt_deg;
    if (!had)
      adds.push_back(std::string("tilt ") + t.name + " " + FormatG(std::round(tilt)) + " deg");
  }
  if (!kept_.empty()) {
    double lo = 1e9, hi = 0;
    for (const auto& k : kept_) {
      lo = std::min(lo, k.descriptor.size);
      hi = std::max(hi, k.descriptor.size);
    }
    if (desc.size > hi) adds.push_back("closest so far");
    if (desc.size < lo) adds.push_back("farthest so far");
  }
  if (adds.empty()) adds.push_back("new pose (position, size or tilt differs from every view)");
  CapturedView v;
  v.num_frames_averaged = num_averaged;
  v.averaged_frame_ids = std::move(averaged_ids);
  v.frame_id = cand.frame.frame_id;
  v.timestamp_s = cand.frame.timestamp_s;
  v.image = cand.frame.image;
  v.corners_px = std::move(cand.corners_px);
  v.corner_ids = std::move(cand.corner_ids);
  v.sharpness_per_px = cand.sharpness_per_px;
  v.motion_px_per_frame = run_max_motion_;
  v.descriptor = desc;
  for (size_t i = 0; i < adds.size(); ++i) v.reason += (i ? ", " : "") + adds[i];
  AddKept(v);
  d->kept = v;
  settle_newest(RejectReason::kDuplicate);
}

void CaptureScheduler::AddKept(const CapturedView& view) {
  for (int c : CellsOf(view.corners_px)) ++cell_hits_[c];
  kept_.push_back(view);
}

void CaptureScheduler::SetCalibrationUncertainty(double focal_std_fraction,
                                                 double principal_std_px) {
  focal_std_fraction_ = focal_std_fraction;
  principal_std_px_ = principal_std_px;
}

bool CaptureScheduler::SamePose(const ViewDescriptor& a, const ViewDescriptor& b,
                                const CaptureSchedulerOptions& o, double margin) {
  return std::abs(a.center_u - b.center_u) < margin * o.position_step &&
         std::abs(a.center_v - b.center_v) < margin * o.position_step &&
         std::abs(std::log(a.size / b.size)) < margin * std::log(o.size_step) &&
         std::abs(a.tilt_x_deg - b.tilt_x_deg) < margin * o.tilt_step_deg &&
         std::abs(a.tilt_y_deg - b.tilt_y_deg) < margin * o.tilt_step_deg;
}

bool CaptureScheduler::SetCalibrationUncertainty(const CalibrationResult& result) {
  if (!result.usable || !result.uncertainty.error.empty() || result.uncertainty.std.empty()) {
    return false;
  }
  const CameraIntrinsics& k = result.intrinsics;
  const double fx = result.uncertainty.StdOf("fx") / std::abs(k.fx_px);
  const double fy = result.uncertainty.StdOf("fy") / std::abs(k.fy_px);
  const double cx = result.uncertainty.StdOf("cx"), cy = result.uncertainty.StdOf("cy");
  if (!std::isfinite(fx) || !std::isfinite(fy) || !std::isfinite(cx) || !std::isfinite(cy)) {
    return false;
  }
  SetCalibrationUncertainty(std::max(fx, fy), std::max(cx, cy));
  return true;
}

CalibrationOptions CaptureScheduler::IntermediateCalibrationOptions() {
  CalibrationOptions o;
  o.method = CalibrationMethod::kLm;
  o.estimate_uncertainty = true;
  o.validate = false;
  o.outliers.enabled = false;
  return o;
}

bool CaptureScheduler::IsReady() const { return Guidance().ready; }

double CaptureScheduler::coverage() const {
  int covered = 0;
  for (const int hits : cell_hits_) covered += hits > 0;
  return static_cast<double>(covered) / (options_.coverage_cols * options_.coverage_rows);
}

CalibrationData CaptureScheduler::ToCalibrationData() const {
  CalibrationData data;
  data.image_size = image_size_;
  data.board = board_;
  data.charuco = charuco_;
  for (const auto& v : kept_) {
    std::string name = v.image.empty() ? "frame" + std::to_string(v.frame_id) : v.image;
    data.views.push_back(
        v.corner_ids.empty()
            ? CalibrationData::FullBoardView(board_, std::move(name), v.corners_px)
            : CalibrationData::PartialView(board_, std::move(name), v.corner_ids, v.corners_px));
  }
  return data;
}

}  // namespace calibd
