// The capture path per frame at the Manta G-201's resolution (1624 x 1234) on one core
// (cv::setNumThreads(1)): motion prefilter, board detection for the frames that pass, and the
// scheduler. Frames come from a rendered hand-held sequence (6 held poses, 8 frames each, held
// with 0.15 px of hand tremor, some out of focus; 12-frame moves with motion blur, some moves
// out of view).
//
//  - BM_CapturePipelinePerFrame: every frame of the sequence through the pipeline; counters
//    give the per-frame cost distribution (p50/p90/p99/max, ms of thread CPU time, i.e. the
//    cost on one core even on a busy machine) and the fraction of frames over the 33.3 ms
//    budget of 30 fps.
//  - BM_CaptureLive30Fps: the same frames arriving at 30 fps against a one-slot mailbox
//    (latest frame wins): the processor takes the newest frame when it is free, frames
//    overwritten before they were taken are dropped and counted, so nothing queues. A
//    virtual clock is advanced by each frame's measured CPU cost.
//    Arg 0 runs the same without the prefilter (every frame taken is detected), to show
//    frames being dropped rather than queued when detection falls behind.
//  - BM_CaptureRepeatedPoses: the sequence twice, the second pass at poses already kept, with
//    the X-junction fit on every still frame (Arg 0) and only where the scheduler can use it
//    (Arg 1, the daemon's path), side by side.
//  - BM_DetectEveryFrame: detection alone on every frame, no prefilter (what a motion-blurred
//    frame costs the detector).
//  - BM_PrefilterOnly: the motion prefilter per frame.
//  - BM_SchedulerFeedOnly: the scheduler's own cost for the whole sequence's detections.
//  - ChArUco (issue 16) side by side with the chessboard in the same run, Arg 0 = the
//    chessboard sequence above, Arg 1 = a ChArUco one: the default 12x9 board (30 mm squares,
//    22 mm DICT_5X5_1000 markers, the chessboard's 11x8 corners) rendered with the same
//    options at 9 poses of the partial-view set (PartialCharucoPoses: the image centre, the
//    four image corners, the middles of the four edges; the board partly out of the image in
//    all but the first).
//    BM_TargetPipelinePerFrame: every frame as the daemon processes it
//    (daemon/capture_pipeline.cpp): the prefilter, then CaptureScheduler::DetectFor (the
//    chessboard: LocateBoard and the fit only where the scheduler can use it; ChArUco:
//    DetectCharuco, always fitted) and Feed; the per-frame distribution as above, and over the
//    frames the prefilter passed (detected_*: the detector's share).
//    BM_TargetSchedulerFeedOnly: the scheduler alone on the sequence's detections (the
//    chessboard's DetectBoard, ChArUco's BoardDetectionFromCharuco), per frame.
//
//   build-*/bench/capture_scheduler_bench --benchmark_repetitions=3
//   --benchmark_report_aggregates_only
#include <time.h>

#include <algorithm>
#include <functional>
#include <vector>

#include <benchmark/benchmark.h>
#include <opencv2/core.hpp>

#include "core/board_detector.h"
#include "core/capture_scheduler.h"
#include "tools/render/board_renderer.h"
#include "tools/render/handheld_sequence.h"

