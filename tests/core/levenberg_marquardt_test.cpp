#include "core/levenberg_marquardt.h"

#include <gtest/gtest.h>

#include "core/internal/projection_jacobian.h"
#include "core/zhang.h"
#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

using testing::MantaSize;
using testing::SeedCamera;
using testing::SyntheticData;
using testing::SyntheticPoses;

// For every model: the autodiff Jacobian (its width the model's) against central differences
// of the projection, every column, the columns outside the model exactly 0.
TEST(ProjectionJacobian, MatchesCentralDifferencesForEveryModel) {
  for (LensModel model :
       {LensModel::kOpenCv5, LensModel::kRational, LensModel::kThinPrism, LensModel::kFisheye}) {
    SCOPED_TRACE(LensModelName(model));
    CameraIntrinsics c = SeedCamera();
    c.model = model;
    c.skew_px = 0.3;
    c.k3 = 0.02;
    if (model == LensModel::kRational || model == LensModel::kThinPrism) {
      c.k4 = 0.05;
      c.k5 = -0.01;
      c.k6 = 0.003;
    }
    if (model == LensModel::kThinPrism) {
      c.s1 = 1e-3;
      c.s2 = -2e-4;
      c.s3 = -1.5e-3;
      c.s4 = 4e-4;
    }
    if (model == LensModel::kFisheye) {
      c.p1 = c.p2 = 0.0;
      c.k1 = 0.05;
      c.k2 = -0.01;
      c.k4 = 0.001;
    }
    const auto params = c.ToArray();
    const double rvec[3] = {0.2, -0.3, 0.1}, tvec[3] = {-100, -80, 900};
    const Eigen::Vector3d p(120, 60, 0);
    double uv[2];
    Eigen::Matrix<double, 2, internal::kNumJacobianCols> jac;
    jac.setConstant(7.0);  // every entry must be written
    internal::ProjectWithJacobian(model, params.data(), rvec, tvec, p, uv, &jac);
    constexpr int n = CameraIntrinsics::kNumParams;
    std::array<double, n + 6> x;
    std::copy(params.begin(), params.end(), x.begin());
    std::copy(rvec, rvec + 3, x.begin() + n);
    std::copy(tvec, tvec + 3, x.begin() + n + 3);
    for (int k = 0; k < n + 6; ++k) {
      const double h = 1e-6 * std::max(1.0, std::abs(x[k]));
      auto xp = x, xm = x;
      xp[k] += h;
      xm[k] -= h;
      double up[2], um[2];
      ProjectBoardPoint(model, xp.data(), xp.data() + n, xp.data() + n + 3, p.data(), up);
      ProjectBoardPoint(model, xm.data(), xm.data() + n, xm.data() + n + 3, p.data(), um);
      for (int r = 0; r < 2; ++r) {
        const double numeric = (up[r] - um[r]) / (2 * h);
        EXPECT_NEAR(jac(r, k), numeric, 1e-5 * std::max(1.0, std::abs(numeric))) << "col " << k;
        if (k < n && !ModelHasParam(model, k)) {
          EXPECT_EQ(jac(r, k), 0.0) << "col " << k;
        }
      }
    }
  }
}

TEST(ZhangAndLm, RecoverTheTrueCameraFromNoiseFreeCorners) {
  const BoardSpec board;
  const auto poses = SyntheticPoses(SeedCamera(), MantaSize(), board, 10, 7);
  ASSERT_EQ(poses.size(), 10u);
  const CalibrationData data = SyntheticData(SeedCamera(), MantaSize(), board, poses, 0.0, 1);
  const ZhangResult zhang = ZhangInitialEstimate(data, {});
  ASSERT_TRUE(zhang.ok) << zhang.error;
  // A distortion-free start: the seed camera's k1, k2 bias the pinhole focal by about 4%.
  EXPECT_NEAR(zhang.intrinsics.fx_px, SeedCamera().fx_px, 0.06 * SeedCamera().fx_px);
  CameraIntrinsics c = zhang.intrinsics;
  std::vector<Pose> p = zhang.poses;
  const LmSummary s = RefineLm(data, IntrinsicsMask::Standard8(), {}, &c, &p);
  ASSERT_TRUE(s.usable) << s.BriefReport();
  EXPECT_LT(s.FinalRmsPx(), 1e-6) << s.BriefReport();
  const auto truth = SeedCamera().ToArray(), got = c.ToArray();
  for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
    EXPECT_NEAR(got[i], truth[i], 1e-6 * std::max(1.0, std::abs(truth[i])))
        << CameraIntrinsics::kParamNames[i];
  }
}

TEST(ZhangAndLm, ClosedFormIsExactForAPinholeCamera) {
  CameraIntrinsics pinhole = SeedCamera();
  pinhole.k1 = pinhole.k2 = pinhole.p1 = pinhole.p2 = 0;
  pinhole.skew_px = 1.5;
  const BoardSpec board;
  const auto poses = SyntheticPoses(pinhole, MantaSize(), board, 5, 3);
  const CalibrationData data = SyntheticData(pinhole, MantaSize(), board, poses, 0.0, 1);
  ZhangOptions o;
  o.estimate_skew = true;
  o.refine = false;
  const ZhangResult z = ZhangInitialEstimate(data, o);
  ASSERT_TRUE(z.ok) << z.error;
  // Exact up to the precision of cv::findHomography's own refinement (~1e-4 px).
  EXPECT_NEAR(z.intrinsics.fx_px, pinhole.fx_px, 2e-3);
  EXPECT_NEAR(z.intrinsics.fy_px, pinhole.fy_px, 2e-3);
  EXPECT_NEAR(z.intrinsics.skew_px, pinhole.skew_px, 2e-3);
  EXPECT_NEAR(z.intrinsics.cx_px, pinhole.cx_px, 2e-3);
  EXPECT_NEAR(z.intrinsics.cy_px, pinhole.cy_px, 2e-3);
  EXPECT_LT(z.closed_form_sse_px2, 1e-5);
}

