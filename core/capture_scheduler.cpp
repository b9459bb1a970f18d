#include "core/capture_scheduler.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <sstream>

#include <Eigen/Geometry>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "core/calibration_document.h"

namespace calibd {
namespace {

constexpr const char* kSessionSchema = "calibd.capture_session/1";

std::string Num(double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%g", v);
  return buf;
}

// Tilt directions: name, axis (0 = tilt_x, 1 = tilt_y), sign.
struct TiltDirection {
  const char* name;
  int axis;
  double sign;
  const char* advice;
};
constexpr TiltDirection kTiltDirections[] = {
    {"left_away", 0, -1.0, "turn the board so its left side is farther from the camera"},
    {"right_away", 0, +1.0, "turn the board so its right side is farther from the camera"},
    {"top_away", 1, -1.0, "tip the board so its top is farther from the camera"},
    {"bottom_away", 1, +1.0, "tip the board so its bottom is farther from the camera"},
};

double TiltAlong(const ViewDescriptor& d, const TiltDirection& t) {
  return t.sign * (t.axis == 0 ? d.tilt_x_deg : d.tilt_y_deg);
}

constexpr RejectReason kAllReasons[] = {RejectReason::kMoving,    RejectReason::kBlurred,
                                        RejectReason::kDuplicate, RejectReason::kNoBoard,
                                        RejectReason::kBorder,    RejectReason::kDetectionFailed};

[[noreturn]] void Die(const std::string& what) {
  std::fprintf(stderr, "%s:%d: CaptureScheduler: %s\n", __FILE__, __LINE__, what.c_str());
  std::abort();
}

}  // namespace

const char* RejectReasonName(RejectReason reason) {
  switch (reason) {
    case RejectReason::kNone:
      return "none";
    case RejectReason::kMoving:
      return "moving";
    case RejectReason::kBlurred:
      return "blurred";
    case RejectReason::kDuplicate:
      return "duplicate";
    case RejectReason::kNoBoard:
      return "no_board";
    case RejectReason::kBorder:
      return "border";
    case RejectReason::kDetectionFailed:
      return "detection_failed";
  }
  return "none";
}

std::vector<std::string> CaptureSchedulerOptions::Validate() const {
  std::vector<std::string> e;
  auto rule = [&](bool ok, const char* field, double value, const std::string& text) {
    if (!ok) e.push_back(std::string("capture.") + field + " = " + Num(value) + ": " + text);
  };
  auto finite = [](double v) { return std::isfinite(v); };
  rule(max_motion_px_per_frame > 0 && finite(max_motion_px_per_frame), "max_motion_px_per_frame",
       max_motion_px_per_frame, "must be > 0");
  rule(nominal_fps > 0 && finite(nominal_fps), "nominal_fps", nominal_fps, "must be > 0");
  rule(still_window_s >= 0 && finite(still_window_s), "still_window_s", still_window_s,
       "must be >= 0");
  rule(min_still_frames >= 2, "min_still_frames", min_still_frames, "must be >= 2");
  rule(max_gap_s > 0 && finite(max_gap_s), "max_gap_s", max_gap_s, "must be > 0");
  rule(min_sharpness_per_px >= 0 && finite(min_sharpness_per_px), "min_sharpness_per_px",
       min_sharpness_per_px, "must be >= 0");
  rule(window_sharpness_ratio >= 0 && window_sharpness_ratio <= 1, "window_sharpness_ratio",
       window_sharpness_ratio, "must be in [0, 1]");
  rule(position_step > 0 && finite(position_step), "position_step", position_step, "must be > 0");
  rule(size_step > 1 && finite(size_step), "size_step", size_step, "must be > 1");
  rule(tilt_step_deg > 0 && finite(tilt_step_deg), "tilt_step_deg", tilt_step_deg, "must be > 0");
  rule(nominal_focal_px >= 0 && finite(nominal_focal_px), "nominal_focal_px", nominal_focal_px,
       "must be >= 0");
  rule(coverage_cols >= 2 && coverage_cols <= 64, "coverage_cols", coverage_cols,
       "must be in [2, 64]");
  rule(coverage_rows >= 2 && coverage_rows <= 64, "coverage_rows", coverage_rows,
       "must be in [2, 64]");
  rule(min_corners_per_cell >= 1, "min_corners_per_cell", min_corners_per_cell, "must be >= 1");
  rule(min_views >= 1, "min_views", min_views, "must be >= 1");
  rule(min_coverage >= 0 && min_coverage <= 1, "min_coverage", min_coverage, "must be in [0, 1]");
  rule(min_border_coverage >= 0 && min_border_coverage <= 1, "min_border_coverage",
       min_border_coverage, "must be in [0, 1]");
  rule(min_tilt_deg >= 0 && min_tilt_deg <= 80, "min_tilt_deg", min_tilt_deg, "must be in [0, 80]");
  rule(min_size_ratio >= 1 && finite(min_size_ratio), "min_size_ratio", min_size_ratio,
       "must be >= 1");
  rule(max_focal_std_fraction >= 0 && finite(max_focal_std_fraction), "max_focal_std_fraction",
       max_focal_std_fraction, "must be >= 0");
  rule(max_principal_std_px >= 0 && finite(max_principal_std_px), "max_principal_std_px",
       max_principal_std_px, "must be >= 0");
  rule(target_tilt_deg >= min_tilt_deg && target_tilt_deg <= 80, "target_tilt_deg", target_tilt_deg,
       "must be in [capture.min_tilt_deg = " + Num(min_tilt_deg) + ", 80]");
  return e;
}

CaptureScheduler::CaptureScheduler(const BoardSpec& board, const ImageSize& image_size,
                                   const CaptureSchedulerOptions& options)
    : board_(board), image_size_(image_size), options_(options) {
  const auto errors = options.Validate();
  if (!errors.empty()) Die("invalid options: " + errors.front());
  const auto board_errors = board.Validate();
  if (!board_errors.empty()) Die("invalid board: " + board_errors.front());
  if (image_size.width <= 0 || image_size.height <= 0) Die("empty image size");
  cell_hits_.assign(options.coverage_cols * options.coverage_rows, 0);
  for (RejectReason r : kAllReasons) rejected_[r] = 0;
}

ViewDescriptor CaptureScheduler::Describe(const std::vector<Eigen::Vector2d>& corners) const {
  ViewDescriptor d;
  if (static_cast<int>(corners.size()) != board_.NumCorners()) return d;
  const double w = image_size_.width, h = image_size_.height;
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  for (const auto& c : corners) centre += c;
  centre /= static_cast<double>(corners.size());
  d.center_u = std::clamp((centre.x() + 0.5) / w, 0.0, 1.0);
  d.center_v = std::clamp((centre.y() + 0.5) / h, 0.0, 1.0);
  // Area of the quadrilateral of the four outer corners (shoelace).
  const int cols = board_.cols, rows = board_.rows;
  const Eigen::Vector2d q[4] = {corners[0], corners[cols - 1], corners[rows * cols - 1],
                                corners[(rows - 1) * cols]};
  double area = 0;
  for (int i = 0; i < 4; ++i) {
    const auto& a = q[i];
    const auto& b = q[(i + 1) % 4];
    area += a.x() * b.y() - b.x() * a.y();
  }
  d.size = std::sqrt(std::abs(area) / 2.0 / (w * h));

  // Tilt: the homography from board (mm) to normalized image coordinates of a nominal
  // pinhole camera is s [r1 r2 t]; the board normal r1 x r2 gives the tilt.
  const double f = options_.nominal_focal_px > 0 ? options_.nominal_focal_px : w;
  const double cx = (w - 1) / 2.0, cy = (h - 1) / 2.0;
  std::vector<cv::Point2d> src, dst;
  const auto p_in_board = board_.CornersInBoard();
  src.reserve(corners.size());
  dst.reserve(corners.size());
  for (size_t i = 0; i < corners.size(); ++i) {
    src.emplace_back(p_in_board[i].x(), p_in_board[i].y());
    dst.emplace_back((corners[i].x() - cx) / f, (corners[i].y() - cy) / f);
  }
  const cv::Mat hm = cv::findHomography(src, dst, 0);
  if (hm.empty()) return d;
  Eigen::Vector3d h1(hm.at<double>(0, 0), hm.at<double>(1, 0), hm.at<double>(2, 0));
  Eigen::Vector3d h2(hm.at<double>(0, 1), hm.at<double>(1, 1), hm.at<double>(2, 1));
  Eigen::Vector3d h3(hm.at<double>(0, 2), hm.at<double>(1, 2), hm.at<double>(2, 2));
  if (h3.z() < 0) {  // the board is in front of the camera
    h1 = -h1;
    h2 = -h2;
  }
  Eigen::Vector3d n = h1.normalized().cross(h2.normalized());
  if (n.norm() < 1e-12) return d;
  n.normalize();
  d.tilt_x_deg = std::atan2(-n.x(), n.z()) * 180.0 / M_PI;
  d.tilt_y_deg = std::atan2(-n.y(), n.z()) * 180.0 / M_PI;
  return d;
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
  if (run_sum_.size() != p.corners_px.size())
    run_sum_.assign(p.corners_px.size(), Eigen::Vector2d::Zero());
  for (size_t i = 0; i < p.corners_px.size(); ++i) run_sum_[i] += p.corners_px[i];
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

  const bool usable = det.found && static_cast<int>(det.corners_px.size()) == board_.NumCorners();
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

  Pending p;
  p.frame = frame;
  p.corners_px = det.corners_px;
  p.sharpness_per_px = det.sharpness_per_px;
  bool still = true;
  if (last_corners_) {
    double disp = 0.0;
    for (size_t i = 0; i < p.corners_px.size(); ++i) {
      disp = std::max(disp, (p.corners_px[i] - (*last_corners_)[i]).norm());
    }
    // Scale to one nominal frame interval, so that dropped frames do not hide motion.
    const double interval = 1.0 / options_.nominal_fps;
    p.motion_px_per_frame = dt > 0 ? disp * interval / dt : disp;
    still = p.motion_px_per_frame <= options_.max_motion_px_per_frame;
  }
  d.motion_px_per_frame = p.motion_px_per_frame;
  last_corners_ = p.corners_px;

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
    for (auto& c : run_sum_) c /= run_sum_frames_;
    cand.corners_px = run_sum_;
    num_averaged = run_sum_frames_;
    averaged_ids = run_sum_ids_;
    std::sort(averaged_ids.begin(), averaged_ids.end());
  }
  const ViewDescriptor desc = Describe(cand.corners_px);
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
    if (!had) adds.push_back(std::string("tilt ") + t.name + " " + Num(std::round(tilt)) + " deg");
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

CaptureGuidance CaptureScheduler::Guidance() const {
  CaptureGuidance g;
  g.num_kept = static_cast<int>(kept_.size());
  g.min_views = options_.min_views;
  g.frames_seen = frames_seen_;
  for (RejectReason r : kAllReasons) g.rejected[RejectReasonName(r)] = rejected_.at(r);

  const int cols = options_.coverage_cols, rows = options_.coverage_rows;
  const double cw = static_cast<double>(image_size_.width) / cols;
  const double ch = static_cast<double>(image_size_.height) / rows;
  int border = 0, border_covered = 0;
  std::vector<CaptureGuidance::Region> missing_corner_cells, missing_edge_cells, missing_inner;
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      const bool on_border = r == 0 || c == 0 || r == rows - 1 || c == cols - 1;
      const bool hit = cell_hits_[r * cols + c] > 0;
      border += on_border;
      border_covered += on_border && hit;
      if (hit) continue;
      CaptureGuidance::Region region;
      region.row = r;
      region.col = c;
      region.u0 = c * cw - 0.5;
      region.v0 = r * ch - 0.5;
      region.u1 = (c + 1) * cw - 0.5;
      region.v1 = (r + 1) * ch - 0.5;
      const char* vert = r == 0 ? "top" : (r == rows - 1 ? "bottom" : nullptr);
      const char* horiz = c == 0 ? "left" : (c == cols - 1 ? "right" : nullptr);
      std::string name;
      if (vert && horiz) {
        name = std::string(vert) + "-" + horiz + " corner";
        region.name = name;
        missing_corner_cells.push_back(region);
      } else if (vert || horiz) {
        name = std::string(vert ? vert : horiz) + " edge";
        region.name = name;
        missing_edge_cells.push_back(region);
      } else {
        region.name = "interior";
        missing_inner.push_back(region);
      }
    }
  }
  for (auto* list : {&missing_corner_cells, &missing_edge_cells, &missing_inner}) {
    for (auto& region : *list) g.missing_regions.push_back(region);
  }
  g.coverage = coverage();
  g.border_coverage = border > 0 ? static_cast<double>(border_covered) / border : 1.0;

  for (const auto& t : kTiltDirections) {
    bool reached = false;
    for (const auto& k : kept_)
      reached = reached || TiltAlong(k.descriptor, t) >= options_.min_tilt_deg;
    if (!reached) g.missing_tilts.push_back(t.name);
  }
  double lo = 0, hi = 0;
  if (!kept_.empty()) {
    lo = 1e9;
    for (const auto& k : kept_) {
      lo = std::min(lo, k.descriptor.size);
      hi = std::max(hi, k.descriptor.size);
    }
  }
  const bool size_ok = !kept_.empty() && hi >= options_.min_size_ratio * lo;
  if (!size_ok) g.missing_distances = {"closer", "farther"};

  // Readiness.
  const bool views_ok = g.num_kept >= options_.min_views;
  const bool coverage_ok = g.coverage >= options_.min_coverage;
  const bool border_ok = g.border_coverage >= options_.min_border_coverage;
  const bool tilt_ok = g.missing_tilts.empty();
  bool uncertainty_ok = true;
  std::string uncertainty_missing;
  if (options_.max_focal_std_fraction > 0 || options_.max_principal_std_px > 0) {
    if (focal_std_fraction_ < 0) {
      uncertainty_ok = false;
      uncertainty_missing = "an intermediate calibration's uncertainty (none reported yet)";
    } else {
      if (options_.max_focal_std_fraction > 0 &&
          focal_std_fraction_ > options_.max_focal_std_fraction) {
        uncertainty_ok = false;
        uncertainty_missing = "focal length std " + Num(focal_std_fraction_) + " > " +
                              Num(options_.max_focal_std_fraction);
      }
      if (options_.max_principal_std_px > 0 && principal_std_px_ > options_.max_principal_std_px) {
        uncertainty_ok = false;
        uncertainty_missing += (uncertainty_missing.empty() ? "" : "; ") +
                               std::string("principal point std ") + Num(principal_std_px_) +
                               " px > " + Num(options_.max_principal_std_px) + " px";
      }
    }
  }
  g.ready = views_ok && coverage_ok && border_ok && tilt_ok && size_ok && uncertainty_ok;

  if (!views_ok) {
    g.missing.push_back("views: " + std::to_string(g.num_kept) + " of " +
                        std::to_string(options_.min_views));
  }
  if (!coverage_ok || !border_ok) {
    for (const auto& region : g.missing_regions) {
      g.missing.push_back("region r" + std::to_string(region.row) + "c" +
                          std::to_string(region.col) + " (" + region.name + ")");
    }
  }
  for (const auto& t : g.missing_tilts) {
    g.missing.push_back("tilt " + t + " >= " + Num(options_.min_tilt_deg) + " deg");
  }
  if (!size_ok) {
    g.missing.push_back("distance range: sizes span " + Num(lo > 0 ? hi / lo : 0.0) + "x, need " +
                        Num(options_.min_size_ratio) + "x (closer and farther views)");
  }
  if (!uncertainty_ok) g.missing.push_back("uncertainty: " + uncertainty_missing);

  // The next pose: the most valuable missing thing first (image corners, then edges, then
  // tilts, then distance, then the interior).
  auto& s = g.next_pose;
  double median_size = 0.35;
  if (!kept_.empty()) {
    std::vector<double> sizes;
    for (const auto& k : kept_) sizes.push_back(k.descriptor.size);
    std::nth_element(sizes.begin(), sizes.begin() + sizes.size() / 2, sizes.end());
    median_size = sizes[sizes.size() / 2];
  }
  s.size = median_size;
  std::vector<std::string> text;
  const CaptureGuidance::Region* target = nullptr;
  if (!coverage_ok || !border_ok || !missing_corner_cells.empty()) {
    if (!g.missing_regions.empty()) target = &g.missing_regions.front();
  }
  if (target) {
    s.center_u_px = (target->u0 + target->u1) / 2;
    s.center_v_px = (target->v0 + target->v1) / 2;
    text.push_back("move the board towards the " + target->name + " (cell r" +
                   std::to_string(target->row) + "c" + std::to_string(target->col) + ")");
  } else {
    s.center_u_px = (image_size_.width - 1) / 2.0;
    s.center_v_px = (image_size_.height - 1) / 2.0;
  }
  if (!g.missing_tilts.empty()) {
    for (const auto& t : kTiltDirections) {
      if (t.name != g.missing_tilts.front()) continue;
      (t.axis == 0 ? s.tilt_x_deg : s.tilt_y_deg) = t.sign * options_.target_tilt_deg;
      text.push_back(std::string(t.advice) + " (~" + Num(options_.target_tilt_deg) + " deg)");
    }
  }
  if (!size_ok && !kept_.empty()) {
    s.size = hi * options_.min_size_ratio;
    if (s.size > 0.9) s.size = lo / options_.min_size_ratio;
    text.push_back(s.size > hi ? "bring it closer" : "move it farther away");
  }
  if (!target && g.missing_tilts.empty() && size_ok && !views_ok && !g.missing_regions.empty()) {
    const auto& r = g.missing_regions.front();
    s.center_u_px = (r.u0 + r.u1) / 2;
    s.center_v_px = (r.v0 + r.v1) / 2;
    text.push_back("move the board towards the " + r.name + " (cell r" + std::to_string(r.row) +
                   "c" + std::to_string(r.col) + ")");
  }
  if (!views_ok && text.empty()) text.push_back("hold the board still at a new pose");
  s.valid = !g.ready;
  for (size_t i = 0; i < text.size(); ++i) s.text += (i ? ", " : "") + text[i];
  if (g.ready) s.text = "ready";
  return g;
}

