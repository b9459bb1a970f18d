// Verification of an active calibration on fresh views: rendered views from the same camera
// say ok, from a camera with a 1.5% longer focal length and a principal point 10 px away say
// drifted; every threshold flips where the header says, in both directions, over several
// seeds.
#include "core/verification.h"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>

#include "core/board_detector.h"
#include "core/calibration.h"
#include "core/model_comparison.h"
#include "tests/core/synthetic_views.h"
#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

using nlohmann::json;

CalibrationDocument DocumentOf(const CalibrationData& data) {
  CalibrationOptions options;
  options.method = CalibrationMethod::kLm;
  options.validate = false;
  const CalibrationResult result = Calibrate(data, options);
  EXPECT_TRUE(result.usable) << result.error;
  EXPECT_TRUE(result.uncertainty.ok) << result.uncertainty.error;
  CalibrationDocument doc;
  std::string error;
  EXPECT_TRUE(CalibrationDocumentFromJson(json(result), &doc, &error)) << error;
  return doc;
}

CameraIntrinsics Drifted(CameraIntrinsics k) {
  k.fx_px *= 1.015;
  k.fy_px *= 1.015;
  k.cx_px += 10.0;
  k.cy_px += 10.0;
  return k;
}

// ---------------------------------------------------------------------------------------
// Rendered images, detected as the daemon does: the acceptance case of issue 7.

// The Manta G-201 at half resolution (812 x 617): the same lens and field of view, rendered
// four times faster.
CameraIntrinsics HalfManta() {
  CameraIntrinsics k = MantaG201Camera();
  k.fx_px /= 2;
  k.fy_px /= 2;
  k.cx_px = (k.cx_px + 0.5) / 2 - 0.5;  // pixel centres at integers
  k.cy_px = (k.cy_px + 0.5) / 2 - 0.5;
  return k;
}
constexpr ImageSize kHalfMantaSize{812, 617};

// Renders `num_views` views of `camera` (poses from GenerateViews with `seed`) and detects
// the board in each.
CalibrationData RenderAndDetect(const CameraIntrinsics& camera, int num_views, uint64_t seed) {
  const BoardSpec board;
  const ImageSize size = kHalfMantaSize;
  ViewGeneratorOptions vo;
  vo.num_views = num_views;
  vo.seed = seed;
  vo.image_margin_px = 10;  // the default 20 px at full resolution
  RenderOptions ro;
  std::string error;
  const auto poses = GenerateViews(camera, size, board, vo, ro.margin_squares, &error);
  EXPECT_EQ(static_cast<int>(poses.size()), num_views) << error;
  CalibrationData data;
  data.image_size = size;
  data.board = board;
  for (size_t i = 0; i < poses.size(); ++i) {
    ro.seed = ViewRenderSeed(seed, static_cast<int>(i));
    const cv::Mat image = RenderBoardView(camera, size, board, poses[i], ro);
    const BoardDetection d = DetectBoard(image, board, DetectorOptions{});
    EXPECT_TRUE(d.found) << "seed " << seed << " view " << i << ": " << d.message;
    if (d.found) {
      data.views.push_back(
          CalibrationData::FullBoardView(board, "view" + std::to_string(i), d.corners_px));
    }
  }
  return data;
}

class RenderedVerificationTest : public ::testing::Test {
 protected:
  // The active calibration: 8 rendered views.
  static void SetUpTestSuite() {
    active_ = new CalibrationDocument(DocumentOf(RenderAndDetect(HalfManta(), 8, 3)));
  }
  static void TearDownTestSuite() { delete active_; }
  static CalibrationDocument* active_;
};
CalibrationDocument* RenderedVerificationTest::active_ = nullptr;