TEST(ZhangAndLm, DegenerateInputsAreReportedNotCrashed) {
  CalibrationData empty;
  empty.image_size = MantaSize();
  const ZhangResult z = ZhangInitialEstimate(empty, {});
  EXPECT_FALSE(z.ok);
  EXPECT_EQ(z.error, "views: no views to calibrate from");

  // Collinear corners: no homography.
  CalibrationData line;
  line.image_size = MantaSize();
  CalibrationView v;
  v.name = "line";
  for (int i = 0; i < 10; ++i) {
    v.p_in_board.emplace_back(30.0 * i, 0, 0);
    v.corners_px.emplace_back(100.0 + 40 * i, 300.0);
  }
  line.views = {v, v, v};
  const ZhangResult zl = ZhangInitialEstimate(line, {});
  EXPECT_FALSE(zl.ok);

  CameraIntrinsics c = SeedCamera();
  std::vector<Pose> too_few;
  const LmSummary s = RefineLm(line, IntrinsicsMask::Standard8(), {}, &c, &too_few);
  EXPECT_EQ(s.termination, LmTermination::kInvalidInput);
  EXPECT_NE(s.error.find("poses: 0 given for 3 views"), std::string::npos) << s.error;
}

TEST(LmOptions, ValidateNamesFieldValueAndRule) {
  LmOptions o;
  o.max_iterations = 0;
  o.initial_lambda = -1;
  o.rational_regularization_px = -0.5;
  const auto e = o.Validate();
  ASSERT_EQ(e.size(), 3u);
  EXPECT_EQ(e[0], "lm.max_iterations = 0: must be > 0");
  EXPECT_EQ(e[1], "lm.initial_lambda = -1.000000: must be > 0");
  EXPECT_EQ(e[2], "lm.rational_regularization_px = -0.500000: must be finite and >= 0");
}

// The rational regularization pulls the rational family's radial coefficients k1..k6 towards 0
// and nothing else: a strong one flattens them on a rational fit and leaves an opencv5 fit
// exactly as it was; the SSE LM reports is the corners' alone, never the regularization's.
TEST(LmRegularization, PullsOnlyTheRationalRadialCoefficientsAndIsNotInTheReportedSse) {
  const BoardSpec board;
  const auto poses = SyntheticPoses(SeedCamera(), MantaSize(), board, 10, 7);
  CameraIntrinsics truth = SeedCamera();
  truth.model = LensModel::kRational;
  truth.k4 = 0.05;
  truth.k5 = -0.01;
  const CalibrationData data = SyntheticData(truth, MantaSize(), board, poses, 0.05, 3);
  const IntrinsicsMask mask = IntrinsicsMask::ForModel(LensModel::kRational, false, true);
  const auto fit = [&](double weight, CameraIntrinsics* c, std::vector<Pose>* p) {
    LmOptions o;
    o.rational_regularization_px = weight;
    *c = truth;
    *p = poses;
    return RefineLm(data, mask, o, c, p);
  };
  CameraIntrinsics light, strong;
  std::vector<Pose> light_poses, strong_poses;
  const LmSummary s_light = fit(LmOptions{}.rational_regularization_px, &light, &light_poses);
  const LmSummary s_strong = fit(1e5, &strong, &strong_poses);
  ASSERT_TRUE(s_light.usable && s_strong.usable);
  CameraIntrinsics bare;
  std::vector<Pose> bare_poses;
  const LmSummary s_bare = fit(0.0, &bare, &bare_poses);
  ASSERT_TRUE(s_bare.usable);
  const double sse_strong = TotalSse(data, strong, strong_poses);
  const double sse_light = TotalSse(data, light, light_poses);
  EXPECT_NEAR(s_strong.final_sse_px2, sse_strong, 1e-12 * sse_strong);
  EXPECT_NEAR(s_light.final_sse_px2, sse_light, 1e-12 * sse_light);
  // Light: the noise's fit (0.05 px per coordinate, 0.07 px per corner), its SSE within 1% of
  // none's (0.10% here); strong: the coefficients near 0, the fit much worse.
  EXPECT_LT(s_light.FinalRmsPx(), 0.075);
  EXPECT_NEAR(s_light.final_sse_px2, s_bare.final_sse_px2, 1e-2 * s_bare.final_sse_px2);
  EXPECT_GT(s_strong.final_sse_px2, 10.0 * s_light.final_sse_px2);
  for (double k : {strong.k1, strong.k2, strong.k3, strong.k4, strong.k5, strong.k6}) {
    EXPECT_LT(std::abs(k), 0.1 * std::abs(truth.k1));
  }

  // opencv5: no coefficient of the rational family, the weight changes nothing.
  const CalibrationData data5 = SyntheticData(SeedCamera(), MantaSize(), board, poses, 0.05, 3);
  CameraIntrinsics a = SeedCamera(), b = SeedCamera();
  std::vector<Pose> pa = poses, pb = poses;
  LmOptions none, heavy;
  none.rational_regularization_px = 0.0;
  heavy.rational_regularization_px = 1e5;
  RefineLm(data5, IntrinsicsMask::Standard8(), none, &a, &pa);
  RefineLm(data5, IntrinsicsMask::Standard8(), heavy, &b, &pb);
  EXPECT_EQ(a.ToArray(), b.ToArray());
}

}  // namespace
}  // namespace calibd
