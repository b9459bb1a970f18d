#include "core/calibration.h"

#include <gtest/gtest.h>

#include "runtime/thread_pool.h"
#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

using testing::MantaSize;
using testing::SeedCamera;

// 15 views, 0.1 px corner noise: the set the goals are stated on.
const CalibrationData& FifteenViews() {
  static const CalibrationData data = [] {
    const BoardSpec board;
    const auto poses = testing::SyntheticPoses(SeedCamera(), MantaSize(), board, 15, 11);
    return testing::SyntheticData(SeedCamera(), MantaSize(), board, poses, 0.1, 2);
  }();
  return data;
}

CalibrationResult RunMethod(CalibrationMethod method, Executor* executor = nullptr,
                            std::optional<CameraIntrinsics> start = std::nullopt) {
  CalibrationOptions o;
  o.method = method;
  o.initial_intrinsics = start;
  return Calibrate(FifteenViews(), o, executor);
}

// The fit alone: the uncertainty and the held-out validation run after it and cannot change
// it (ResultJsonCarriesTheSchema checks them), so the tests that compare fits skip them.
CalibrationResult FitOnly(CalibrationMethod method, Executor* executor = nullptr,
                          std::optional<CameraIntrinsics> start = std::nullopt) {
  CalibrationOptions o;
  o.method = method;
  o.initial_intrinsics = start;
  o.estimate_uncertainty = false;
  o.validate = false;
  return Calibrate(FifteenViews(), o, executor);
}

TEST(Calibration, LmAndHybridAgreeAndRecoverTheTruth) {
  ThreadPool pool(2);
  const CalibrationResult lm = RunMethod(CalibrationMethod::kLm);
  const CalibrationResult hybrid = RunMethod(CalibrationMethod::kHybrid, &pool);
  ASSERT_TRUE(lm.usable) << lm.error;
  ASSERT_TRUE(hybrid.usable) << hybrid.error;
  EXPECT_EQ(lm.termination, CalibrationTermination::kConverged);
  EXPECT_NEAR(hybrid.rms_px / lm.rms_px, 1.0, 1e-6)
      << lm.BriefReport() << " / " << hybrid.BriefReport();
  const CameraIntrinsics truth = SeedCamera();
  for (const auto* r : {&lm, &hybrid}) {
    EXPECT_NEAR(r->intrinsics.fx_px, truth.fx_px, 1e-3 * truth.fx_px);
    EXPECT_NEAR(r->intrinsics.fy_px, truth.fy_px, 1e-3 * truth.fy_px);
    EXPECT_NEAR(r->intrinsics.cx_px, truth.cx_px, 2.0);
    EXPECT_NEAR(r->intrinsics.cy_px, truth.cy_px, 2.0);
    // 0.1 px noise per coordinate: the RMS per corner is about sqrt(2) * 0.1 px.
    EXPECT_NEAR(r->rms_px, 0.1 * std::sqrt(2.0), 0.02);
  }
  ASSERT_EQ(hybrid.views.size(), 15u);
  EXPECT_EQ(hybrid.num_points, 15 * 88);
}

TEST(Calibration, QpsoAloneReachesTheLeastSquaresOptimumWithinThePapersBudget) {
  ThreadPool pool(2);
  const CalibrationResult lm = FitOnly(CalibrationMethod::kLm);
  const CalibrationResult qpso = FitOnly(CalibrationMethod::kQpso, &pool);
  ASSERT_TRUE(qpso.usable) << qpso.error;
  EXPECT_EQ(qpso.particles, 50);
  EXPECT_EQ(qpso.iterations, 600);
  EXPECT_LE(qpso.rms_px, 1.02 * lm.rms_px) << qpso.BriefReport() << " vs " << lm.BriefReport();
  // No LM phase ran.
  EXPECT_TRUE(qpso.lm_report.empty());
}