namespace calibd {
namespace {

// The sequences' options (the chessboard's and the ChArUco one's alike).
HandheldSequenceOptions BenchSequenceOptions() {
  HandheldSequenceOptions o;
  o.num_poses = 6;
  o.views.seed = 15;
  o.seed = 15;
  o.hold_frames = 8;
  o.move_frames = 12;
  o.out_of_view_probability = 0.3;
  o.out_of_view_frames = 4;
  o.render.supersample = 2;
  o.render.edge_samples = 55;
  o.render.num_time_samples = 4;
  o.tremor_px = 0.15;  // a hand's tremor while holding; one hold in six out of focus
  o.defocus_probability = 1.0 / 6.0;
  return o;
}

struct Sequence {
  BoardSpec board;
  ImageSize size = MantaG201ImageSize();
  std::vector<cv::Mat> frames;
  std::vector<HandheldFrameTruth> truth;
  Sequence() {
    cv::setNumThreads(1);
    const HandheldSequenceOptions o = BenchSequenceOptions();
    HandheldSequence seq(MantaG201Camera(), size, board, o);
    cv::setNumThreads(-1);  // render with every core, measure with one
    for (int i = 0; i < seq.NumFrames(); ++i) frames.push_back(seq.Render(i));
    cv::setNumThreads(1);
    truth = seq.frames();
  }
};

const Sequence& GetSequence() {
  static const Sequence s;
  return s;
}

// The ChArUco counterpart: the same rendering, tremor, defocus and moves, the board of 12x9
// squares pushed past the image's corners and edges.
struct CharucoSequence {
  CharucoBoardSpec charuco;
  BoardSpec board = charuco.ChessboardEquivalent();
  ImageSize size = MantaG201ImageSize();
  std::vector<cv::Mat> frames;
  CharucoSequence() {
    HandheldSequenceOptions o = BenchSequenceOptions();
    o.charuco = charuco;
    const std::vector<Pose> set = PartialCharucoPoses(MantaG201Camera(), size, charuco);
    for (int k : {0, 5, 6, 7, 8, 1, 2, 3, 4}) o.poses.push_back(set.at(k));
    o.num_poses = static_cast<int>(o.poses.size());
    HandheldSequence seq(MantaG201Camera(), size, board, o);
    cv::setNumThreads(-1);
    for (int i = 0; i < seq.NumFrames(); ++i) frames.push_back(seq.Render(i));
    cv::setNumThreads(1);
  }
};

const CharucoSequence& GetCharucoSequence() {
  static const CharucoSequence s;
  return s;
}

// The frames, a fresh scheduler and the target's name of range(0): 0 the chessboard, 1 ChArUco.
struct Target {
  const std::vector<cv::Mat>* frames;
  const char* name;
  std::function<CaptureScheduler()> scheduler;
};
Target TargetOf(int64_t which) {
  if (which == 0) {
    const Sequence& s = GetSequence();
    return {&s.frames, "chessboard", [&s] { return CaptureScheduler(s.board, s.size); }};
  }
  const CharucoSequence& s = GetCharucoSequence();
  return {&s.frames, "charuco", [&s] { return CaptureScheduler(s.charuco, s.size); }};
}

// This thread's CPU time, ms: the cost on one core, whatever else the machine runs.
double ThreadCpuMs() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

double Quantile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1) + 0.5))];
}

// One frame through the pipeline; returns its cost in ms of thread CPU time.
// Without a prefilter (nullptr) every frame is detected. `fit_when_needed`: as the daemon
// does, LocateBoard, then the X-junction fit only when the scheduler can use it (counted in
// *fits); otherwise DetectBoard on every frame detected.
// *detected (when given): whether the frame was detected (the prefilter passed it).
double Process(const cv::Mat& image, uint64_t id, double t, MotionPrefilter* prefilter,
               CaptureScheduler* scheduler, const BoardSpec& board, bool fit_when_needed = false,
               int* fits = nullptr, bool* detected = nullptr) {
  const double start = ThreadCpuMs();
  const CaptureFrame frame{id, t, ""};
  const bool moving = prefilter && prefilter->Changed(image);
  if (detected) *detected = !moving;
  if (moving) {
    scheduler->FeedMoving(frame);
  } else if (!fit_when_needed) {
    const BoardDetection d = DetectBoard(image, board);
    if (fits && d.found) ++*fits;
    scheduler->Feed(frame, d);
  } else {
    const BoardDetection d = scheduler->DetectFor(frame, image);
    if (fits && d.found && !d.located_only) ++*fits;
    scheduler->Feed(frame, d);
  }
  return ThreadCpuMs() - start;
}

void Distribution(benchmark::State& state, const std::vector<double>& ms) {
  state.counters["p50_ms"] = Quantile(ms, 0.5);
  state.counters["p90_ms"] = Quantile(ms, 0.9);
  state.counters["p99_ms"] = Quantile(ms, 0.99);
  state.counters["max_ms"] = *std::max_element(ms.begin(), ms.end());
  double sum = 0;
  int over = 0;
  for (double m : ms) {
    sum += m;
    over += m > 1000.0 / 30.0;
  }
  state.counters["mean_ms"] = sum / ms.size();
  state.counters["over_33ms_frac"] = static_cast<double>(over) / ms.size();
}