TEST_F(RenderedVerificationTest, SameCameraIsOkAndTheDriftedOneIsDrifted) {
  const CameraIntrinsics drifted = Drifted(HalfManta());
  for (uint64_t seed : {11, 12}) {
    SCOPED_TRACE("seed " + std::to_string(seed));
    const VerificationResult same =
        VerifyCalibration(*active_, RenderAndDetect(HalfManta(), 5, seed));
    ASSERT_TRUE(same.usable) << same.error;
    EXPECT_EQ(same.verdict, Verdict::kOk) << same.BriefReport();
    EXPECT_TRUE(same.refit.run) << same.refit.not_run_reason;
    EXPECT_LT(same.residuals.residual_ratio, 2.0);
    EXPECT_GT(same.residuals.residual_ratio, 0.5);  // the prediction is not a loose bound
    EXPECT_LT(same.refit.projection_rms_px, 0.1);
    std::printf("same camera, seed %d: %s\n", static_cast<int>(seed), same.BriefReport().c_str());

    const VerificationResult moved = VerifyCalibration(*active_, RenderAndDetect(drifted, 5, seed));
    ASSERT_TRUE(moved.usable) << moved.error;
    EXPECT_EQ(moved.verdict, Verdict::kDrifted) << moved.BriefReport();
    EXPECT_GT(moved.refit.significance_sigma, 5.0);
    EXPECT_GT(moved.refit.projection_rms_px, 0.5);
    // The refit recovers the drifted camera.
    EXPECT_NEAR(moved.refit.intrinsics.fx_px, drifted.fx_px, 1.0);
    EXPECT_NEAR(moved.refit.intrinsics.cx_px, drifted.cx_px, 1.0);
    std::printf("drifted camera, seed %d: %s\n", static_cast<int>(seed),
                moved.BriefReport().c_str());
  }
}

// ---------------------------------------------------------------------------------------
// Projected corners with Gaussian noise: the thresholds, fast enough for many seeds.

// About the corner noise of the rendered views (0.007 px per coordinate), so that the
// threshold cases below are many sigma and the px limits decide.
constexpr double kNoisePx = 0.005;
// For the px limits: corners so precise that a change of a fraction of those limits is many
// sigma (with kNoisePx and 6 views a 0.125 px change is only about 2.5 sigma, and then the
// significance rule decides, as it should), and the refit's own projection noise is small.
constexpr double kPreciseNoisePx = 0.0005;

class SyntheticVerificationTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const BoardSpec board;
    const auto poses =
        testing::SyntheticPoses(testing::SeedCamera(), testing::MantaSize(), board, 12, 5);
    active_ = new CalibrationDocument(DocumentOf(testing::SyntheticData(
        testing::SeedCamera(), testing::MantaSize(), board, poses, kNoisePx, 6)));
    precise_ = new CalibrationDocument(DocumentOf(testing::SyntheticData(
        testing::SeedCamera(), testing::MantaSize(), board, poses, kPreciseNoisePx, 6)));
  }
  static void TearDownTestSuite() {
    delete active_;
    delete precise_;
  }

  // `num_views` fresh views of `camera` with corner noise `noise_px`.
  static CalibrationData Fresh(const CameraIntrinsics& camera, int num_views, double noise_px,
                               unsigned seed) {
    const BoardSpec board;
    const auto poses =
        testing::SyntheticPoses(camera, testing::MantaSize(), board, num_views, 100 + seed);
    return testing::SyntheticData(camera, testing::MantaSize(), board, poses, noise_px, 200 + seed);
  }
  static CalibrationDocument* active_;
  static CalibrationDocument* precise_;  // from corners with kPreciseNoisePx
};
CalibrationDocument* SyntheticVerificationTest::active_ = nullptr;
CalibrationDocument* SyntheticVerificationTest::precise_ = nullptr;

// The camera whose focal lengths are scaled so that its projection differs from the seed
// camera's by `target_px` RMS over the image (rotation absorbed), by bisection.
CameraIntrinsics FocalChangeWithProjectionDifference(double target_px) {
  const CameraIntrinsics k = testing::SeedCamera();
  const auto scaled = [&](double e) {
    CameraIntrinsics c = k;
    c.fx_px *= 1 + e;
    c.fy_px *= 1 + e;
    return c;
  };
  double lo = 0.0, hi = 0.02;
  for (int i = 0; i < 60; ++i) {
    const double mid = 0.5 * (lo + hi);
    (CompareProjections(k, scaled(mid), testing::MantaSize()).rms_px < target_px ? lo : hi) = mid;
  }
  return scaled(0.5 * (lo + hi));
}

