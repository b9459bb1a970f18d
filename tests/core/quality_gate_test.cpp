#include "core/quality_gate.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>

#include "core/calibration.h"
#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

using testing::MantaSize;
using testing::SeedCamera;

QualityFigures GoodFigures() {
  QualityFigures f;
  f.usable = true;
  f.num_views = 15;
  f.num_views_total = 15;
  f.coverage = 0.9;
  f.num_corners_considered = 1320;
  f.held_out_ok = true;
  f.held_out_rms_px = 0.15;
  f.training_rms_px = 0.14;
  f.uncertainty_ok = true;
  f.corner_projection_std_px = 0.1;
  return f;
}

std::vector<std::string> Messages(const QualityVerdict& v) {
  std::vector<std::string> out;
  for (const auto& r : v.Reasons()) out.push_back(r.message);
  return out;
}

TEST(QualityGate, CoverageCountsCellsHoldingACorner) {
  CalibrationData d;
  d.image_size = {800, 600};
  CalibrationView v;
  v.corners_px = {{0, 0}, {10, 10}, {799, 599}, {-5, 10}, {900, 10}};  // 2 outside the image
  v.p_in_board.resize(v.corners_px.size());
  d.views.push_back(v);
  EXPECT_DOUBLE_EQ(ImageCoverage(d, 8, 6), 2.0 / 48);
  // Every cell centre, spread over two views: full coverage.
  CalibrationData all;
  all.image_size = {800, 600};
  all.views.resize(2);
  for (int r = 0; r < 6; ++r) {
    for (int c = 0; c < 8; ++c) {
      auto& view = all.views[(r + c) % 2];
      view.corners_px.push_back({(c + 0.5) * 100, (r + 0.5) * 100});
      view.p_in_board.push_back({0, 0, 0});
    }
  }
  EXPECT_DOUBLE_EQ(ImageCoverage(all, 8, 6), 1.0);
  EXPECT_DOUBLE_EQ(ImageCoverage(all, 16, 12), 48.0 / 192);
  EXPECT_DOUBLE_EQ(ImageCoverage(CalibrationData{}, 8, 6), 0.0);
}

TEST(QualityGate, GoodFiguresPass) {
  const QualityVerdict v = EvaluateQualityGate(GoodFigures(), {});
  EXPECT_TRUE(v.evaluated);
  EXPECT_TRUE(v.pass);
  EXPECT_STREQ(v.Name(), "pass");
  EXPECT_TRUE(v.Reasons().empty());
  ASSERT_EQ(v.checks.size(), 7u);
  EXPECT_EQ(v.checks[2].message, "held_out_rms_px = 0.15: within <= 1");
}

TEST(QualityGate, EveryFailedFigureIsAReasonWithValueAndLimit) {
  QualityFigures f = GoodFigures();
  f.num_views = 6;
  f.num_views_total = 8;
  f.num_views_rejected = 2;
  f.coverage = 0.4;
  f.held_out_rms_px = 1.4;
  f.training_rms_px = 0.5;
  f.corner_projection_std_px = 1.2;
  f.num_corners_considered = 528;
  f.num_corners_rejected = 20;
  const QualityVerdict v = EvaluateQualityGate(f, {});
  EXPECT_FALSE(v.pass);
  EXPECT_STREQ(v.Name(), "fail");
  EXPECT_EQ(Messages(v),
            (std::vector<std::string>{"views = 6: must be >= 10", "coverage = 0.4: must be >= 0.6",
                                      "held_out_rms_px = 1.4: must be <= 1",
                                      "held_out_over_training = 2.8: must be <= 1.3",
                                      "corner_projection_std_px = 1.2: must be <= 1",
                                      "outlier_corner_fraction = 0.03788: must be <= 0.03",
                                      "rejected_view_fraction = 0.25: must be <= 0.2"}));
  const auto reasons = v.Reasons();
  EXPECT_EQ(reasons[0].figure, "views");
  EXPECT_EQ(reasons[0].value, 6);
  EXPECT_EQ(reasons[0].limit, 10);
  EXPECT_EQ(reasons[0].rule, ">=");
  // Looser limits pass the same figures.
  QualityGateOptions loose;
  loose.min_views = 6;
  loose.min_coverage = 0.4;
  loose.max_held_out_rms_px = 1.5;
  loose.max_held_out_over_training = 3;
  loose.max_corner_projection_std_px = 1.5;
  loose.max_outlier_corner_fraction = 0.05;
  loose.max_rejected_view_fraction = 0.25;
  EXPECT_TRUE(EvaluateQualityGate(f, loose).pass)
      << ::testing::PrintToString(Messages(EvaluateQualityGate(f, loose)));
}

