#include "core/validation.h"

#include <gtest/gtest.h>

#include <cstdio>

#include "core/zhang.h"
#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

struct Fit {
  CalibrationData data;
  CameraIntrinsics intrinsics;
  std::vector<Pose> poses;
};

Fit FitSynthetic(int num_views, unsigned seed, double noise_px) {
  Fit f;
  const BoardSpec board;
  const auto poses =
      testing::SyntheticPoses(testing::SeedCamera(), testing::MantaSize(), board, num_views, seed);
  f.data = testing::SyntheticData(testing::SeedCamera(), testing::MantaSize(), board, poses,
                                  noise_px, seed + 100);
  const ZhangResult z = ZhangInitialEstimate(f.data, {});
  f.intrinsics = z.intrinsics;
  f.poses = z.poses;
  RefineLm(f.data, IntrinsicsMask::Standard8(), {}, &f.intrinsics, &f.poses);
  return f;
}

TEST(Validation, HeldOutErrorIsCloseToTrainingOnGoodData) {
  const Fit f = FitSynthetic(15, 11, 0.1);
  const ValidationResult v =
      ValidateCalibration(f.data, IntrinsicsMask::Standard8(), f.intrinsics, f.poses);
  ASSERT_TRUE(v.ok) << v.error;
  std::printf(
      "[ measured ] training %.4f px, held-out %.4f px (x%.3f), split-half %.4f px vs "
      "predicted %.4f px (ratio %.2f)\n",
      v.training_rms_px, v.held_out_rms_px, v.held_out_rms_px / v.training_rms_px,
      v.split_half_difference_px, v.split_half_predicted_px, v.split_half_ratio);
  ASSERT_EQ(v.views.size(), 15u);
  EXPECT_GE(v.held_out_rms_px, v.training_rms_px);
  EXPECT_LE(v.held_out_rms_px, 1.2 * v.training_rms_px);
  EXPECT_TRUE(v.split_half_run);
  EXPECT_GT(v.split_half_predicted_px, 0.0);
}

TEST(Validation, AViewFromAnotherCameraStandsOutWhenHeldOut) {
  Fit f = FitSynthetic(12, 12, 0.1);
  // Replace view 4 by what a camera with other distortion and principal point saw at the same
  // pose (a focal change alone would mostly be absorbed by the view's distance).
  CameraIntrinsics other = testing::SeedCamera();
  other.k1 = -0.02;
  other.cx_px += 8.0;
  for (int k = 0; k < f.data.views[4].NumPoints(); ++k) {
    f.data.views[4].corners_px[k] =
        ProjectBoardPoint(other, f.poses[4], f.data.views[4].p_in_board[k]);
  }
  RefineLm(f.data, IntrinsicsMask::Standard8(), {}, &f.intrinsics, &f.poses);
  const ValidationResult v =
      ValidateCalibration(f.data, IntrinsicsMask::Standard8(), f.intrinsics, f.poses);
  ASSERT_TRUE(v.ok) << v.error;
  int worst = 0;
  for (int i = 1; i < static_cast<int>(v.views.size()); ++i) {
    if (v.views[i].rms_px > v.views[worst].rms_px) worst = i;
  }
  std::printf("[ measured ] bad view held out: %.4f px; training RMS %.4f px, held-out %.4f px\n",
              v.views[4].rms_px, v.training_rms_px, v.held_out_rms_px);
  EXPECT_EQ(worst, 4);
  EXPECT_GT(v.views[4].rms_px, 3.0 * v.views[0].rms_px);
  EXPECT_GT(v.held_out_rms_px, v.training_rms_px);
}

// The split-half prediction is calibrated: over many data sets the measured difference is
// about what the halves' uncertainties predict (one set alone varies a lot: a difference is
// dominated by one or two poorly determined directions).
TEST(Validation, SplitHalfPredictionIsCalibratedOverManyDataSets) {
  double sum2 = 0.0;
  constexpr int kSets = 20;
  for (int s = 1; s <= kSets; ++s) {
    const Fit f = FitSynthetic(16, s, 0.1);
    ValidationOptions o;
    o.num_samples = 32;
    const ValidationResult v =
        ValidateCalibration(f.data, IntrinsicsMask::Standard8(), f.intrinsics, f.poses, o);
    ASSERT_TRUE(v.ok) << v.error;
    sum2 += v.split_half_ratio * v.split_half_ratio;
  }
  const double rms_ratio = std::sqrt(sum2 / kSets);
  std::printf("[ measured ] split-half measured / predicted over %d data sets: RMS ratio %.3f\n",
              kSets, rms_ratio);
  EXPECT_GT(rms_ratio, 0.6);
  EXPECT_LT(rms_ratio, 1.5);
}

TEST(Validation, TooFewViewsIsAnError) {
  const Fit f = FitSynthetic(1, 3, 0.1);
  const ValidationResult v =
      ValidateCalibration(f.data, IntrinsicsMask::Standard8(), f.intrinsics, f.poses);
  EXPECT_FALSE(v.ok);
  EXPECT_EQ(v.error, "held-out validation needs at least 2 views, got 1");
}

}  // namespace
}  // namespace calibd