TEST_F(SyntheticVerificationTest, SameCameraIsOkOverSeeds) {
  for (unsigned seed = 0; seed < 8; ++seed) {
    const VerificationResult r =
        VerifyCalibration(*active_, Fresh(testing::SeedCamera(), 6, kNoisePx, seed));
    ASSERT_TRUE(r.usable) << r.error;
    EXPECT_EQ(r.verdict, Verdict::kOk) << "seed " << seed << ": " << r.BriefReport();
    // The residual prediction holds: chi-square / dof within a few of its spread.
    const double spread = std::sqrt(2.0 / r.residuals.degrees_of_freedom);
    EXPECT_NEAR(r.residuals.residual_ratio, 1.0, 5 * spread + 0.05) << "seed " << seed;
    EXPECT_LT(r.refit.significance_sigma, 5.0) << "seed " << seed;
  }
}

TEST_F(SyntheticVerificationTest, ProjectionThresholdsFlipInBothDirections) {
  // With corners this precise, the fixed-intrinsics residuals see even a 0.08 px change
  // (ratio about 2.5, as they should); their rule is tested on its own below, and set out of
  // the way here so that only the intrinsics rule decides.
  VerificationOptions o;
  o.residual_ratio_degraded = 1e6;
  o.residual_ratio_drifted = 1e7;
  struct Case {
    double projection_px;
    Verdict expected;
  };
  // Either side of each limit. Each change is many sigma at this noise, so the px limits
  // decide.
  const Case cases[] = {{0.5 * o.degraded_projection_px, Verdict::kOk},
                        {0.8 * o.degraded_projection_px, Verdict::kOk},
                        {1.25 * o.degraded_projection_px, Verdict::kDegraded},
                        {0.85 * o.drifted_projection_px, Verdict::kDegraded},
                        {1.15 * o.drifted_projection_px, Verdict::kDrifted}};
  for (const auto& c : cases) {
    const CameraIntrinsics camera = FocalChangeWithProjectionDifference(c.projection_px);
    for (unsigned seed = 0; seed < 4; ++seed) {
      const VerificationResult r =
          VerifyCalibration(*precise_, Fresh(camera, 6, kPreciseNoisePx, seed), o);
      ASSERT_TRUE(r.usable) << r.error;
      EXPECT_EQ(r.verdict, c.expected)
          << "projection " << c.projection_px << " px, seed " << seed << ": " << r.BriefReport();
      EXPECT_NEAR(r.refit.projection_rms_px, c.projection_px, 0.01 + 0.03 * c.projection_px)
          << "seed " << seed;
      if (c.expected != Verdict::kOk) {
        EXPECT_GT(r.refit.significance_sigma, 5.0) << "seed " << seed;
      }
    }
  }
}

TEST_F(SyntheticVerificationTest, ResidualRatioThresholdFlipsInBothDirections) {
  // Same camera, noisier corners: the variance ratio is about (noise / kNoisePx)^2, and with a
  // refit that finds no change the verdict is degraded at most.
  for (unsigned seed = 0; seed < 4; ++seed) {
    const VerificationResult below =
        VerifyCalibration(*active_, Fresh(testing::SeedCamera(), 6, kNoisePx * 1.25, seed));
    ASSERT_TRUE(below.usable) << below.error;
    EXPECT_LT(below.residuals.residual_ratio, 2.0);
    EXPECT_EQ(below.verdict, Verdict::kOk) << below.BriefReport();

    const VerificationResult above =
        VerifyCalibration(*active_, Fresh(testing::SeedCamera(), 6, kNoisePx * 1.6, seed));
    ASSERT_TRUE(above.usable) << above.error;
    EXPECT_GE(above.residuals.residual_ratio, 2.0);
    EXPECT_EQ(above.verdict, Verdict::kDegraded) << above.BriefReport();

    // Very noisy corners from an unchanged camera: still only degraded, since the refit says
    // the intrinsics have not moved.
    const VerificationResult noisy =
        VerifyCalibration(*active_, Fresh(testing::SeedCamera(), 6, kNoisePx * 8, seed));
    ASSERT_TRUE(noisy.usable) << noisy.error;
    EXPECT_GE(noisy.residuals.residual_ratio, 25.0);
    EXPECT_EQ(noisy.verdict, Verdict::kDegraded) << noisy.BriefReport();
  }
}