// A result's reasons come in two forms (the gate's checks, a verification's strings); every
// reader shows both by their text, and anything else as escaped, bounded JSON.
TEST(QualityGate, ReasonTextReadsBothForms) {
  GateCheck check;
  check.figure = "views";
  check.message = "views = 9: must be >= 10";
  EXPECT_EQ(VerdictReasonMessage(nlohmann::json(check)), check.message);
  EXPECT_EQ(VerdictReasonText(nlohmann::json(check)), check.message);
  EXPECT_EQ(VerdictReasonMessage("drifted: fx moved"), "drifted: fx moved");
  EXPECT_EQ(VerdictReasonMessage(nlohmann::json(5)), std::nullopt);
  EXPECT_EQ(VerdictReasonMessage(nlohmann::json({{"figure", "views"}})), std::nullopt);
  EXPECT_EQ(VerdictReasonMessage(nlohmann::json({{"message", 1}})), std::nullopt);
  EXPECT_EQ(VerdictReasonText(nlohmann::json({{"message", 1}})), "{\"message\":1}");
  EXPECT_EQ(VerdictReasonText(nlohmann::json({{"x", "a\nb"}})), "{\"x\":\"a\\nb\"}");
  const std::string huge = VerdictReasonText(nlohmann::json::array({std::string(1000, 'a')}));
  EXPECT_EQ(huge.size(), 203u);
  EXPECT_EQ(huge.substr(200), "...");
}

TEST(QualityGate, FiguresNotComputedFail) {
  QualityFigures f = GoodFigures();
  f.held_out_ok = false;
  f.held_out_error = "not computed for the paper method";
  f.uncertainty_ok = false;
  f.uncertainty_error = "singular";
  EXPECT_EQ(Messages(EvaluateQualityGate(f, {})),
            (std::vector<std::string>{
                "held_out_rms_px: not computed (not computed for the paper method)",
                "held_out_over_training: not computed (not computed for the paper method)",
                "corner_projection_std_px: not computed (singular)"}));
  f.usable = false;
  EXPECT_EQ(
      Messages(EvaluateQualityGate(f, {})),
      (std::vector<std::string>{"usable = false: the calibration produced no usable result"}));
}

TEST(QualityGate, InvalidOptionsAreNamed) {
  QualityGateOptions o;
  o.min_coverage = 2;
  o.coverage_cols = 0;
  o.max_held_out_over_training = 0.9;
  EXPECT_EQ(o.Validate(),
            (std::vector<std::string>{"gate.min_coverage = 2: must be in [0, 1]",
                                      "gate.coverage_cols = 0: must be in [1, 64]",
                                      "gate.max_held_out_over_training = 0.9: must be >= 1"}));
}

CalibrationData Views(int num_views, unsigned seed, const CameraIntrinsics& camera = SeedCamera(),
                      double noise_px = 0.1) {
  const BoardSpec board;
  const auto poses = testing::SyntheticPoses(camera, MantaSize(), board, num_views, seed);
  return testing::SyntheticData(camera, MantaSize(), board, poses, noise_px, seed + 1);
}

TEST(QualityGate, CalibrateOnGoodDataPassesAndReportsHeldOutNextToTraining) {
  CalibrationOptions o;
  o.method = CalibrationMethod::kLm;
  const CalibrationResult r = Calibrate(Views(15, 11), o);
  ASSERT_TRUE(r.usable) << r.error;
  const nlohmann::json j = r;
  std::printf(
      "[ measured ] 15 good views: training %.4f px, held-out %.4f px (x%.3f), coverage "
      "%.2f, corner projection std %.3f px, fixed %zu, verdict %s\n",
      r.validation.training_rms_px, r.validation.held_out_rms_px,
      r.validation.held_out_rms_px / r.validation.training_rms_px, r.coverage,
      r.verdict.checks[4].value, r.fixed_parameters.size(), r.verdict.Name());
  for (const auto& f : r.fixed_parameters)
    std::printf("[ measured ] fixed %s: %s\n", f.name.c_str(), f.reason.c_str());
  EXPECT_TRUE(r.verdict.pass) << j["verdict_reasons"].dump();
  EXPECT_EQ(j["verdict"], "pass");
  EXPECT_TRUE(j["verdict_reasons"].empty());
  EXPECT_EQ(j["quality_gate"]["checks"].size(), 7u);
  // The goal: held-out within 20% of training on good data.
  EXPECT_LE(r.validation.held_out_rms_px, 1.2 * r.validation.training_rms_px);
}

