#include "core/uncertainty.h"

#include <gtest/gtest.h>

#include <cstdio>

#include "core/zhang.h"
#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

// Over many independent data sets from one true camera, the reported standard deviations
// must be calibrated: the truth inside 1 sigma ~68% of the time, inside 3 sigma ~99.7%.
TEST(Uncertainty, ReportedSigmasAreCalibratedOverManyDataSets) {
  const CameraIntrinsics truth = testing::SeedCamera();
  const BoardSpec board;
  const auto poses = testing::SyntheticPoses(truth, testing::MantaSize(), board, 12, 21);
  const IntrinsicsMask mask = IntrinsicsMask::Standard8();
  const auto free = mask.FreeIndices();
  const auto t = truth.ToArray();
  constexpr int kSets = 150;
  int within1 = 0, within3 = 0, total = 0;
  double sigma_sum = 0.0;
  for (int s = 0; s < kSets; ++s) {
    const CalibrationData data =
        testing::SyntheticData(truth, testing::MantaSize(), board, poses, 0.15, 1000 + s);
    const ZhangResult z = ZhangInitialEstimate(data, {});
    ASSERT_TRUE(z.ok);
    CameraIntrinsics c = z.intrinsics;
    std::vector<Pose> p = z.poses;
    ASSERT_TRUE(RefineLm(data, mask, {}, &c, &p).usable);
    const CalibrationUncertainty u = EstimateUncertainty(data, mask, c, p);
    ASSERT_TRUE(u.ok) << u.error;
    sigma_sum += u.residual_sigma_px;
    const auto est = c.ToArray();
    for (size_t f = 0; f < free.size(); ++f) {
      const double z_score = std::abs(est[free[f]] - t[free[f]]) / u.std[f];
      within1 += z_score <= 1.0;
      within3 += z_score <= 3.0;
      ++total;
    }
  }
  const double f1 = static_cast<double>(within1) / total, f3 = static_cast<double>(within3) / total;
  std::printf(
      "[ measured ] %d data sets x 8 parameters: within 1 sigma %.3f, within 3 sigma %.4f, "
      "mean estimated noise %.4f px (true 0.15)\n",
      kSets, f1, f3, sigma_sum / kSets);
  // 1200 draws: the binomial standard error of 0.68 is 0.013.
  EXPECT_NEAR(f1, 0.683, 0.05);
  EXPECT_GE(f3, 0.985);
  EXPECT_NEAR(sigma_sum / kSets, 0.15, 0.005);
}

TEST(Uncertainty, ProjectionUncertaintyGrowsTowardsTheCornersAndShrinksWithMoreViews) {
  const CameraIntrinsics truth = testing::SeedCamera();
  const BoardSpec board;
  auto run = [&](int num_views) {
    const auto poses = testing::SyntheticPoses(truth, testing::MantaSize(), board, num_views, 4);
    const CalibrationData data =
        testing::SyntheticData(truth, testing::MantaSize(), board, poses, 0.1, 3);
    const ZhangResult z = ZhangInitialEstimate(data, {});
    CameraIntrinsics c = z.intrinsics;
    std::vector<Pose> p = z.poses;
    RefineLm(data, IntrinsicsMask::Standard8(), {}, &c, &p);
    return EstimateUncertainty(data, IntrinsicsMask::Standard8(), c, p);
  };
  const CalibrationUncertainty few = run(5), many = run(20);
  ASSERT_TRUE(few.ok && many.ok);
  EXPECT_EQ(few.projection_std_px.size(), 9u * 7u);
  EXPECT_GT(few.projection_std_max_px, few.projection_std_center_px);
  EXPECT_LT(many.projection_std_mean_px, few.projection_std_mean_px);
  EXPECT_LT(many.StdOf("fx"), few.StdOf("fx"));
  EXPECT_EQ(few.StdOf("skew"), 0.0);  // not estimated
  const nlohmann::json j = few;
  EXPECT_TRUE(j["std"].contains("k3"));
  EXPECT_DOUBLE_EQ(j["std"]["fx"].get<double>(), few.StdOf("fx"));
}

TEST(Uncertainty, TooFewCornersIsReportedNotComputed) {
  const CameraIntrinsics truth = testing::SeedCamera();
  const BoardSpec board;
  const auto poses = testing::SyntheticPoses(truth, testing::MantaSize(), board, 1, 4);
  CalibrationData data = testing::SyntheticData(truth, testing::MantaSize(), board, poses, 0.1, 3);
  // Four corners of one view: 8 residuals for 8 intrinsics + 6 pose parameters.
  data.views[0].p_in_board.resize(4);
  data.views[0].corners_px.resize(4);
  const CalibrationUncertainty u =
      EstimateUncertainty(data, IntrinsicsMask::Standard8(), truth, poses);
  EXPECT_FALSE(u.ok);
  EXPECT_EQ(u.error, "no degrees of freedom left: 4 corners for 14 parameters");
}

}  // namespace
}  // namespace calibd