void to_json(nlohmann::json& j, const CaptureGuidance& g) {
  nlohmann::json regions = nlohmann::json::array();
  for (const auto& r : g.missing_regions) {
    regions.push_back({{"row", r.row},
                       {"col", r.col},
                       {"name", r.name},
                       {"u0_px", r.u0},
                       {"v0_px", r.v0},
                       {"u1_px", r.u1},
                       {"v1_px", r.v1}});
  }
  j = {{"ready", g.ready},
       {"frames_seen", g.frames_seen},
       {"kept", g.num_kept},
       {"min_views", g.min_views},
       {"rejected", g.rejected},
       {"coverage", g.coverage},
       {"border_coverage", g.border_coverage},
       {"missing", g.missing},
       {"missing_regions", regions},
       {"missing_tilts", g.missing_tilts},
       {"missing_distances", g.missing_distances},
       {"next_pose",
        {{"valid", g.next_pose.valid},
         {"center_u_px", g.next_pose.center_u_px},
         {"center_v_px", g.next_pose.center_v_px},
         {"size", g.next_pose.size},
         {"tilt_x_deg", g.next_pose.tilt_x_deg},
         {"tilt_y_deg", g.next_pose.tilt_y_deg},
         {"text", g.next_pose.text}}}};
}

CalibrationData CaptureScheduler::ToCalibrationData() const {
  CalibrationData data;
  data.image_size = image_size_;
  data.board = board_;
  for (const auto& v : kept_) {
    data.views.push_back(CalibrationData::FullBoardView(
        board_, v.image.empty() ? "frame" + std::to_string(v.frame_id) : v.image, v.corners_px));
  }
  return data;
}