void BM_CapturePipelinePerFrame(benchmark::State& state) {
  const Sequence& s = GetSequence();
  cv::setNumThreads(1);
  std::vector<double> ms;
  size_t kept = 0;
  for (auto _ : state) {
    MotionPrefilter prefilter;
    CaptureScheduler scheduler(s.board, s.size);
    for (size_t i = 0; i < s.frames.size(); ++i) {
      ms.push_back(Process(s.frames[i], i, i / 30.0, &prefilter, &scheduler, s.board));
    }
    kept = scheduler.kept().size();
  }
  Distribution(state, ms);
  state.counters["frames"] = static_cast<double>(s.frames.size());
  state.counters["kept"] = static_cast<double>(kept);
  state.SetItemsProcessed(static_cast<int64_t>(ms.size()));
}
BENCHMARK(BM_CapturePipelinePerFrame)->Unit(benchmark::kMillisecond)->Iterations(1);

// The sequence played twice in a row (the second pass holds only poses already kept, as a
// line that keeps capturing does), every frame through the prefilter; range(0) = 0: every
// frame detected with DetectBoard (the fit on every still frame), 1: the fit only where the
// scheduler can use it (the daemon's path). Counters for the second pass alone (pass2_*) and
// the fits done over both.
void BM_CaptureRepeatedPoses(benchmark::State& state) {
  const Sequence& s = GetSequence();
  cv::setNumThreads(1);
  const bool fit_when_needed = state.range(0) == 1;
  std::vector<double> ms, second;
  size_t kept = 0;
  int fits = 0;
  for (auto _ : state) {
    MotionPrefilter prefilter;
    CaptureScheduler scheduler(s.board, s.size);
    const size_t n = s.frames.size();
    for (size_t i = 0; i < 2 * n; ++i) {
      const double cost = Process(s.frames[i % n], i, i / 30.0, &prefilter, &scheduler, s.board,
                                  fit_when_needed, &fits);
      ms.push_back(cost);
      if (i >= n) second.push_back(cost);
    }
    kept = scheduler.kept().size();
  }
  Distribution(state, ms);
  double sum2 = 0;
  for (double m : second) sum2 += m;
  state.counters["pass2_mean_ms"] = sum2 / second.size();
  state.counters["pass2_p99_ms"] = Quantile(second, 0.99);
  state.counters["fits"] = fits;
  state.counters["kept"] = static_cast<double>(kept);
  state.SetItemsProcessed(static_cast<int64_t>(ms.size()));
}
BENCHMARK(BM_CaptureRepeatedPoses)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->Iterations(1);

// range(0) = 1: with the motion prefilter; 0: detection on every frame taken.
void BM_CaptureLive30Fps(benchmark::State& state) {
  const Sequence& s = GetSequence();
  const bool use_prefilter = state.range(0) != 0;
  cv::setNumThreads(1);
  const double interval_ms = 1000.0 / 30.0;
  int dropped = 0, processed = 0;
  size_t kept = 0;
  std::vector<double> ms;
  for (auto _ : state) {
    MotionPrefilter prefilter;
    CaptureScheduler scheduler(s.board, s.size);
    double now_ms = 0;  // virtual clock
    size_t next = 0;    // next frame not yet taken
    while (next < s.frames.size()) {
      // Frames that arrived while busy: only the newest is taken, the others were overwritten.
      const size_t arrived = static_cast<size_t>(now_ms / interval_ms);  // last arrived index
      size_t take = next;
      if (arrived > next) {
        take = std::min(arrived, s.frames.size() - 1);
        dropped += static_cast<int>(take - next);
      }
      now_ms = std::max(now_ms, take * interval_ms);
      const double cost = Process(s.frames[take], take, take / 30.0,
                                  use_prefilter ? &prefilter : nullptr, &scheduler, s.board);
      ms.push_back(cost);
      now_ms += cost;
      ++processed;
      next = take + 1;
    }
    kept = scheduler.kept().size();
  }
  Distribution(state, ms);
  state.counters["frames"] = static_cast<double>(s.frames.size());
  state.counters["processed"] = processed;
  state.counters["dropped"] = dropped;
  state.counters["kept"] = static_cast<double>(kept);
}
BENCHMARK(BM_CaptureLive30Fps)->Arg(1)->Arg(0)->Unit(benchmark::kMillisecond)->Iterations(1);

