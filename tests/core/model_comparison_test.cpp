#include "core/model_comparison.h"

#include <gtest/gtest.h>

#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

TEST(ModelComparison, IdenticalModelsDoNotDiffer) {
  const auto c = testing::SeedCamera();
  const ProjectionDifference d = CompareProjections(c, c, testing::MantaSize());
  EXPECT_EQ(d.num_points, 32 * 24);
  EXPECT_LT(d.max_px, 1e-8);
}

TEST(ModelComparison, APrincipalPointShiftIsMostlyARotation) {
  const auto a = testing::SeedCamera();
  auto b = a;
  b.cx_px += 5.0;
  // Without the rotation the whole image moves by 5 px...
  const ProjectionDifference raw = CompareProjections(a, b, testing::MantaSize(), 32, 24, false);
  EXPECT_NEAR(raw.rms_px, 5.0, 0.05);
  // ...with it, only the distortion's dependence on the centre remains.
  const ProjectionDifference fitted = CompareProjections(a, b, testing::MantaSize());
  EXPECT_LT(fitted.rms_px, 0.5);
  EXPECT_GT(fitted.rms_px, 0.0);
}

TEST(ModelComparison, AFocalErrorCannotBeAbsorbed) {
  const auto a = testing::SeedCamera();
  auto b = a;
  b.fx_px *= 1.01;
  b.fy_px *= 1.01;
  // 1% focal: about 1% of the distance from the centre, ~10 px at the image corners.
  const ProjectionDifference d = CompareProjections(a, b, testing::MantaSize());
  EXPECT_GT(d.max_px, 7.0);
  EXPECT_LT(d.max_px, 13.0);
}

TEST(ModelComparison, TheOuterRingIsTheGridNearTheEdges) {
  const auto a = testing::SeedCamera();
  const ImageSize size = testing::MantaSize();
  // 64 x 48 grid, ring 0.1: columns 0..6 and 57..63 (u < 162.4 px or u > 1460.6 px), rows
  // 0..4 and 43..47; the inner 50 x 38 are left out.
  const ProjectionDifferenceByRegion same = CompareProjectionsByRegion(a, a, size);
  EXPECT_EQ(same.whole.num_points, 64 * 48);
  EXPECT_EQ(same.outer_ring.num_points, 64 * 48 - 50 * 38);
  EXPECT_LT(same.outer_ring.max_px, 1e-8);
  // A change of k2 (r^4) moves the edges far more than the centre, and the whole-image figure
  // is the one CompareProjections gives on the same grid.
  auto b = a;
  b.k2 += 0.01;
  const ProjectionDifferenceByRegion d = CompareProjectionsByRegion(a, b, size);
  EXPECT_GT(d.outer_ring.rms_px, 1.3 * d.whole.rms_px);
  EXPECT_NEAR(d.whole.rms_px, CompareProjections(a, b, size, 64, 48).rms_px, 1e-12);
  EXPECT_DOUBLE_EQ(d.whole.max_px, d.outer_ring.max_px);  // the worst pixel is a corner
}

}  // namespace
}  // namespace calibd