nlohmann::json CaptureScheduler::SessionToJson() const {
  nlohmann::json views = nlohmann::json::array();
  for (const auto& v : kept_) {
    nlohmann::json corners = nlohmann::json::array();
    for (const auto& c : v.corners_px) corners.push_back({c.x(), c.y()});
    views.push_back({{"frame_id", v.frame_id},
                     {"timestamp_s", v.timestamp_s},
                     {"image", v.image},
                     {"corners_px", corners},
                     {"num_frames_averaged", v.num_frames_averaged},
                     {"averaged_frame_ids", v.averaged_frame_ids},
                     {"sharpness_per_px", v.sharpness_per_px},
                     {"motion_px_per_frame", v.motion_px_per_frame},
                     {"descriptor", v.descriptor},
                     {"reason", v.reason}});
  }
  nlohmann::json rejected;
  for (RejectReason r : kAllReasons) rejected[RejectReasonName(r)] = rejected_.at(r);
  return {{"schema", kSessionSchema}, {"board", board_}, {"image_size", image_size_},
          {"options", options_},      {"views", views},  {"frames_seen", frames_seen_},
          {"rejected", rejected}};
}

namespace {

// Strict readers for the session document: each checks the JSON type (and range) before it
// converts, so a hostile file is an error naming the field, never a throw or an
// out-of-range conversion (nlohmann's get<int>() of 1e300 is undefined behaviour).
struct SessionFieldError {
  std::string message;
};

// Bounds of a session's board and image: the calibration document's board bound, and an
// image side far beyond any sensor (the coverage arithmetic stays exact in int).
constexpr int64_t kMaxSessionBoardSide = kMaxBoardSideCorners;
constexpr int64_t kMaxSessionImageSide = 100000;

[[noreturn]] void SessionFail(const std::string& field, const std::string& what) {
  throw SessionFieldError{field + ": " + what};
}

const nlohmann::json& SessionRequire(const nlohmann::json& parent, const std::string& path,
                                     const char* key) {
  const std::string field = path.empty() ? key : path + "." + key;
  if (!parent.is_object()) SessionFail(path, "expected an object, got " + JsonForMessage(parent));
  if (!parent.contains(key)) SessionFail(field, "missing");
  return parent[key];
}

int64_t SessionInteger(const nlohmann::json& v, const std::string& field, int64_t lo, int64_t hi) {
  if (!v.is_number_integer()) SessionFail(field, "expected an integer, got " + JsonForMessage(v));
  if (v.is_number_unsigned() ? v.get<uint64_t>() > static_cast<uint64_t>(hi)
                             : v.get<int64_t>() < lo || v.get<int64_t>() > hi) {
    SessionFail(field, JsonForMessage(v) + ": must be in [" + std::to_string(lo) + ", " +
                           std::to_string(hi) + "]");
  }
  return v.get<int64_t>();
}

uint64_t SessionFrameId(const nlohmann::json& v, const std::string& field) {
  if (!v.is_number_integer() || (!v.is_number_unsigned() && v.get<int64_t>() < 0)) {
    SessionFail(field, "expected an integer >= 0, got " + JsonForMessage(v));
  }
  return v.get<uint64_t>();
}

double SessionNumber(const nlohmann::json& v, const std::string& field) {
  if (!v.is_number()) SessionFail(field, "expected a number, got " + JsonForMessage(v));
  const double d = v.get<double>();
  if (!std::isfinite(d)) SessionFail(field, "must be finite");
  return d;
}

std::string SessionString(const nlohmann::json& v, const std::string& field) {
  if (!v.is_string()) SessionFail(field, "expected a string, got " + JsonForMessage(v));
  return v.get<std::string>();
}

// The scheduler's options as saved: every key the options serialise, each of its default's
// JSON type (integers as integers, within int), nothing else.
CaptureSchedulerOptions SessionOptions(const nlohmann::json& v) {
  if (!v.is_object()) SessionFail("options", "expected an object, got " + JsonForMessage(v));
  const nlohmann::json defaults = CaptureSchedulerOptions();
  for (const auto& [key, value] : v.items()) {
    if (!defaults.contains(key)) SessionFail("options." + EscapeForMessage(key), "unknown key");
  }
  nlohmann::json merged = defaults;
  for (const auto& [key, d] : defaults.items()) {
    const std::string field = "options." + key;
    if (!v.contains(key)) SessionFail(field, "missing");
    const nlohmann::json& value = v[key];
    if (d.is_boolean()) {
      if (!value.is_boolean())
        SessionFail(field, "expected true or false, got " + JsonForMessage(value));
    } else if (d.is_number_integer()) {
      SessionInteger(value, field, std::numeric_limits<int>::min(),
                     std::numeric_limits<int>::max());
    } else if (d.is_number()) {
      SessionNumber(value, field);
    } else if (value.type() != d.type()) {
      SessionFail(field,
                  std::string("expected a ") + d.type_name() + ", got " + JsonForMessage(value));
    }
    merged[key] = value;
  }
  return merged.get<CaptureSchedulerOptions>();
}

}  // namespace

