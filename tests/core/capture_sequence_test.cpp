// Rendered hand-held sequences (tools/render/handheld_sequence.h) through the daemon's
// capture path: the sequence renderer's own ground truth, and issue 4's end-to-end properties
// of the capture scheduler. Each sequence is its own test case (so CTest runs them side by
// side); the claim over the three sequences reads their figures from the test data cache
// (tests/support/test_data_cache.h), where the case that rendered a sequence left them.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/calibration.h"
#include "core/capture_scheduler.h"
#include "core/model_comparison.h"
#include "tests/support/test_data_cache.h"
#include "tools/render/board_renderer.h"
#include "tools/render/capture_experiment.h"
#include "tools/render/handheld_sequence.h"

namespace calibd {
namespace {

// --- Rendered hand-held sequences -------------------------------------------------------

// The seed camera at half resolution (812 x 617): the same optics per image fraction, a
// quarter of the pixels, so a test sequence renders in seconds.
CameraIntrinsics HalfManta() {
  CameraIntrinsics c = MantaG201Camera();
  c.fx_px /= 2;
  c.fy_px /= 2;
  c.cx_px = (c.cx_px + 0.5) / 2 - 0.5;
  c.cy_px = (c.cy_px + 0.5) / 2 - 0.5;
  return c;
}
ImageSize HalfMantaSize() { return {812, 617}; }

HandheldSequenceOptions TestSequenceOptions(int num_poses, std::uint64_t seed) {
  HandheldSequenceOptions o;
  o.num_poses = num_poses;
  o.views.seed = seed;
  o.seed = seed;
  o.hold_frames = 7;
  o.move_frames = 10;
  o.out_of_view_probability = 0.25;
  o.out_of_view_frames = 3;
  o.render.seed = seed;
  // Cheaper pixels than the defaults (the corner positions stay unbiased at this level).
  o.render.supersample = 2;
  o.render.edge_samples = 55;
  o.render.num_time_samples = 4;
  return o;
}

TEST(HandheldSequence, GroundTruthDescribesHoldsMovesAndAbsences) {
  const BoardSpec board;
  HandheldSequenceOptions o = TestSequenceOptions(6, 3);
  o.out_of_view_probability = 1.0;  // every transition leaves the image
  HandheldSequence seq(HalfManta(), HalfMantaSize(), board, o);
  ASSERT_TRUE(seq.error().empty()) << seq.error();
  ASSERT_EQ(seq.poses().size(), 6u);
  EXPECT_EQ(seq.NumFrames(), 6 * 7 + 5 * (10 + 3 + 10));
  std::vector<int> held(6, 0);
  int away = 0;
  for (const auto& f : seq.frames()) {
    EXPECT_DOUBLE_EQ(f.timestamp_s, f.index / 30.0);
    if (f.hold >= 0) {
      ++held[f.hold];
      EXPECT_FALSE(f.moving);
      EXPECT_TRUE(f.in_view);
      EXPECT_EQ(f.motion_px, 0.0);
    } else if (f.moving) {
      EXPECT_GT(f.motion_px, 0.0);
    } else {
      EXPECT_FALSE(f.in_view);
      ++away;
    }
  }
  for (int h : held) EXPECT_EQ(h, 7);
  EXPECT_EQ(away, 5 * 3);
  // Held frames differ by noise only; a moving frame is smeared.
  const cv::Mat a = seq.Render(0), b = seq.Render(1);
  EXPECT_GT(cv::norm(a, b, cv::NORM_INF), 0);
  EXPECT_LT(cv::norm(a, b, cv::NORM_L2) / std::sqrt(a.total()), 4.0);
  EXPECT_EQ(seq.Render(0).size(), cv::Size(812, 617));
  HandheldSequenceOptions bad = o;
  bad.hold_frames = 0;
  bad.exposure_fraction = 0;
  HandheldSequence invalid(HalfManta(), HalfMantaSize(), board, bad);
  EXPECT_EQ(invalid.NumFrames(), 0);
  EXPECT_EQ(invalid.error(),
            "handheld.hold_frames = 0: must be >= 1; handheld.exposure_fraction = 0: must be in "
            "(0, 1]");
}

TEST(HandheldSequence, TremorShakesHeldFramesAndDefocusBlursWholeHolds) {
  const BoardSpec board;
  HandheldSequenceOptions o = TestSequenceOptions(6, 3);
  o.tremor_px = 0.3;
  o.defocus_probability = 0.5;
  HandheldSequence seq(HalfManta(), HalfMantaSize(), board, o);
  ASSERT_TRUE(seq.error().empty()) << seq.error();
  // Held frames are shaken (not `moving`: the board is not travelling), by about the tremor's
  // speed: amplitude 0.3 px at 6.3-11.7 Hz over a 1/60 s exposure smears up to ~0.5 px.
  double largest = 0.0;
  int held = 0, defocused_holds = 0;
  std::set<int> holds;
  for (const auto& f : seq.frames()) {
    if (f.hold < 0) continue;
    ++held;
    EXPECT_FALSE(f.moving);
    EXPECT_GT(f.motion_px, 0.0);
    largest = std::max(largest, f.motion_px);
    if (holds.insert(f.hold).second && f.defocused) ++defocused_holds;
    EXPECT_NEAR(f.blur_sigma_px, f.defocused ? std::hypot(0.8, 2.5) : 0.8, 1e-12);
  }
  EXPECT_EQ(held, 6 * 7);
  EXPECT_GT(largest, 0.15);
  EXPECT_LT(largest, 0.6);
  EXPECT_GT(defocused_holds, 0);
  EXPECT_LT(defocused_holds, 6);
  // Two frames of one hold differ by more than their noise: the board moved.
  const int first = [&] {
    for (const auto& f : seq.frames())
      if (f.hold == 0) return f.index;
    return -1;
  }();
  const cv::Mat a = seq.Render(first + 1), b = seq.Render(first + 3);
  HandheldSequenceOptions still = TestSequenceOptions(6, 3);
  HandheldSequence calm(HalfManta(), HalfMantaSize(), board, still);
  const cv::Mat c = calm.Render(first + 1), d = calm.Render(first + 3);
  EXPECT_GT(cv::norm(a, b, cv::NORM_L2), 1.2 * cv::norm(c, d, cv::NORM_L2));

  HandheldSequenceOptions bad = o;
  bad.tremor_px = -1;
  bad.defocus_sigma_px = 0;
  EXPECT_EQ(HandheldSequence(HalfManta(), HalfMantaSize(), board, bad).error(),
            "handheld.tremor_px = -1: must be >= 0; handheld.defocus_sigma_px = 0: must be > 0");
}

// Issue 4's end-to-end properties, on rendered hand-held sequences: distinct poses (as an
// operator following the guidance shows them: DistinctPoses), held with hand tremor, some
// holds out of focus, motion-blurred moves, some moves out of view. The frames go through the
// daemon's capture path (motion prefilter, detection, scheduler: RunCaptureExperiment).
// bench/capture_accuracy_bench runs the same over more sequences (README: figures).

// What one sequence's calibrations achieve against the true camera, rms px over the image.
struct SequenceFigures {
  double kept_px = 0.0;      // the scheduler's kept views
  double stillest_px = 0.0;  // the best single frame per pose, by the ground truth
  double middle_px = 0.0;    // the middle frame of each hold
  double every_px = 0.0;     // every detected frame
};

// Renders sequence `seed`, checks the per-sequence properties, and returns its figures.
SequenceFigures CheckSequence(std::uint64_t seed) {
  SCOPED_TRACE("sequence seed " + std::to_string(seed));
  SequenceFigures figures;
  const BoardSpec board;
  const CameraIntrinsics truth = HalfManta();
  const ImageSize size = HalfMantaSize();
  CalibrationOptions lm;  // what a view set is worth on its own: plain LM, no outlier rejection
  lm.method = CalibrationMethod::kLm;
  lm.outliers.enabled = false;
  // Only the intrinsics are compared: the uncertainty and the held-out validation (about one
  // LM refit per view, after the fit) would not change them. (Every frame fitted with outlier
  // rejection is bench/capture_accuracy_bench's figure, over 12 sequences: up to 35 s for one
  // of these sequences' 97 views, too long for a test that asserts nothing of it.)
  lm.estimate_uncertainty = false;
  lm.validate = false;
  auto error_px = [&](const CalibrationData& data) {
    const CalibrationResult r = Calibrate(data, lm);
    EXPECT_TRUE(r.usable) << r.error;
    return CompareProjections(r.intrinsics, truth, size).rms_px;
  };
  [&] {
    HandheldSequenceOptions o = TestSequenceOptions(10, seed);
    o.tremor_px = 0.15;
    o.defocus_probability = 0.15;  // as bench/capture_accuracy_bench: its seeds 1-3
    std::string error;
    o.poses = DistinctPoses(truth, size, board, o.views, 10, CaptureSchedulerOptions(), 1.3,
                            o.render.margin_squares, &error);
    ASSERT_EQ(o.poses.size(), 10u) << error;
    HandheldSequence seq(truth, size, board, o);
    ASSERT_TRUE(seq.error().empty()) << seq.error();
    const CaptureExperiment e = RunCaptureExperiment(seq);
    const CaptureScheduler& scheduler = *e.scheduler;

    // The prefilter skips the moves and never a held frame (tremor included).
    EXPECT_EQ(e.num_held_prefiltered, 0);
    EXPECT_GT(e.num_prefiltered, seq.NumFrames() / 4);
    // The sequence tests every gate: moving and out-of-focus frames are detected, and shaken.
    EXPECT_GT(e.num_every_moving, 5);
    EXPECT_GT(e.num_every_defocused, 0);
    EXPECT_LT(e.num_in_focus_holds, 10);

    // No moving, shaken, defocused or out-of-view frame kept; one view per in-focus pose.
    // A still board moves < max_motion_px_per_frame (0.5 px) per frame interval, so < 0.25 px
    // during a half-frame exposure at the same speed; a hand's tremor is not steady, and the
    // scheduler sees frame-to-frame motion, not the smear: allowed 0.3 px.
    std::set<int> holds;
    for (const auto& v : scheduler.kept()) {
      const HandheldFrameTruth& f = seq.frames()[v.frame_id];
      EXPECT_FALSE(f.moving) << "frame " << v.frame_id << " moves " << f.motion_px << " px";
      EXPECT_LE(f.motion_px, 0.3) << "frame " << v.frame_id;
      EXPECT_FALSE(f.defocused) << "frame " << v.frame_id;
      EXPECT_TRUE(f.in_view);
      ASSERT_GE(f.hold, 0);
      EXPECT_TRUE(holds.insert(f.hold).second) << "hold " << f.hold << " kept twice";
      EXPECT_GE(v.sharpness_per_px, CaptureSchedulerOptions().min_sharpness_per_px);
    }
    EXPECT_EQ(static_cast<int>(scheduler.kept().size()), e.num_in_focus_holds);
    int defocused_holds = 10 - e.num_in_focus_holds;
    EXPECT_GE(scheduler.rejected().at(RejectReason::kBlurred), defocused_holds);
    int total = static_cast<int>(scheduler.kept().size());
    for (const auto& [reason, n] : scheduler.rejected()) total += n;
    EXPECT_EQ(total, seq.NumFrames());

    // Corners: the kept views (each the mean of its still window's sharp frames) are closer
    // to the truth than any single frame a person could pick (bench: 0.0064 against 0.0108 px,
    // median of 12 sequences; the rest is a per-pose error that averaging cannot remove).
    EXPECT_EQ(e.hand_stillest.views.size(), scheduler.kept().size());
    EXPECT_LT(e.kept_corner_rms_px, 0.8 * e.stillest_corner_rms_px);
    EXPECT_LT(e.kept_corner_rms_px, 0.8 * e.middle_corner_rms_px);

    // The calibration against the true camera over the whole image, against the best single
    // frame per pose (the least smeared, by the ground truth), the middle frame of each hold,
    // and every detected frame.
    const double kept_px = error_px(scheduler.ToCalibrationData());
    const double stillest_px = error_px(e.hand_stillest);
    const double middle_px = error_px(e.hand_middle);
    const double every_px = error_px(e.every);
    std::printf(
        "seed %d, corners vs truth (rms px): kept %.4f, stillest %.4f, middle %.4f; projection "
        "difference vs truth (rms px): kept %zu views %.4f; hand-picked %zu views: stillest "
        "%.4f, middle %.4f; every detected frame (%zu views, %d moving, %d defocused) %.4f\n",
        static_cast<int>(seed), e.kept_corner_rms_px, e.stillest_corner_rms_px,
        e.middle_corner_rms_px, scheduler.kept().size(), kept_px, e.hand_stillest.views.size(),
        stillest_px, middle_px, e.every.views.size(), e.num_every_moving, e.num_every_defocused,
        every_px);
    // With 6-10 views a calibration's error varies by 2-4x with the noise draw alone, so one
    // sequence cannot rank two sets of the same poses: per sequence only a loose bound, the
    // claim is over the sequences (below).
    EXPECT_LT(kept_px, 2.5 * stillest_px);
    EXPECT_LT(kept_px, every_px);
    figures = {kept_px, stillest_px, middle_px, every_px};
  }();
  return figures;
}

// The figures of sequence `seed`: rendered and checked by the first test case of this build
// that asks (the others wait for it and read them). Empty when that case failed its checks.
std::optional<SequenceFigures> FiguresOf(std::uint64_t seed) {
  const std::filesystem::path dir = testing::CachedTestData(
      "capture_sequence_seed" + std::to_string(seed), [&](const std::filesystem::path& out) {
        const SequenceFigures f = CheckSequence(seed);
        if (::testing::Test::HasFailure()) return;  // no figures: readers fail too
        std::ofstream(out / "figures.json") << nlohmann::json{
            {"kept_px", f.kept_px},
            {"stillest_px", f.stillest_px},
            {"middle_px", f.middle_px},
            {"every_px", f.every_px}}.dump();
      });
  std::ifstream in(dir / "figures.json");
  if (dir.empty() || !in) return std::nullopt;
  const nlohmann::json j = nlohmann::json::parse(in, nullptr, /*allow_exceptions=*/false);
  if (!j.is_object()) return std::nullopt;
  return SequenceFigures{j.value("kept_px", 0.0), j.value("stillest_px", 0.0),
                         j.value("middle_px", 0.0), j.value("every_px", 0.0)};
}

TEST(CaptureSchedulerOnRenderedSequence, Sequence1KeepsOneStillSharpViewPerPose) {
  EXPECT_TRUE(FiguresOf(1)) << "sequence 1 failed its checks";
}
TEST(CaptureSchedulerOnRenderedSequence, Sequence2KeepsOneStillSharpViewPerPose) {
  EXPECT_TRUE(FiguresOf(2)) << "sequence 2 failed its checks";
}
TEST(CaptureSchedulerOnRenderedSequence, Sequence3KeepsOneStillSharpViewPerPose) {
  EXPECT_TRUE(FiguresOf(3)) << "sequence 3 failed its checks";
}

// Over the three sequences (each rendered by its own case above, or here if this case runs
// first): the kept views calibrate better.
TEST(CaptureSchedulerOnRenderedSequence, KeptViewsCalibrateBetterOverTheSequences) {
  double log_every_over_kept = 0.0, log_kept_over_stillest = 0.0, log_kept_over_middle = 0.0;
  const std::vector<std::uint64_t> seeds = {1, 2, 3};
  for (const std::uint64_t seed : seeds) {
    const std::optional<SequenceFigures> f = FiguresOf(seed);
    ASSERT_TRUE(f) << "sequence " << seed << " failed its checks";
    log_kept_over_stillest += std::log(f->kept_px / f->stillest_px);
    log_kept_over_middle += std::log(f->kept_px / f->middle_px);
    log_every_over_kept += std::log(f->every_px / f->kept_px);
  }
  // At least as accurate as one hand-picked frame per pose, in the geometric mean over the
  // sequences (bench/capture_accuracy_bench over 12 sequences: kept / stillest median 0.86,
  // 0.15-2.16; kept beats the middle frame in 11 of 12).
  EXPECT_LE(std::exp(log_kept_over_stillest / seeds.size()), 1.0);
  EXPECT_LE(std::exp(log_kept_over_middle / seeds.size()), 1.0);
  // Far better than every detected frame (fitted as it comes, without outlier rejection): a
  // factor of 4 or more in the geometric mean (bench: median 6.2, 2.7-67 between sequences:
  // it depends on how badly the few detections of a moving board land).
  EXPECT_GT(std::exp(log_every_over_kept / seeds.size()), 4.0);
}

}  // namespace
}  // namespace calibd