TEST_F(SyntheticVerificationTest, WithoutARefitTheResidualsDecide) {
  for (unsigned seed = 0; seed < 4; ++seed) {
    // Two views: below min_views_for_refit.
    const VerificationResult same =
        VerifyCalibration(*active_, Fresh(testing::SeedCamera(), 2, kNoisePx, seed));
    ASSERT_TRUE(same.usable) << same.error;
    EXPECT_FALSE(same.refit.run);
    EXPECT_EQ(same.refit.not_run_reason, "2 view(s), the refit needs 4");
    EXPECT_EQ(same.verdict, Verdict::kOk) << same.BriefReport();

    const VerificationResult moved =
        VerifyCalibration(*active_, Fresh(Drifted(testing::SeedCamera()), 2, kNoisePx, seed));
    ASSERT_TRUE(moved.usable) << moved.error;
    EXPECT_GE(moved.residuals.residual_ratio, 25.0);
    EXPECT_EQ(moved.verdict, Verdict::kDrifted) << moved.BriefReport();
  }
  // The same with the refit switched off.
  VerificationOptions options;
  options.refit_intrinsics = false;
  const VerificationResult r =
      VerifyCalibration(*active_, Fresh(Drifted(testing::SeedCamera()), 6, kNoisePx, 1), options);
  ASSERT_TRUE(r.usable) << r.error;
  EXPECT_FALSE(r.refit.run);
  EXPECT_EQ(r.refit.not_run_reason, "disabled");
  EXPECT_EQ(r.verdict, Verdict::kDrifted);
}

TEST_F(SyntheticVerificationTest, DiagonalCovarianceStillVerifies) {
  CalibrationDocument diagonal = *active_;
  diagonal.uncertainty.covariance.resize(0, 0);  // only the std
  const VerificationResult same =
      VerifyCalibration(diagonal, Fresh(testing::SeedCamera(), 6, kNoisePx, 3));
  ASSERT_TRUE(same.usable) << same.error;
  EXPECT_EQ(same.refit.covariance_source, "diagonal");
  const VerificationResult moved =
      VerifyCalibration(diagonal, Fresh(Drifted(testing::SeedCamera()), 6, kNoisePx, 3));
  EXPECT_EQ(moved.verdict, Verdict::kDrifted);
  EXPECT_EQ(VerifyCalibration(*active_, Fresh(testing::SeedCamera(), 6, kNoisePx, 3))
                .refit.covariance_source,
            "full");
}

// A calibration without uncertainty (as the paper method writes it) is still verified, from
// its RMS, and still tells an unchanged camera from a drifted one; it says what it lacked.
TEST_F(SyntheticVerificationTest, WithoutUncertaintyTheRmsGivesTheNoise) {
  CalibrationDocument bare = *active_;
  bare.uncertainty = {};
  const VerificationResult same =
      VerifyCalibration(bare, Fresh(testing::SeedCamera(), 6, kNoisePx, 3));
  ASSERT_TRUE(same.usable) << same.error;
  EXPECT_EQ(same.refit.covariance_source, "none");
  EXPECT_DOUBLE_EQ(same.residuals.calibration_sigma_px, bare.rms_px / std::sqrt(2.0));
  EXPECT_EQ(same.residuals.predicted_calibration_sse_px2, 0.0);
  EXPECT_EQ(same.verdict, Verdict::kOk) << same.BriefReport();
  ASSERT_FALSE(same.reasons.empty());
  EXPECT_EQ(same.reasons.back().rfind("note: the calibration has no uncertainty", 0), 0u)
      << same.reasons.back();
  const VerificationResult moved =
      VerifyCalibration(bare, Fresh(Drifted(testing::SeedCamera()), 6, kNoisePx, 3));
  ASSERT_TRUE(moved.usable) << moved.error;
  EXPECT_EQ(moved.verdict, Verdict::kDrifted) << moved.BriefReport();
}