TEST(Calibration, HybridReachesTheOptimumFromABadStart) {
  ThreadPool pool(2);
  const CalibrationResult lm = FitOnly(CalibrationMethod::kLm);
  for (double focal : {1.3, 0.7}) {
    for (double pp : {100.0, -100.0}) {
      CameraIntrinsics bad = SeedCamera();
      bad.fx_px *= focal;
      bad.fy_px *= focal;
      bad.cx_px += pp;
      bad.cy_px += pp;
      bad.k1 = bad.k2 = bad.p1 = bad.p2 = 0.0;
      const CalibrationResult qpso = FitOnly(CalibrationMethod::kQpso, &pool, bad);
      const CalibrationResult hybrid = FitOnly(CalibrationMethod::kHybrid, &pool, bad);
      EXPECT_GT(hybrid.initial_rms_px, 10 * lm.rms_px);
      EXPECT_NEAR(hybrid.rms_px / lm.rms_px, 1.0, 1e-6) << "focal x" << focal << " pp " << pp;
      EXPECT_LE(qpso.rms_px, 1.02 * lm.rms_px) << "focal x" << focal << " pp " << pp;
    }
  }
}

TEST(Calibration, PaperMethodFollowsTheSeedProcedure) {
  const CalibrationResult paper = RunMethod(CalibrationMethod::kPaper);
  ASSERT_TRUE(paper.usable) << paper.error;
  EXPECT_EQ(paper.free_parameters,
            (std::vector<std::string>{"fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2"}));
  // Table 1: the start, then every 100 iterations up to 600.
  ASSERT_EQ(paper.history.size(), 7u);
  for (int i = 0; i < 7; ++i) EXPECT_EQ(paper.history[i].iteration, 100 * i);
  // The start has zero distortion, as in the paper.
  for (int k = CameraIntrinsics::kK1; k <= CameraIntrinsics::kK3; ++k) {
    EXPECT_EQ(paper.history[0].params[k], 0.0);
  }
  for (int i = 1; i < 7; ++i) {
    EXPECT_LE(paper.history[i].fitness_px2, paper.history[i - 1].fitness_px2);
  }
  // Extrinsics stay fixed: the views' poses are the start's (Zhang's), not re-solved.
  const CalibrationResult lm = RunMethod(CalibrationMethod::kLm);
  EXPECT_FALSE(paper.views[0].pose.tvec_mm.isApprox(lm.views[0].pose.tvec_mm, 1e-6));
  EXPECT_EQ(paper.intrinsics.k3, 0.0);
  EXPECT_LT(paper.rms_px, paper.initial_rms_px);
  EXPECT_EQ(paper.num_evaluations, 50 * 601);
}

TEST(Calibration, PaperMethodOnOneViewFitsItAndNotTheOthers) {
  CalibrationOptions o;
  o.method = CalibrationMethod::kPaper;
  o.paper_views = {3};
  const CalibrationResult r = Calibrate(FifteenViews(), o);
  ASSERT_TRUE(r.usable) << r.error;
  EXPECT_EQ(r.training_views, std::vector<int>{3});
  EXPECT_EQ(r.num_evaluations, 50 * 601);
  // The seed's trap: a low error on the training image, a much larger one elsewhere.
  EXPECT_LT(r.training_rms_px, 0.5 * r.rms_px);
  EXPECT_NEAR(r.views[3].rms_px, r.training_rms_px, 1e-9);

  o.paper_views = {15};
  const CalibrationResult bad = Calibrate(FifteenViews(), o);
  EXPECT_EQ(bad.termination, CalibrationTermination::kInvalidInput);
  EXPECT_EQ(bad.error, "calibration.paper_views: view 15 does not exist (15 views)");
  o.method = CalibrationMethod::kLm;
  o.paper_views = {1};
  EXPECT_EQ(Calibrate(FifteenViews(), o).error,
            "calibration.paper_views: only the paper method takes training views");
}

TEST(Calibration, BitIdenticalForTheSameSeedWhateverTheThreads) {
  ThreadPool pool(2);
  CalibrationOptions o;
  o.method = CalibrationMethod::kQpso;
  o.qpso.max_iterations = 120;
  const CalibrationResult a = Calibrate(FifteenViews(), o, nullptr);
  const CalibrationResult b = Calibrate(FifteenViews(), o, &pool);
  EXPECT_EQ(a.intrinsics.ToArray(), b.intrinsics.ToArray());
  EXPECT_EQ(a.sse_px2, b.sse_px2);
  o.qpso.seed = 2;
  const CalibrationResult c = Calibrate(FifteenViews(), o, &pool);
  EXPECT_NE(a.intrinsics.ToArray(), c.intrinsics.ToArray());
}