void BM_DetectEveryFrame(benchmark::State& state) {
  const Sequence& s = GetSequence();
  cv::setNumThreads(1);
  std::vector<double> ms;
  for (auto _ : state) {
    for (const auto& f : s.frames) {
      const double start = ThreadCpuMs();
      benchmark::DoNotOptimize(DetectBoard(f, s.board));
      ms.push_back(ThreadCpuMs() - start);
    }
  }
  Distribution(state, ms);
}
BENCHMARK(BM_DetectEveryFrame)->Unit(benchmark::kMillisecond)->Iterations(1);

void BM_PrefilterOnly(benchmark::State& state) {
  const Sequence& s = GetSequence();
  cv::setNumThreads(1);
  MotionPrefilter prefilter;
  size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(prefilter.Changed(s.frames[i]));
    i = (i + 1) % s.frames.size();
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_PrefilterOnly)->Unit(benchmark::kMicrosecond);

void BM_SchedulerFeedOnly(benchmark::State& state) {
  const Sequence& s = GetSequence();
  std::vector<BoardDetection> detections;
  for (const auto& f : s.frames) detections.push_back(DetectBoard(f, s.board));
  for (auto _ : state) {
    CaptureScheduler scheduler(s.board, s.size);
    for (size_t i = 0; i < detections.size(); ++i) {
      benchmark::DoNotOptimize(scheduler.Feed({i, i / 30.0, ""}, detections[i]));
    }
  }
  state.SetItemsProcessed(state.iterations() * static_cast<int64_t>(detections.size()));
}
BENCHMARK(BM_SchedulerFeedOnly)->Unit(benchmark::kMicrosecond);

void BM_TargetPipelinePerFrame(benchmark::State& state) {
  const Target t = TargetOf(state.range(0));
  cv::setNumThreads(1);
  std::vector<double> ms, detected_ms;
  size_t kept = 0, partial = 0;
  for (auto _ : state) {
    MotionPrefilter prefilter;
    CaptureScheduler scheduler = t.scheduler();
    for (size_t i = 0; i < t.frames->size(); ++i) {
      bool detected = false;
      ms.push_back(Process((*t.frames)[i], i, i / 30.0, &prefilter, &scheduler, scheduler.board(),
                           /*fit_when_needed=*/true, nullptr, &detected));
      if (detected) detected_ms.push_back(ms.back());
    }
    kept = scheduler.kept().size();
    partial = 0;
    for (const auto& v : scheduler.kept()) {
      partial += !v.corner_ids.empty() &&
                 v.corner_ids.size() < static_cast<size_t>(scheduler.board().NumCorners());
    }
  }
  Distribution(state, ms);
  // The frames the prefilter passed (still, or a slow move): the detector's share.
  double detected_sum = 0;
  for (double m : detected_ms) detected_sum += m;
  state.counters["detected_frac"] = static_cast<double>(detected_ms.size()) / ms.size();
  state.counters["detected_mean_ms"] = detected_sum / detected_ms.size();
  state.counters["detected_p99_ms"] = Quantile(detected_ms, 0.99);
  state.SetLabel(t.name);
  state.counters["frames"] = static_cast<double>(t.frames->size());
  state.counters["kept"] = static_cast<double>(kept);
  state.counters["partial"] = static_cast<double>(partial);
  state.SetItemsProcessed(static_cast<int64_t>(ms.size()));
}
BENCHMARK(BM_TargetPipelinePerFrame)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->Iterations(1);

void BM_TargetSchedulerFeedOnly(benchmark::State& state) {
  const Target t = TargetOf(state.range(0));
  cv::setNumThreads(1);
  std::vector<BoardDetection> detections;
  {
    const CaptureScheduler s = t.scheduler();
    for (size_t i = 0; i < t.frames->size(); ++i) {
      // The detection the daemon feeds: the fitted one (DetectFor's chessboard path may stop
      // at LocateBoard, which depends on what was kept before).
      detections.push_back(s.charuco() ? s.DetectFor({i, i / 30.0, ""}, (*t.frames)[i])
                                       : DetectBoard((*t.frames)[i], s.board()));
    }
  }
  for (auto _ : state) {
    CaptureScheduler scheduler = t.scheduler();
    for (size_t i = 0; i < detections.size(); ++i) {
      benchmark::DoNotOptimize(scheduler.Feed({i, i / 30.0, ""}, detections[i]));
    }
  }
  state.SetLabel(t.name);
  state.SetItemsProcessed(state.iterations() * static_cast<int64_t>(detections.size()));
}
BENCHMARK(BM_TargetSchedulerFeedOnly)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace calibd

BENCHMARK_MAIN();