TEST_F(SyntheticVerificationTest, JsonDocument) {
  const VerificationResult r =
      VerifyCalibration(*active_, Fresh(Drifted(testing::SeedCamera()), 5, kNoisePx, 2));
  const json j = r;
  EXPECT_EQ(j["schema"], "calibd.verification/1");
  EXPECT_EQ(j["termination"], "done");
  EXPECT_EQ(j["verdict"], "drifted");
  EXPECT_EQ(j["usable"], true);
  EXPECT_EQ(j["reasons"].size(), r.reasons.size());
  EXPECT_EQ(j["residuals"]["num_views"], 5);
  EXPECT_EQ(j["residuals"]["views"].size(), 5u);
  EXPECT_EQ(j["residuals"]["residual_ratio"].get<double>(), r.residuals.residual_ratio);
  EXPECT_EQ(j["refit"]["run"], true);
  EXPECT_EQ(j["refit"]["parameters"].size(), r.refit.dof);
  EXPECT_EQ(j["refit"]["parameters"][0]["name"], "fx");
  EXPECT_EQ(j["refit"]["significance_sigma"].get<double>(), r.refit.significance_sigma);
  EXPECT_EQ(j["refit"]["intrinsics"]["fx"].get<double>(), r.refit.intrinsics.fx_px);
  EXPECT_EQ(j["thresholds"]["drifted_sigma"], 5.0);
  EXPECT_EQ(j["thresholds"]["drifted_projection_px"], 0.5);
  EXPECT_FALSE(j.contains("error"));
  // Thresholds read back into options.
  EXPECT_EQ(j["thresholds"].get<VerificationOptions>().residual_ratio_drifted, 25.0);
}

TEST_F(SyntheticVerificationTest, InvalidInputNamesWhatIsWrong) {
  const CalibrationData fresh = Fresh(testing::SeedCamera(), 5, kNoisePx, 0);

  // Neither an uncertainty nor an RMS: nothing gives the corner noise.
  CalibrationDocument no_noise = *active_;
  no_noise.uncertainty = {};
  no_noise.rms_px = 0.0;
  VerificationResult r = VerifyCalibration(no_noise, fresh);
  EXPECT_EQ(r.termination, VerificationTermination::kInvalidInput);
  EXPECT_FALSE(r.usable);
  EXPECT_EQ(r.error,
            "the calibration has no uncertainty and its rms_px = 0: one of them must give the "
            "corner noise (rms_px must be > 0)");
  EXPECT_EQ(json(r)["verdict"], nullptr);

  CalibrationData other_size = fresh;
  other_size.image_size = {800, 600};
  r = VerifyCalibration(*active_, other_size);
  EXPECT_EQ(r.termination, VerificationTermination::kInvalidInput);
  EXPECT_EQ(r.error, "fresh views are 800x600, the calibration is 1624x1234");

  CalibrationData empty = fresh;
  empty.views.clear();
  r = VerifyCalibration(*active_, empty);
  EXPECT_EQ(r.error, "fresh views: views: no views to calibrate from");

  VerificationOptions bad;
  bad.drifted_sigma = 2;
  r = VerifyCalibration(*active_, fresh, bad);
  EXPECT_EQ(
      r.error,
      "verification.drifted_sigma = 2: must be finite and >= verification.degraded_sigma = 3");
}

// ---------------------------------------------------------------------------------------
// The decision rules on given figures: each threshold in both directions, exactly.

struct Figures {
  ResidualCheck a;
  RefitCheck b;
};

Figures Quiet() {
  Figures f;
  f.a.residual_ratio = 1.0;
  f.b.run = true;
  f.b.significance_sigma = 1.0;
  f.b.projection_rms_px = 0.01;
  return f;
}

Verdict Decide(const Figures& f, std::vector<std::string>* reasons = nullptr) {
  std::vector<std::string> local;
  return DecideVerdict(f.a, f.b, VerificationOptions{}, reasons ? reasons : &local);
}