TEST(QualityGate, FewViewsFailWithTheReason) {
  CalibrationOptions o;
  o.method = CalibrationMethod::kLm;
  const CalibrationResult r = Calibrate(Views(5, 12), o);
  ASSERT_TRUE(r.usable) << r.error;
  EXPECT_FALSE(r.verdict.pass);
  const auto reasons = r.verdict.Reasons();
  ASSERT_FALSE(reasons.empty());
  EXPECT_EQ(reasons[0].message, "views = 5: must be >= 10");
  const nlohmann::json j = r;
  EXPECT_EQ(j["verdict"], "fail");
  EXPECT_EQ(j["verdict_reasons"][0]["figure"], "views");
  EXPECT_EQ(j["verdict_reasons"][0]["value"], 5);
  EXPECT_EQ(j["verdict_reasons"][0]["limit"], 10);
}

TEST(QualityGate, ThePaperMethodFailsForWantOfEvidence) {
  CalibrationOptions o;
  o.method = CalibrationMethod::kPaper;
  o.qpso.max_iterations = 50;
  const CalibrationResult r = Calibrate(Views(12, 13), o);
  ASSERT_TRUE(r.usable) << r.error;
  EXPECT_FALSE(r.outliers.run);
  EXPECT_FALSE(r.verdict.pass);
  EXPECT_EQ(Messages(r.verdict).front(),
            "held_out_rms_px: not computed (not computed for the paper method: its extrinsics are "
            "held fixed, not estimated)");
}

// Undetermined parameters are fixed, with the reason; determined ones are kept.
TEST(QualityGate, K3FromFewViewsIsFixedAndAStrongK3IsKept) {
  CalibrationOptions o;
  o.method = CalibrationMethod::kLm;
  o.estimate_k3 = true;
  const CalibrationResult few = Calibrate(Views(4, 14), o);
  ASSERT_TRUE(few.usable) << few.error;
  int k3 = -1;
  for (size_t i = 0; i < few.fixed_parameters.size(); ++i) {
    const FixedParameter& f = few.fixed_parameters[i];
    std::printf("[ measured ] 4 views with k3 requested: fixed %s (%s)\n", f.name.c_str(),
                f.reason.c_str());
    EXPECT_GT(f.std, 0.5 * std::abs(f.estimate)) << f.name;
    EXPECT_EQ(few.intrinsics.ToArray()[std::find(CameraIntrinsics::kParamNames.begin(),
                                                 CameraIntrinsics::kParamNames.end(), f.name) -
                                       CameraIntrinsics::kParamNames.begin()],
              0.0);
    if (f.name == "k3") k3 = static_cast<int>(i);
  }
  ASSERT_GE(k3, 0);
  EXPECT_EQ(std::count(few.free_parameters.begin(), few.free_parameters.end(), "k3"), 0);
  EXPECT_EQ(std::count(few.requested_parameters.begin(), few.requested_parameters.end(), "k3"), 1);
  EXPECT_EQ(few.free_parameters.size() + few.fixed_parameters.size(),
            few.requested_parameters.size());
  const nlohmann::json j = few;
  EXPECT_EQ(j["fixed_parameters"][k3]["name"], "k3");
  EXPECT_NE(j["fixed_parameters"][k3]["reason"].get<std::string>().find("cannot tell it from 0"),
            std::string::npos);

  CameraIntrinsics wide = SeedCamera();
  wide.k1 = -0.3;
  wide.k2 = 0.15;
  wide.k3 = -0.2;
  const CalibrationResult many = Calibrate(Views(20, 15, wide), o);
  ASSERT_TRUE(many.usable) << many.error;
  for (const auto& f : many.fixed_parameters) EXPECT_NE(f.name, "k3") << f.reason;
  EXPECT_NEAR(many.intrinsics.k3, -0.2, 0.1);
  // Fixing turned off keeps every requested parameter.
  o.fixing.enabled = false;
  const CalibrationResult kept = Calibrate(Views(4, 14), o);
  EXPECT_TRUE(kept.fixed_parameters.empty());
  EXPECT_EQ(kept.free_parameters, kept.requested_parameters);
}

}  // namespace
}  // namespace calibd
