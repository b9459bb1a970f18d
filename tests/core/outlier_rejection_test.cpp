#include "core/outlier_rejection.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <random>
#include <set>

#include "core/calibration.h"
#include "core/zhang.h"
#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

using testing::MantaSize;
using testing::SeedCamera;

constexpr int kViews = 16;

CalibrationData CleanSet(unsigned seed = 31, double noise_px = 0.1) {
  const BoardSpec board;
  const auto poses = testing::SyntheticPoses(SeedCamera(), MantaSize(), board, kViews, seed);
  return testing::SyntheticData(SeedCamera(), MantaSize(), board, poses, noise_px, seed + 1);
}

CalibrationOptions LmOptionsNoFixing() {
  CalibrationOptions o;
  o.method = CalibrationMethod::kLm;
  o.fixing.enabled = false;  // the comparison below is of the same 8 parameters
  return o;
}

struct Injected {
  CalibrationData data;
  std::set<std::pair<int, int>> corners;  // (view, corner)
  int bad_view = -1;
};

// `num_corners` corners moved by 2-5 px in random directions (never in the bad view), and
// view `bad_view` replaced by what a camera with other distortion and principal point saw.
Injected Contaminate(const CalibrationData& clean, int num_corners, int bad_view, unsigned seed) {
  Injected in{clean, {}, bad_view};
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> len(2.0, 5.0), angle(0, 2 * 3.14159265358979);
  std::uniform_int_distribution<int> pick_view(0, kViews - 1),
      pick_corner(0, clean.board.cols * clean.board.rows - 1);
  while (static_cast<int>(in.corners.size()) < num_corners) {
    const int v = pick_view(rng), k = pick_corner(rng);
    if (v == bad_view || in.corners.count({v, k})) continue;
    const double l = len(rng), a = angle(rng);
    in.data.views[v].corners_px[k] += l * Eigen::Vector2d(std::cos(a), std::sin(a));
    in.corners.insert({v, k});
  }
  if (bad_view >= 0) {
    // The clean set's own fit gives the pose; the other camera sees the board from there.
    const ZhangResult z = ZhangInitialEstimate(clean, {});
    CameraIntrinsics k = z.intrinsics;
    std::vector<Pose> poses = z.poses;
    RefineLm(clean, IntrinsicsMask::Standard8(), {}, &k, &poses);
    CameraIntrinsics other = SeedCamera();
    other.k1 = -0.02;
    other.cx_px += 8.0;
    other.fx_px *= 1.01;
    CalibrationView& view = in.data.views[bad_view];
    for (int c = 0; c < view.NumPoints(); ++c) {
      view.corners_px[c] = ProjectBoardPoint(other, poses[bad_view], view.p_in_board[c]) +
                           (clean.views[bad_view].corners_px[c] -
                            ProjectBoardPoint(SeedCamera(), poses[bad_view], view.p_in_board[c]));
    }
  }
  return in;
}

TEST(OutlierRejection, RobustSigmaOfRayleighNorms) {
  std::mt19937 rng(5);
  std::normal_distribution<double> n(0.0, 0.3);
  std::vector<double> norms;
  for (int i = 0; i < 20000; ++i) norms.push_back(std::hypot(n(rng), n(rng)));
  // A tenth of gross outliers barely moves the median.
  for (int i = 0; i < 2000; ++i) norms.push_back(50.0);
  EXPECT_NEAR(RobustSigmaPx(norms, 0), 0.3 * 1.07, 0.03);
  norms.resize(20000);
  EXPECT_NEAR(RobustSigmaPx(norms, 0), 0.3, 0.01);
  EXPECT_EQ(RobustSigmaPx({}, 10), 0.0);
}

TEST(OutlierRejection, NothingRejectedInACleanSet) {
  const CalibrationData clean = CleanSet();
  const CalibrationResult r = Calibrate(clean, LmOptionsNoFixing());
  ASSERT_TRUE(r.usable) << r.error;
  ASSERT_TRUE(r.outliers.run && r.outliers.ok) << r.outliers.error;
  std::printf(
      "[ measured ] clean set: sigma %.4f px, threshold %.4f px, %zu corners / %zu views "
      "rejected\n",
      r.outliers.sigma_px, r.outliers.threshold_px, r.outliers.corners.size(),
      r.outliers.views.size());
  EXPECT_TRUE(r.outliers.corners.empty());
  EXPECT_TRUE(r.outliers.views.empty());
  EXPECT_NEAR(r.outliers.sigma_px, 0.1, 0.01);
  EXPECT_EQ(r.num_points, clean.NumPoints());
  EXPECT_DOUBLE_EQ(r.outliers.rms_before_px, r.rms_px);
}