std::optional<CaptureScheduler> CaptureScheduler::FromSessionJson(const nlohmann::json& j,
                                                                  std::string* error) {
  auto fail = [&](const std::string& what) -> std::optional<CaptureScheduler> {
    if (error) *error = "capture session: " + what;
    return std::nullopt;
  };
  try {
    if (!j.is_object()) return fail("expected a JSON object, got " + JsonForMessage(j));
    const nlohmann::json& schema = SessionRequire(j, "", "schema");
    if (schema != kSessionSchema) {
      return fail(std::string("schema: must be \"") + kSessionSchema + "\", got " +
                  JsonForMessage(schema));
    }
    const nlohmann::json& jb = SessionRequire(j, "", "board");
    BoardSpec board;
    board.cols = static_cast<int>(
        SessionInteger(SessionRequire(jb, "board", "cols"), "board.cols", 3, kMaxSessionBoardSide));
    board.rows = static_cast<int>(
        SessionInteger(SessionRequire(jb, "board", "rows"), "board.rows", 3, kMaxSessionBoardSide));
    board.square_mm = SessionNumber(SessionRequire(jb, "board", "square_mm"), "board.square_mm");
    const auto board_errors = board.Validate();
    if (!board_errors.empty()) return fail("board: " + board_errors.front());
    const nlohmann::json& js = SessionRequire(j, "", "image_size");
    ImageSize size;
    size.width = static_cast<int>(SessionInteger(SessionRequire(js, "image_size", "width"),
                                                 "image_size.width", 1, kMaxSessionImageSide));
    size.height = static_cast<int>(SessionInteger(SessionRequire(js, "image_size", "height"),
                                                  "image_size.height", 1, kMaxSessionImageSide));
    const CaptureSchedulerOptions options = SessionOptions(SessionRequire(j, "", "options"));
    const auto option_errors = options.Validate();
    if (!option_errors.empty()) return fail("options: " + option_errors.front());
    CaptureScheduler s(board, size, options);
    const nlohmann::json& views = SessionRequire(j, "", "views");
    if (!views.is_array()) return fail("views: expected an array, got " + JsonForMessage(views));
    for (size_t i = 0; i < views.size(); ++i) {
      const nlohmann::json& jv = views[i];
      const std::string where = "views[" + std::to_string(i) + "]";
      if (!jv.is_object()) return fail(where + ": expected an object, got " + JsonForMessage(jv));
      CapturedView v;
      v.frame_id = SessionFrameId(SessionRequire(jv, where, "frame_id"), where + ".frame_id");
      v.timestamp_s =
          SessionNumber(SessionRequire(jv, where, "timestamp_s"), where + ".timestamp_s");
      v.image = SessionString(SessionRequire(jv, where, "image"), where + ".image");
      v.sharpness_per_px =
          SessionNumber(SessionRequire(jv, where, "sharpness_per_px"), where + ".sharpness_per_px");
      v.motion_px_per_frame = SessionNumber(SessionRequire(jv, where, "motion_px_per_frame"),
                                            where + ".motion_px_per_frame");
      v.reason = SessionString(SessionRequire(jv, where, "reason"), where + ".reason");
      v.num_frames_averaged =
          jv.contains("num_frames_averaged")
              ? static_cast<int>(SessionInteger(jv["num_frames_averaged"],
                                                where + ".num_frames_averaged", 1, 1000000))
              : 1;
      if (jv.contains("averaged_frame_ids")) {
        const nlohmann::json& ids = jv["averaged_frame_ids"];
        const std::string field = where + ".averaged_frame_ids";
        if (!ids.is_array()) return fail(field + ": expected an array, got " + JsonForMessage(ids));
        if (ids.size() != static_cast<size_t>(v.num_frames_averaged)) {
          return fail(field + ": " + std::to_string(ids.size()) + " ids, num_frames_averaged is " +
                      std::to_string(v.num_frames_averaged));
        }
        for (size_t k = 0; k < ids.size(); ++k) {
          v.averaged_frame_ids.push_back(
              SessionFrameId(ids[k], field + "[" + std::to_string(k) + "]"));
        }
      } else {
        v.averaged_frame_ids = {v.frame_id};
      }
      const nlohmann::json& corners = SessionRequire(jv, where, "corners_px");
      const std::string field = where + ".corners_px";
      if (!corners.is_array()) {
        return fail(field + ": expected an array, got " + JsonForMessage(corners));
      }
      if (corners.size() != static_cast<size_t>(board.NumCorners())) {
        return fail(field + ": " + std::to_string(corners.size()) + " corners, the board has " +
                    std::to_string(board.NumCorners()));
      }
      for (size_t k = 0; k < corners.size(); ++k) {
        const nlohmann::json& c = corners[k];
        const std::string item = field + "[" + std::to_string(k) + "]";
        if (!c.is_array() || c.size() != 2) return fail(item + ": expected [u, v]");
        const Eigen::Vector2d p(SessionNumber(c[0], item + "[0]"),
                                SessionNumber(c[1], item + "[1]"));
        // A kept corner lies in the image (pixel centres at integers: [-0.5, size - 0.5]).
        if (p.x() < -0.5 || p.x() > size.width - 0.5 || p.y() < -0.5 || p.y() > size.height - 0.5) {
          return fail(item + ": outside the " + std::to_string(size.width) + "x" +
                      std::to_string(size.height) + " image");
        }
        v.corners_px.push_back(p);
      }
      v.descriptor = s.Describe(v.corners_px);  // recomputed, so it always matches the corners
      s.AddKept(v);
    }
    s.frames_seen_ = static_cast<int>(SessionInteger(
        SessionRequire(j, "", "frames_seen"), "frames_seen", 0, std::numeric_limits<int>::max()));
    const nlohmann::json& rejected = SessionRequire(j, "", "rejected");
    for (RejectReason r : kAllReasons) {
      const std::string name = RejectReasonName(r);
      s.rejected_[r] =
          static_cast<int>(SessionInteger(SessionRequire(rejected, "rejected", name.c_str()),
                                          "rejected." + name, 0, std::numeric_limits<int>::max()));
    }
    return s;
  } catch (const SessionFieldError& e) {
    return fail(e.message);
  } catch (const std::exception& e) {
    // Not expected (every read checks its type first); a session must never throw out of
    // here (e.g. OpenCV refusing a degenerate homography, or memory).
    return fail("malformed session: " + EscapeForMessage(e.what(), 200));
  }
}

