#include "core/reprojection_evaluator.h"

#include <gtest/gtest.h>

#include "core/levenberg_marquardt.h"
#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

struct Fixture {
  CalibrationData data;
  CameraIntrinsics truth = testing::SeedCamera();
  std::vector<Pose> poses;
  Fixture() {
    const BoardSpec board;
    poses = testing::SyntheticPoses(truth, testing::MantaSize(), board, 6, 5);
    data = testing::SyntheticData(truth, testing::MantaSize(), board, poses, 0.2, 9);
    truth.skew_px = 0.2;  // exercise every term
    truth.k3 = 0.01;
  }
};

TEST(ReprojectionEvaluator, FixedPosesEqualsTheModelsOwnProjection) {
  Fixture f;
  ReprojectionEvaluator e;
  e.Linearize(f.data, f.truth, f.poses, ReprojectionEvaluator::Mode::kFixedPoses);
  EXPECT_EQ(e.NumPoints(), f.data.NumPoints());
  auto p = f.truth.ToArray();
  p[CameraIntrinsics::kFx] += 3.0;
  p[CameraIntrinsics::kP2] = 1e-3;
  const double expected =
      TotalSse(f.data, CameraIntrinsics::FromArray(f.truth.model, p.data()), f.poses);
  EXPECT_NEAR(e.Sse(p.data()), expected, 1e-10 * expected);
  const auto per_view = e.ViewSse(p.data());
  ASSERT_EQ(per_view.size(), f.data.views.size());
  EXPECT_NEAR(
      per_view[2],
      ViewSse(f.data.views[2], CameraIntrinsics::FromArray(f.truth.model, p.data()), f.poses[2]),
      1e-9);
}

TEST(ReprojectionEvaluator, PoseEliminationIsExactAtItsLinearizationPoint) {
  Fixture f;
  std::vector<Pose> poses = f.poses;
  RefinePoses(f.data, f.truth, {}, &poses);  // optimal poses for these intrinsics
  ReprojectionEvaluator e;
  e.Linearize(f.data, f.truth, poses, ReprojectionEvaluator::Mode::kPosesEliminated);
  const auto p = f.truth.ToArray();
  const double exact = TotalSse(f.data, f.truth, poses);
  EXPECT_NEAR(e.Sse(p.data()), exact, 1e-6 * exact);
}

TEST(ReprojectionEvaluator, PoseEliminationTracksTheExactProfileNearby) {
  Fixture f;
  std::vector<Pose> poses = f.poses;
  RefinePoses(f.data, f.truth, {}, &poses);
  ReprojectionEvaluator fixed, eliminated;
  fixed.Linearize(f.data, f.truth, poses, ReprojectionEvaluator::Mode::kFixedPoses);
  eliminated.Linearize(f.data, f.truth, poses, ReprojectionEvaluator::Mode::kPosesEliminated);
  auto p = f.truth.ToArray();
  p[CameraIntrinsics::kFx] += 4.0;  // ~0.2%: poses must move to follow
  p[CameraIntrinsics::kCx] -= 3.0;
  std::vector<Pose> re_solved = poses;
  const CameraIntrinsics c = CameraIntrinsics::FromArray(f.truth.model, p.data());
  RefinePoses(f.data, c, {}, &re_solved);
  const double profile = TotalSse(f.data, c, re_solved);
  // Holding the poses costs a lot; eliminating them recovers the profile to within 1%.
  EXPECT_GT(fixed.Sse(p.data()), 2.0 * profile);
  EXPECT_NEAR(eliminated.Sse(p.data()), profile, 0.01 * profile);
}

}  // namespace
}  // namespace calibd