TEST(DecideVerdictTest, EachThresholdInBothDirections) {
  const VerificationOptions o;
  std::vector<std::string> reasons;
  EXPECT_EQ(Decide(Quiet(), &reasons), Verdict::kOk);
  ASSERT_EQ(reasons.size(), 1u);
  EXPECT_EQ(reasons[0].rfind("ok: ", 0), 0u) << reasons[0];

  const auto with = [](const std::function<void(Figures&)>& edit) {
    Figures f = Quiet();
    edit(f);
    return Decide(f);
  };
  // Intrinsics: both significance and size must pass a level.
  EXPECT_EQ(with([&](Figures& f) {
              f.b.significance_sigma = 100;
              f.b.projection_rms_px = o.drifted_projection_px * 0.99;
            }),
            Verdict::kDegraded);
  EXPECT_EQ(with([&](Figures& f) {
              f.b.significance_sigma = 100;
              f.b.projection_rms_px = o.drifted_projection_px * 1.01;
            }),
            Verdict::kDrifted);
  EXPECT_EQ(with([&](Figures& f) {
              f.b.significance_sigma = o.drifted_sigma * 0.99;
              f.b.projection_rms_px = 10;
            }),
            Verdict::kDegraded);
  EXPECT_EQ(with([&](Figures& f) {
              f.b.significance_sigma = o.drifted_sigma * 1.01;
              f.b.projection_rms_px = 10;
            }),
            Verdict::kDrifted);
  EXPECT_EQ(with([&](Figures& f) {
              f.b.significance_sigma = o.degraded_sigma * 0.99;
              f.b.projection_rms_px = 10;
            }),
            Verdict::kOk);
  EXPECT_EQ(with([&](Figures& f) {
              f.b.significance_sigma = o.degraded_sigma * 1.01;
              f.b.projection_rms_px = 10;
            }),
            Verdict::kDegraded);
  EXPECT_EQ(with([&](Figures& f) {
              f.b.significance_sigma = 100;
              f.b.projection_rms_px = o.degraded_projection_px * 0.99;
            }),
            Verdict::kOk);
  EXPECT_EQ(with([&](Figures& f) {
              f.b.significance_sigma = 100;
              f.b.projection_rms_px = o.degraded_projection_px * 1.01;
            }),
            Verdict::kDegraded);
  // Residuals with a refit: degraded at most.
  EXPECT_EQ(with([&](Figures& f) { f.a.residual_ratio = o.residual_ratio_degraded * 0.99; }),
            Verdict::kOk);
  EXPECT_EQ(with([&](Figures& f) { f.a.residual_ratio = o.residual_ratio_degraded * 1.01; }),
            Verdict::kDegraded);
  EXPECT_EQ(with([&](Figures& f) { f.a.residual_ratio = 1000; }), Verdict::kDegraded);
  // Residuals without a refit.
  EXPECT_EQ(with([&](Figures& f) {
              f.b.run = false;
              f.a.residual_ratio = o.residual_ratio_degraded * 0.99;
            }),
            Verdict::kOk);
  EXPECT_EQ(with([&](Figures& f) {
              f.b.run = false;
              f.a.residual_ratio = o.residual_ratio_degraded * 1.01;
            }),
            Verdict::kDegraded);
  EXPECT_EQ(with([&](Figures& f) {
              f.b.run = false;
              f.a.residual_ratio = o.residual_ratio_drifted * 0.99;
            }),
            Verdict::kDegraded);
  EXPECT_EQ(with([&](Figures& f) {
              f.b.run = false;
              f.a.residual_ratio = o.residual_ratio_drifted * 1.01;
            }),
            Verdict::kDrifted);
  // A refit's figures count only when it ran.
  EXPECT_EQ(with([&](Figures& f) {
              f.b.run = false;
              f.b.significance_sigma = 100;
              f.b.projection_rms_px = 10;
            }),
            Verdict::kOk);

  // Every rule that fired is listed.
  Figures f = Quiet();
  f.b.significance_sigma = 50;
  f.b.projection_rms_px = 3;
  f.a.residual_ratio = 40;
  reasons.clear();
  EXPECT_EQ(Decide(f, &reasons), Verdict::kDrifted);
  ASSERT_EQ(reasons.size(), 2u);
  EXPECT_EQ(reasons[0].rfind("drifted: intrinsics differ at 50 sigma, projection 3 px RMS", 0), 0u)
      << reasons[0];
  EXPECT_EQ(reasons[1].rfind("degraded: residuals 40x the predicted variance", 0), 0u)
      << reasons[1];
}