std::vector<std::string> MotionPrefilterOptions::Validate() const {
  std::vector<std::string> e;
  if (reduction < 1 || reduction > 64) {
    e.push_back("prefilter.reduction = " + Num(reduction) + ": must be in [1, 64]");
  }
  if (!(threshold > 0) || !std::isfinite(threshold)) {
    e.push_back("prefilter.threshold = " + Num(threshold) + ": must be > 0");
  }
  if (!(changed_fraction > 0 && changed_fraction < 1)) {
    e.push_back("prefilter.changed_fraction = " + Num(changed_fraction) + ": must be in (0, 1)");
  }
  return e;
}

MotionPrefilter::MotionPrefilter(const MotionPrefilterOptions& options) : options_(options) {
  const auto errors = options.Validate();
  if (!errors.empty()) Die("invalid prefilter options: " + errors.front());
}

bool MotionPrefilter::Changed(const cv::Mat& image, double* changed_fraction_out) {
  if (changed_fraction_out) *changed_fraction_out = 0.0;
  if (image.empty() || image.channels() != 1 ||
      (image.depth() != CV_8U && image.depth() != CV_16U)) {
    previous_.release();
    return false;
  }
  cv::Mat eight = image;
  if (image.depth() == CV_16U) {
    double max_value = 0;
    cv::minMaxLoc(image, nullptr, &max_value);
    image.convertTo(eight, CV_8U, max_value > 0 ? 255.0 / max_value : 1.0);
  }
  const int r = options_.reduction;
  cv::Mat reduced;
  if (r > 1) {
    cv::resize(eight, reduced, cv::Size(std::max(1, image.cols / r), std::max(1, image.rows / r)),
               0, 0, cv::INTER_AREA);
  } else {
    reduced = eight.clone();
  }
  bool changed = false;
  if (!previous_.empty() && previous_.size() == reduced.size()) {
    cv::Mat diff;
    cv::absdiff(reduced, previous_, diff);
    const double fraction =
        static_cast<double>(cv::countNonZero(diff > options_.threshold)) / diff.total();
    if (changed_fraction_out) *changed_fraction_out = fraction;
    changed = fraction > options_.changed_fraction;
  }
  previous_ = reduced;
  return changed;
}

}  // namespace calibd