TEST(Calibration, CancelledByTheStopSignal) {
  std::stop_source stop;
  CalibrationOptions o;
  o.method = CalibrationMethod::kHybrid;
  int calls = 0;
  const CalibrationResult r = Calibrate(
      FifteenViews(), o, nullptr,
      [&](const CalibrationProgress& p) {
        if (p.phase == "qpso" && p.iteration == 10) stop.request_stop();
        ++calls;
      },
      stop.get_token());
  EXPECT_EQ(r.termination, CalibrationTermination::kCancelled);
  EXPECT_TRUE(r.usable);  // the best point verified so far
  EXPECT_LT(calls, 20);
}

TEST(Calibration, InvalidOptionsAndDataAreReportedTogether) {
  CalibrationOptions o;
  o.qpso.num_particles = 0;
  o.qpso.alpha_end = 2.0;
  CalibrationData empty;
  empty.image_size = MantaSize();
  const CalibrationResult r = Calibrate(empty, o);
  EXPECT_EQ(r.termination, CalibrationTermination::kInvalidInput);
  EXPECT_FALSE(r.usable);
  EXPECT_EQ(r.error,
            "calibration.particles = 0: must be in [1, 100000]\n"
            "calibration.alpha_end = 2: must be in (0, 1.781)\n"
            "views: no views to calibrate from");
}

TEST(Calibration, ResultJsonCarriesTheSchema) {
  const CalibrationResult lm = RunMethod(CalibrationMethod::kLm);
  const nlohmann::json j = lm;
  EXPECT_EQ(j["schema"], "calibd.calibration/1");
  EXPECT_EQ(j["image_size"], nlohmann::json::array({1624, 1234}));
  EXPECT_EQ(j["board"]["cols"], 11);
  EXPECT_DOUBLE_EQ(j["camera_matrix"][0][0].get<double>(), lm.intrinsics.fx_px);
  EXPECT_DOUBLE_EQ(j["camera_matrix"][1][2].get<double>(), lm.intrinsics.cy_px);
  EXPECT_EQ(j["distortion"].size(), 5u);
  EXPECT_EQ(j["views"].size(), 15u);
  EXPECT_TRUE(j["views"][0].contains("tvec_mm"));
  // The observed corners of each whole-board view, so a report can draw residuals later.
  ASSERT_EQ(j["views"][0]["corners_px"].size(), 88u);
  EXPECT_EQ(j["views"][0]["corners_px"][0].size(), 2u);
  EXPECT_EQ(j["views"][14]["corners_px"].size(), 88u);
  EXPECT_TRUE(j["initial"].contains("rms_px"));
  EXPECT_EQ(j["method"], "lm");
  // Uncertainty and held-out validation come with every least-squares result.
  ASSERT_TRUE(lm.uncertainty.ok) << lm.uncertainty.error;
  ASSERT_TRUE(lm.validation.ok) << lm.validation.error;
  EXPECT_GT(j["uncertainty"]["std"]["fx"].get<double>(), 0.0);
  EXPECT_EQ(j["uncertainty"]["std"]["skew"].get<double>(), 0.0);  // not estimated
  EXPECT_NEAR(j["validation"]["held_out_rms_px"].get<double>(), lm.rms_px, 0.2 * lm.rms_px);
  EXPECT_EQ(j["validation"]["leave_one_view_out"].size(), 15u);
  // Outliers (none in this clean set), fixed parameters and the quality gate's verdict.
  EXPECT_EQ(j["outliers"]["run"], true);
  EXPECT_EQ(j["outliers"]["num_corners_rejected"], 0);
  EXPECT_TRUE(j["outliers"]["views"].empty());
  EXPECT_TRUE(j["fixed_parameters"].is_array());
  EXPECT_EQ(j["requested_parameters"].size(),
            j["free_parameters"].size() + j["fixed_parameters"].size());
  EXPECT_EQ(j["verdict"], "pass") << j["verdict_reasons"].dump();
  EXPECT_TRUE(j["verdict_reasons"].empty());
  EXPECT_GT(j["coverage"].get<double>(), 0.6);
  // The paper method says why it has none.
  const nlohmann::json p = RunMethod(CalibrationMethod::kPaper);
  EXPECT_EQ(p["verdict"], "fail");
  EXPECT_FALSE(p["verdict_reasons"].empty());
  EXPECT_FALSE(p.contains("outliers") && p["outliers"]["run"].get<bool>());
  EXPECT_EQ(p["uncertainty"]["ok"], false);
  EXPECT_NE(p["validation"]["error"].get<std::string>().find("not computed for the paper method"),
            std::string::npos);
}

}  // namespace
}  // namespace calibd