TEST(ChiSquareSignificanceTest, MatchesKnownTails) {
  // One degree of freedom: chi2 = z^2 exactly.
  for (double z : {0.5, 1.0, 3.0, 5.0, 12.0, 40.0}) {
    EXPECT_NEAR(ChiSquareSignificanceSigma(z * z, 1), z, 1e-8 * z) << z;
  }
  // Two: P(chi2_2 >= x) = exp(-x / 2).
  for (double x : {0.5, 4.0, 10.0, 30.0, 100.0}) {
    const double z = ChiSquareSignificanceSigma(x, 2);
    EXPECT_NEAR(std::log(std::erfc(z / std::sqrt(2.0))), -x / 2, 1e-8 * x) << x;
  }
  // Even degrees of freedom 2m: P(chi2_2m >= x) = exp(-x / 2) sum_{i < m} (x / 2)^i / i!.
  for (int dof : {4, 8}) {
    for (double x : {1.0, 8.0, 23.5746, 43.9825, 200.0}) {
      double sum = 0, term = 1;
      for (int i = 0; i < dof / 2; ++i) {
        sum += term;
        term *= (x / 2) / (i + 1);
      }
      const double z = ChiSquareSignificanceSigma(x, dof);
      EXPECT_NEAR(std::log(std::erfc(z / std::sqrt(2.0))), -x / 2 + std::log(sum), 1e-8 * x)
          << dof << " " << x;
    }
  }
  // So with 8 free parameters, 3 and 5 sigma are D^2 = 23.57 and 43.98.
  EXPECT_NEAR(ChiSquareSignificanceSigma(23.5746, 8), 3.0, 1e-4);
  EXPECT_NEAR(ChiSquareSignificanceSigma(43.9825, 8), 5.0, 1e-4);
  // Monotonic, and far tails stay resolved.
  double previous = 0;
  for (double x = 1; x < 1e5; x *= 1.7) {
    const double z = ChiSquareSignificanceSigma(x, 8);
    EXPECT_GT(z, previous) << x;
    previous = z;
  }
  EXPECT_EQ(ChiSquareSignificanceSigma(0.0, 8), 0.0);
}

TEST(VerificationOptionsTest, ValidateNamesEveryViolation) {
  EXPECT_TRUE(VerificationOptions{}.Validate().empty());
  VerificationOptions o;
  o.residual_ratio_degraded = 1.0;
  o.residual_ratio_drifted = 0.5;
  o.degraded_sigma = 0;
  o.drifted_projection_px = -3;
  o.degraded_projection_px = -2;
  o.min_views_for_refit = 2;
  o.lm.max_iterations = 0;
  const auto e = o.Validate();
  ASSERT_EQ(e.size(), 7u);
  EXPECT_EQ(e[0], "verification.residual_ratio_degraded = 1: must be a finite number > 1");
  EXPECT_EQ(e[1],
            "verification.residual_ratio_drifted = 0.5: must be finite and > "
            "verification.residual_ratio_degraded = 1");
  EXPECT_EQ(e[2], "verification.degraded_sigma = 0: must be a finite number > 0");
  EXPECT_EQ(e[3], "verification.degraded_projection_px = -2: must be a finite number >= 0");
  EXPECT_EQ(e[4],
            "verification.drifted_projection_px = -3: must be finite and >= "
            "verification.degraded_projection_px = -2");
  EXPECT_EQ(e[5], "verification.min_views_for_refit = 2: must be >= 3");
  EXPECT_EQ(e[6].rfind("verification.lm.", 0), 0u) << e[6];
  // Just inside every rule.
  VerificationOptions edge;
  edge.residual_ratio_degraded = 1.001;
  edge.residual_ratio_drifted = 1.002;
  edge.degraded_sigma = edge.drifted_sigma = 0.001;
  edge.degraded_projection_px = edge.drifted_projection_px = 0;
  edge.min_views_for_refit = 3;
  EXPECT_TRUE(edge.Validate().empty());
}

}  // namespace
}  // namespace calibd
