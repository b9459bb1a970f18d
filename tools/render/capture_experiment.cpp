#include "tools/render/capture_experiment.h"

#include <cmath>
#include <cstdlib>
#include <map>
#include <set>
#include <string>

#include "core/board_detector.h"

namespace calibd {
namespace {

// Where the corners of frame `index` are on average over its exposure (the renderer moves the
// board linearly from the exposure's start pose to its end pose).
std::vector<Eigen::Vector2d> MidExposureCorners(const HandheldSequence& seq, int index) {
  const HandheldFrameTruth& f = seq.frames()[index];
  Pose mid;
  mid.rvec = 0.5 * (f.pose_start.rvec + f.pose_end.rvec);
  mid.tvec_mm = 0.5 * (f.pose_start.tvec_mm + f.pose_end.tvec_mm);
  return TrueCorners(seq.camera(), seq.board(), mid);
}

// RMS over all corners of `data`'s views against the mean truth of each view's frames.
double CornerRms(const HandheldSequence& seq, const CalibrationData& data,
                 const std::vector<std::vector<std::uint64_t>>& frames_per_view) {
  double sq = 0.0;
  size_t n = 0;
  for (size_t v = 0; v < data.views.size(); ++v) {
    std::vector<Eigen::Vector2d> truth(seq.board().NumCorners(), Eigen::Vector2d::Zero());
    for (std::uint64_t id : frames_per_view[v]) {
      const auto c = MidExposureCorners(seq, static_cast<int>(id));
      for (size_t i = 0; i < truth.size(); ++i) truth[i] += c[i] / frames_per_view[v].size();
    }
    const auto& observed = data.views[v].corners_px;
    for (size_t i = 0; i < observed.size(); ++i) sq += (observed[i] - truth[i]).squaredNorm();
    n += observed.size();
  }
  return n ? std::sqrt(sq / n) : 0.0;
}

std::vector<std::vector<std::uint64_t>> FramesOf(const CalibrationData& data) {
  std::vector<std::vector<std::uint64_t>> out;
  for (const auto& v : data.views) out.push_back({std::stoull(v.name)});
  return out;
}

}  // namespace

std::vector<Pose> DistinctPoses(const CameraIntrinsics& camera, const ImageSize& image_size,
                                const BoardSpec& board, ViewGeneratorOptions views, int count,
                                const CaptureSchedulerOptions& scheduler_options, double margin,
                                double margin_squares, std::string* error) {
  const CaptureScheduler describer(board, image_size, scheduler_options);
  // Batches of `count` generated poses, each from its own seed (a batch the generator
  // cannot place is skipped), until `count` distinct ones are found.
  std::vector<Pose> chosen;
  std::vector<ViewDescriptor> described;
  std::string last_error;
  views.num_views = count;
  const std::uint64_t base_seed = views.seed;
  for (int batch = 0; batch < 16; ++batch) {
    views.seed = base_seed + 7919u * static_cast<std::uint64_t>(batch);
    const std::vector<Pose> candidates =
        GenerateViews(camera, image_size, board, views, margin_squares, &last_error);
    for (const Pose& pose : candidates) {
      const ViewDescriptor d = describer.Describe(TrueCorners(camera, board, pose));
      bool near = false;
      for (const ViewDescriptor& c : described) {
        near = near || CaptureScheduler::SamePose(d, c, scheduler_options, margin);
      }
      if (near) continue;
      chosen.push_back(pose);
      described.push_back(d);
      if (static_cast<int>(chosen.size()) == count) return chosen;
    }
  }
  if (error) {
    *error = "no " + std::to_string(count) + " distinct poses found" +
             (last_error.empty() ? "" : " (" + last_error + ")");
  }
  return {};
}
CaptureExperiment RunCaptureExperiment(HandheldSequence& seq,
                                       const CaptureSchedulerOptions& scheduler_options,
                                       const MotionPrefilterOptions& prefilter_options) {
  const BoardSpec& board = seq.board();
  CaptureExperiment out;
  out.scheduler.emplace(board, seq.image_size(), scheduler_options);
  for (CalibrationData* data :
       {&out.every, &out.hand_stillest, &out.hand_middle, &out.hand_stillest_same_holds}) {
    data->image_size = seq.image_size();
    data->board = board;
  }
  MotionPrefilter prefilter(prefilter_options);
  DetectorOptions fast;
  fast.min_search_width_px = 400;
  // Per frame, the corners found (any detector), for picking frames afterwards.
  std::map<int, std::vector<Eigen::Vector2d>> found;
  out.frame_kept.assign(seq.NumFrames(), false);
  out.frame_reason.assign(seq.NumFrames(), RejectReason::kNone);
  auto record = [&](int index, const FrameDecision& d) {
    if (index >= 0 && d.rejected != RejectReason::kNone) out.frame_reason[index] = d.rejected;
    for (const auto& [id, reason] : d.settled) out.frame_reason[id] = reason;
    if (d.kept) out.frame_kept[d.kept->frame_id] = true;
  };
  for (int i = 0; i < seq.NumFrames(); ++i) {
    const HandheldFrameTruth& f = seq.frames()[i];
    const cv::Mat image = seq.Render(i);
    const CaptureFrame frame{static_cast<std::uint64_t>(i), f.timestamp_s, ""};
    BoardDetection d;
    if (prefilter.Changed(image)) {
      ++out.num_prefiltered;
      const HandheldFrameTruth* prev = i > 0 ? &seq.frames()[i - 1] : nullptr;
      if (f.hold >= 0 && prev && prev->hold == f.hold) ++out.num_held_prefiltered;
      record(i, out.scheduler->FeedMoving(frame));
      d = DetectBoard(image, board, fast);
    } else {
      d = DetectBoard(image, board);
      record(i, out.scheduler->Feed(frame, d));
      if (!d.found) d = DetectBoard(image, board, fast);
    }
    if (!d.found) continue;
    found[i] = d.corners_px;
    out.every.views.push_back(
        CalibrationData::FullBoardView(board, std::to_string(i), d.corners_px));
    out.num_every_moving += f.moving;
    out.num_every_defocused += f.defocused;
    out.num_every_smeared += !f.moving && f.motion_px > 0.25;
  }
  record(-1, out.scheduler->Flush());

  // The hand-picked sets, hold by hold.
  std::map<int, std::vector<int>> holds;  // hold -> its frames, in order
  for (const auto& f : seq.frames()) {
    if (f.hold >= 0 && f.in_view) holds[f.hold].push_back(f.index);
  }
  std::set<int> kept_holds;
  for (const auto& v : out.scheduler->kept()) kept_holds.insert(seq.frames()[v.frame_id].hold);
  for (const auto& [hold, frames] : holds) {
    if (seq.frames()[frames.front()].defocused) continue;
    ++out.num_in_focus_holds;
    const int middle = frames[frames.size() / 2];
    int stillest = middle;
    for (int i : frames) {
      const double m = seq.frames()[i].motion_px, best = seq.frames()[stillest].motion_px;
      if (m < best - 1e-12 ||
          (std::abs(m - best) <= 1e-12 && std::abs(i - middle) < std::abs(stillest - middle))) {
        stillest = i;
      }
    }
    std::vector<std::pair<CalibrationData*, int>> picks = {{&out.hand_stillest, stillest},
                                                           {&out.hand_middle, middle}};
    if (kept_holds.count(hold)) picks.emplace_back(&out.hand_stillest_same_holds, stillest);
    for (auto [data, index] : picks) {
      const auto it = found.find(index);
      if (it == found.end()) continue;  // not detected: a person would have had none either
      data->views.push_back(
          CalibrationData::FullBoardView(board, std::to_string(index), it->second));
    }
  }
  std::vector<std::vector<std::uint64_t>> kept_frames;
  for (const auto& v : out.scheduler->kept()) kept_frames.push_back(v.averaged_frame_ids);
  out.kept_corner_rms_px = CornerRms(seq, out.scheduler->ToCalibrationData(), kept_frames);
  out.stillest_corner_rms_px = CornerRms(seq, out.hand_stillest, FramesOf(out.hand_stillest));
  out.middle_corner_rms_px = CornerRms(seq, out.hand_middle, FramesOf(out.hand_middle));
  return out;
}

}  // namespace calibd