TEST(OutlierRejection,
     InjectedCornersAndAForeignViewAreFoundAndTheResultStaysWithinItsUncertainty) {
  const CalibrationData clean = CleanSet();
  const CalibrationResult reference = Calibrate(clean, LmOptionsNoFixing());
  ASSERT_TRUE(reference.usable && reference.uncertainty.ok) << reference.error;
  const Injected in = Contaminate(clean, 8, 5, 77);

  const CalibrationResult r = Calibrate(in.data, LmOptionsNoFixing());
  ASSERT_TRUE(r.usable) << r.error;
  ASSERT_TRUE(r.outliers.ok) << r.outliers.error;
  ASSERT_EQ(r.outliers.views.size(), 1u);
  EXPECT_EQ(r.outliers.views[0].view, in.bad_view);
  EXPECT_EQ(r.outliers.views[0].image, "view5");
  EXPECT_FALSE(r.views[in.bad_view].used);
  std::set<std::pair<int, int>> found;
  for (const auto& c : r.outliers.corners) found.insert({c.view, c.corner});
  int missed = 0, false_alarms = 0;
  for (const auto& c : in.corners) missed += !found.count(c);
  for (const auto& c : found) false_alarms += !in.corners.count(c);
  // Without rejection the same data move the estimate well beyond its uncertainty.
  CalibrationOptions off = LmOptionsNoFixing();
  off.outliers.enabled = false;
  const CalibrationResult raw = Calibrate(in.data, off);
  ASSERT_TRUE(raw.usable);
  double max_z = 0.0, max_z_raw = 0.0;
  const auto& u = reference.uncertainty;
  const auto ref = reference.intrinsics.ToArray(), got = r.intrinsics.ToArray(),
             bad = raw.intrinsics.ToArray();
  const auto free = IntrinsicsMask::Standard8().FreeIndices();
  for (size_t f = 0; f < free.size(); ++f) {
    max_z = std::max(max_z, std::abs(got[free[f]] - ref[free[f]]) / u.std[f]);
    max_z_raw = std::max(max_z_raw, std::abs(bad[free[f]] - ref[free[f]]) / u.std[f]);
  }
  std::printf(
      "[ measured ] %zu corners moved 2-5 px + view %d from another camera: corners "
      "found %zu, missed %d, false alarms %d; view rejected '%s' (%s); RMS %.4f -> %.4f px "
      "(clean %.4f); largest parameter shift %.2f sigma (without rejection %.1f sigma)\n",
      in.corners.size(), in.bad_view, found.size(), missed, false_alarms,
      r.outliers.views[0].image.c_str(), r.outliers.views[0].reason.c_str(),
      r.outliers.rms_before_px, r.rms_px, reference.rms_px, max_z, max_z_raw);
  EXPECT_EQ(missed, 0);
  EXPECT_EQ(false_alarms, 0);
  EXPECT_LE(max_z, 1.0);
  EXPECT_GT(max_z_raw, 3.0);
  EXPECT_NEAR(r.rms_px, reference.rms_px, 0.05 * reference.rms_px);
  // The JSON names them.
  const nlohmann::json j = r;
  EXPECT_EQ(j["outliers"]["num_corners_rejected"], in.corners.size());
  EXPECT_EQ(j["outliers"]["views"][0]["image"], "view5");
  EXPECT_EQ(j["views"][in.bad_view]["used"], false);
  EXPECT_NE(
      j["views"][in.bad_view]["reason"].get<std::string>().find("rejected as an outlier view"),
      std::string::npos);
  // 8 of 15 x 88 corners is 0.6%: no alarm.
  EXPECT_EQ(r.verdict.pass, true) << j["verdict_reasons"].dump();
}

