#include "tools/render/handheld_sequence.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <random>

#include <Eigen/Geometry>

namespace calibd {
namespace {

Eigen::Quaterniond ToQuaternion(const Eigen::Vector3d& rvec) {
  const double angle = rvec.norm();
  if (angle < 1e-15) return Eigen::Quaterniond::Identity();
  return Eigen::Quaterniond(Eigen::AngleAxisd(angle, rvec / angle));
}

Eigen::Vector3d ToRvec(const Eigen::Quaterniond& q) {
  const Eigen::AngleAxisd aa(q.normalized());
  return aa.axis() * aa.angle();
}

Pose Interpolate(const Pose& a, const Pose& b, double t) {
  Pose p;
  p.rvec = ToRvec(ToQuaternion(a.rvec).slerp(t, ToQuaternion(b.rvec)));
  p.tvec_mm = (1.0 - t) * a.tvec_mm + t * b.tvec_mm;
  return p;
}

double Smoothstep(double t) {
  t = std::clamp(t, 0.0, 1.0);
  return t * t * (3.0 - 2.0 * t);
}

double MaxCornerMotion(const CameraIntrinsics& camera, const BoardSpec& board, const Pose& a,
                       const Pose& b) {
  const auto ca = TrueCorners(camera, board, a);
  const auto cb = TrueCorners(camera, board, b);
  double m = 0.0;
  for (size_t i = 0; i < ca.size(); ++i) m = std::max(m, (ca[i] - cb[i]).norm());
  return m;
}

// A segment of the timeline: the board follows from -> to over [t0, t1] (frame units).
struct Segment {
  double t0 = 0, t1 = 0;
  Pose from, to;
  int hold = -1;       // >= 0 for a held pose
  bool still = false;  // from == to
};

}  // namespace

std::vector<std::string> HandheldSequenceOptions::Validate() const {
  std::vector<std::string> errors;
  auto add = [&](const std::string& field, double value, const std::string& rule) {
    char buf[64];
    std::snprintf(buf, sizeof(buf), "%g", value);
    errors.push_back("handheld." + field + " = " + buf + ": " + rule);
  };
  if (poses.empty() && num_poses < 1) add("num_poses", num_poses, "must be >= 1");
  if (hold_frames < 1) add("hold_frames", hold_frames, "must be >= 1");
  if (move_frames < 1) add("move_frames", move_frames, "must be >= 1");
  if (!(out_of_view_probability >= 0.0 && out_of_view_probability <= 1.0)) {
    add("out_of_view_probability", out_of_view_probability, "must be in [0, 1]");
  }
  if (out_of_view_frames < 1) add("out_of_view_frames", out_of_view_frames, "must be >= 1");
  if (!(tremor_px >= 0.0) || !std::isfinite(tremor_px)) add("tremor_px", tremor_px, "must be >= 0");
  if (!(tremor_hz > 0.0) || !std::isfinite(tremor_hz)) add("tremor_hz", tremor_hz, "must be > 0");
  if (!(defocus_probability >= 0.0 && defocus_probability <= 1.0)) {
    add("defocus_probability", defocus_probability, "must be in [0, 1]");
  }
  if (!(defocus_sigma_px > 0.0) || !std::isfinite(defocus_sigma_px)) {
    add("defocus_sigma_px", defocus_sigma_px, "must be > 0");
  }
  if (!(fps > 0.0) || !std::isfinite(fps)) add("fps", fps, "must be > 0");
  if (!(exposure_fraction > 0.0 && exposure_fraction <= 1.0)) {
    add("exposure_fraction", exposure_fraction, "must be in (0, 1]");
  }
  for (const auto& e : render.Validate()) errors.push_back(e);
  if (poses.empty()) {
    for (const auto& e : views.Validate()) {
      if (e.find("num_views") == std::string::npos) errors.push_back(e);
    }
  }
  return errors;
}

HandheldSequence::HandheldSequence(const CameraIntrinsics& camera, const ImageSize& image_size,
                                   const BoardSpec& board, const HandheldSequenceOptions& options)
    : camera_(camera), image_size_(image_size), board_(board), options_(options) {
  auto errors = options.Validate();
  if (options.charuco) {
    const BoardSpec equivalent = options.charuco->ChessboardEquivalent();
    if (equivalent.cols != board.cols || equivalent.rows != board.rows ||
        equivalent.square_mm != board.square_mm) {
      errors.push_back("handheld.charuco: its chessboard equivalent is not `board`");
    }
  }
  if (!errors.empty()) {
    for (const auto& e : errors) error_ += (error_.empty() ? "" : "; ") + e;
    return;
  }
  poses_ = options.poses;
  if (poses_.empty()) {
    ViewGeneratorOptions views = options.views;
    views.num_views = options.num_poses;
    poses_ =
        GenerateViews(camera, image_size, board, views, options.render.margin_squares, &error_);
    if (poses_.empty()) {
      if (error_.empty()) error_ = "no poses generated";
      return;
    }
  }

  // The timeline: hold, transition (direct or via out of view), hold, ...
  const double e = options.exposure_fraction;
  std::mt19937_64 rng(options.seed);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  std::vector<Segment> segments;
  int frame = 0;
  for (size_t p = 0; p < poses_.size(); ++p) {
    segments.push_back({static_cast<double>(frame), frame + options.hold_frames - 1 + e, poses_[p],
                        poses_[p], static_cast<int>(p), true});
    frame += options.hold_frames;
    if (p + 1 == poses_.size()) break;
    const double start = segments.back().t1;
    if (uniform(rng) < options.out_of_view_probability) {
      // Slide sideways out of view: 2.2 image widths/heights (out from anywhere in the image) at
      // the board's distance.
      const double angle = 2.0 * M_PI * uniform(rng);
      auto away_from = [&](const Pose& pose) {
        Pose away = pose;
        const double z = std::max(pose.tvec_mm.z(), 1.0);
        away.tvec_mm.x() += std::cos(angle) * 2.2 * z * image_size.width / camera.fx_px;
        away.tvec_mm.y() += std::sin(angle) * 2.2 * z * image_size.height / camera.fy_px;
        return away;
      };
      const Pose out = away_from(poses_[p]);
      segments.push_back({start, static_cast<double>(frame + options.move_frames), poses_[p], out});
      frame += options.move_frames;
      segments.push_back({static_cast<double>(frame), frame + options.out_of_view_frames - 1 + e,
                          out, out, -1, true});
      frame += options.out_of_view_frames;
      segments.push_back({segments.back().t1, static_cast<double>(frame + options.move_frames), out,
                          poses_[p + 1]});
      frame += options.move_frames;
    } else {
      segments.push_back(
          {start, static_cast<double>(frame + options.move_frames), poses_[p], poses_[p + 1]});
      frame += options.move_frames;
    }
  }
  const int num_frames = frame;

  // Tremor and focus per hold, from their own generator (so sequences without them are the
  // same as before they existed).
  struct Tremor {
    double hz_x = 0, hz_y = 0, phase_x = 0, phase_y = 0;
  };
  std::vector<Tremor> tremor(poses_.size());
  defocused_.assign(poses_.size(), false);
  std::mt19937_64 hand_rng(options.seed ^ 0x9e3779b97f4a7c15ULL);
  for (size_t p = 0; p < poses_.size(); ++p) {
    tremor[p].hz_x = options.tremor_hz * (0.7 + 0.6 * uniform(hand_rng));
    tremor[p].hz_y = options.tremor_hz * (0.7 + 0.6 * uniform(hand_rng));
    tremor[p].phase_x = 2.0 * M_PI * uniform(hand_rng);
    tremor[p].phase_y = 2.0 * M_PI * uniform(hand_rng);
    defocused_[p] = uniform(hand_rng) < options.defocus_probability;
  }
  // The pose of segment `s` at time t (frame units).
  auto pose_in = [&](const Segment& seg, double t) {
    if (!seg.still || seg.t1 <= seg.t0) {
      if (seg.still) return seg.to;
      return Interpolate(seg.from, seg.to, Smoothstep((t - seg.t0) / (seg.t1 - seg.t0)));
    }
    Pose pose = seg.to;
    if (seg.hold >= 0 && options.tremor_px > 0.0) {
      // Sinusoid amplitude tremor_px per axis: tremor_px RMS over both axes.
      const Tremor& tr = tremor[seg.hold];
      const double ts = t / options.fps;
      const double z = std::max(pose.tvec_mm.z(), 1.0);
      pose.tvec_mm.x() +=
          options.tremor_px * z / camera.fx_px * std::sin(2.0 * M_PI * tr.hz_x * ts + tr.phase_x);
      pose.tvec_mm.y() +=
          options.tremor_px * z / camera.fy_px * std::sin(2.0 * M_PI * tr.hz_y * ts + tr.phase_y);
    }
    return pose;
  };
  // The segment a time falls in: the last one started by then.
  auto segment_at = [&](double t) {
    size_t index = 0;
    for (size_t k = 0; k < segments.size(); ++k) {
      if (t >= segments[k].t0 - 1e-9) index = k;
    }
    return index;
  };
  for (int i = 0; i < num_frames; ++i) {
    HandheldFrameTruth f;
    f.index = i;
    f.timestamp_s = i / options.fps;
    // The exposure [i, i + e] lies in the segment it starts in, or runs into the next one
    // (segments cover the timeline, and a still segment lasts until its last exposure closes).
    const size_t k = segment_at(i);
    const Segment& seg = segments[k];
    const bool within = i + e <= seg.t1 + 1e-9;
    f.pose_start = pose_in(seg, i);
    f.pose_end = within ? pose_in(seg, i + e) : pose_in(segments[segment_at(i + e)], i + e);
    f.moving = !(seg.still && within);
    const bool shaken = (f.pose_start.rvec - f.pose_end.rvec).norm() > 1e-12 ||
                        (f.pose_start.tvec_mm - f.pose_end.tvec_mm).norm() > 1e-9;
    f.motion_px = shaken ? MaxCornerMotion(camera, board, f.pose_start, f.pose_end) : 0.0;
    f.in_view =
        BoardInsideImage(camera, image_size, board, f.pose_start, options.render.margin_squares,
                         0.0) &&
        BoardInsideImage(camera, image_size, board, f.pose_end, options.render.margin_squares, 0.0);
    f.hold = f.moving ? -1 : seg.hold;
    f.defocused = f.hold >= 0 && defocused_[f.hold];
    f.blur_sigma_px = f.defocused
                          ? std::hypot(options.render.blur_sigma_px, options.defocus_sigma_px)
                          : options.render.blur_sigma_px;
    frames_.push_back(f);
  }
}

cv::Mat HandheldSequence::Render(int index) {
  if (index < 0 || index >= NumFrames()) {
    std::fprintf(stderr, "%s:%d: HandheldSequence::Render index %d out of [0, %d)\n", __FILE__,
                 __LINE__, index, NumFrames());
    std::abort();
  }
  const HandheldFrameTruth& f = frames_[index];
  // Every frame is drawn without noise from the same seed (the background texture stays put,
  // as a real background does); each frame then gets its own noise.
  RenderOptions clean = options_.render;
  clean.noise_sigma = 0.0;
  clean.blur_sigma_px = f.blur_sigma_px;
  // A held pose without tremor looks the same in every frame: drawn once, cached.
  const bool cacheable = f.hold >= 0 && f.motion_px == 0.0;
  auto draw = [&](const std::optional<Pose>& pose_end) {
    if (options_.charuco) {
      return RenderCharucoView(camera_, image_size_, *options_.charuco, f.pose_start, clean, {},
                               pose_end);
    }
    return RenderBoardView(camera_, image_size_, board_, f.pose_start, clean, pose_end);
  };
  cv::Mat image;
  if (f.motion_px > 0.0) {
    image = draw(f.pose_end);
  } else if (!cacheable) {
    image = draw(std::nullopt);
  } else if (cached_hold_ != f.hold) {
    image = draw(std::nullopt);
    cached_hold_ = f.hold;
    image.convertTo(cached_clean_, CV_32F);
  }
  cv::Mat base;
  if (cacheable) {
    base = cached_clean_;
  } else {
    image.convertTo(base, CV_32F);
  }
  RenderOptions render = options_.render;
  render.seed = ViewRenderSeed(options_.render.seed, index);
  cv::Mat noise(base.size(), CV_32F);
  cv::RNG rng(render.seed);
  rng.fill(noise, cv::RNG::NORMAL, 0.0, options_.render.noise_sigma);
  cv::Mat out;
  cv::Mat(base + noise).convertTo(out, CV_8U);  // rounds and saturates
  return out;
}

}  // namespace calibd