TEST(OutlierRejection, MoreThanThreePercentOfCornersRejectedFailsTheGate) {
  const CalibrationData clean = CleanSet();
  const Injected in = Contaminate(clean, 60, -1, 78);  // 60 of 1408 corners: 4.3%
  const CalibrationResult r = Calibrate(in.data, LmOptionsNoFixing());
  ASSERT_TRUE(r.usable) << r.error;
  EXPECT_EQ(r.outliers.corners.size(), 60u);
  EXPECT_TRUE(r.outliers.views.empty());
  EXPECT_FALSE(r.verdict.pass);
  const auto reasons = r.verdict.Reasons();
  ASSERT_EQ(reasons.size(), 1u) << nlohmann::json(reasons).dump();
  EXPECT_EQ(reasons[0].figure, "outlier_corner_fraction");
  EXPECT_NEAR(reasons[0].value, 60.0 / 1408, 1e-12);
  EXPECT_EQ(reasons[0].limit, 0.03);
  EXPECT_EQ(reasons[0].message, "outlier_corner_fraction = 0.04261: must be <= 0.03");
}

// With the corner test off, a view holding a corner 2-5 px off may stand out as a whole view
// (never a clean one).
TEST(OutlierRejection, WithoutTheCornerTestTheViewsHoldingBadCornersAreRejected) {
  const CalibrationData clean = CleanSet();
  const Injected in = Contaminate(clean, 3, -1, 79);
  std::set<int> bad_views;
  for (const auto& c : in.corners) bad_views.insert(c.first);
  CalibrationOptions o = LmOptionsNoFixing();
  o.outliers.reject_corners = false;
  const CalibrationResult r = Calibrate(in.data, o);
  ASSERT_TRUE(r.usable);
  EXPECT_TRUE(r.outliers.corners.empty());
  ASSERT_FALSE(r.outliers.views.empty());
  for (const auto& v : r.outliers.views) {
    EXPECT_TRUE(bad_views.count(v.view)) << v.image << ": " << v.reason;
  }
  // Both tests off: everything is used.
  o.outliers.reject_views = false;
  const CalibrationResult all = Calibrate(in.data, o);
  EXPECT_TRUE(all.outliers.views.empty() && all.outliers.corners.empty());
  EXPECT_EQ(all.num_points, clean.NumPoints());
}

TEST(OutlierRejection, InvalidOptionsAreNamed) {
  OutlierOptions o;
  o.corner_k_sigma = 1;
  o.view_min_ratio = 0.5;
  o.max_rounds = 0;
  EXPECT_EQ(o.Validate(),
            (std::vector<std::string>{"outliers.corner_k_sigma = 1: must be in [2, 100]",
                                      "outliers.view_min_ratio = 0.5: must be >= 1",
                                      "outliers.max_rounds = 0: must be in [1, 100]"}));
  CalibrationOptions c;
  c.outliers.max_rejected_view_fraction = 1.0;
  const CalibrationResult r = Calibrate(CleanSet(), c);
  EXPECT_EQ(r.termination, CalibrationTermination::kInvalidInput);
  EXPECT_EQ(r.error, "calibration.outliers.max_rejected_view_fraction = 1: must be in [0, 1)");
}

TEST(OutlierRejection, DirectCallReportsWhatItDid) {
  const CalibrationData clean = CleanSet(32);
  const Injected in = Contaminate(clean, 3, -1, 80);
  const ZhangResult z = ZhangInitialEstimate(in.data, {});
  ASSERT_TRUE(z.ok);
  CameraIntrinsics k = z.intrinsics;
  std::vector<Pose> poses = z.poses;
  ASSERT_TRUE(RefineLm(in.data, IntrinsicsMask::Standard8(), {}, &k, &poses).usable);
  const OutlierResult r = RejectOutliers(in.data, IntrinsicsMask::Standard8(), {}, {}, &k, &poses);
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(r.corners.size(), 3u);
  EXPECT_GE(r.rounds, 1);
  EXPECT_GT(r.rms_before_px, r.rms_after_px);
  EXPECT_EQ(r.NumCornersUsed(), in.data.NumPoints() - 3);
  for (const auto& c : r.corners) {
    EXPECT_TRUE(in.corners.count({c.view, c.corner})) << c.image << " corner " << c.corner;
    EXPECT_GT(c.residual_px, r.threshold_px);
    EXPECT_EQ(c.image, "view" + std::to_string(c.view));
  }
  std::vector<Pose> wrong(2);
  EXPECT_EQ(RejectOutliers(in.data, IntrinsicsMask::Standard8(), {}, {}, &k, &wrong).error,
            "poses: 2 given for 16 views");
}

}  // namespace
}  // namespace calibd
