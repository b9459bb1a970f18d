// The model-selection rule (core/model_selection.h) on made-up figures: the simplest adequate
// candidate wins; a candidate worse on every held-out view is not adequate, one whose
// difference is noise is; halves that disagree beyond their noise rule a candidate out; nothing
// validated still gives a choice and says why. The rendered sets are in lens_model_test.cpp.
#include "core/model_selection.h"

#include <string>
#include <vector>

#include <gtest/gtest.h>

namespace calibd {
namespace {

ModelCandidate Candidate(LensModel model, int params, double held_out_rms_px,
                         double split_half_ratio = 1.0) {
  ModelCandidate c;
  c.model = model;
  c.usable = c.validated = true;
  c.num_free_parameters = params;
  c.training_rms_px = 0.95 * held_out_rms_px;
  c.held_out_rms_px = held_out_rms_px;
  c.split_half_run = true;
  c.split_half_difference_px = 0.05 * split_half_ratio;
  c.split_half_predicted_px = 0.05;
  c.split_half_ratio = split_half_ratio;
  c.verdict = "pass";
  return c;
}

// 20 views of 50 corners, each view's held-out RMS `base` times (1 + the view's factor).
std::vector<HeldOutView> Views(double base, const std::vector<double>& factors) {
  std::vector<HeldOutView> v;
  for (size_t i = 0; i < factors.size(); ++i) {
    v.push_back({"view" + std::to_string(i), 50, base * (1.0 + factors[i])});
  }
  return v;
}

std::vector<double> Noise(double amplitude) {  // alternating +-, mean 0
  std::vector<double> f;
  for (int i = 0; i < 20; ++i) f.push_back((i % 2 ? 1 : -1) * amplitude * (1 + (i % 3)));
  return f;
}

TEST(ModelSelectionTest, TheSimplestNotSignificantlyWorseCandidateWins) {
  // rational is better by noise only: view by view the difference changes sign.
  const std::vector<ModelCandidate> c = {Candidate(LensModel::kOpenCv5, 8, 0.0101),
                                         Candidate(LensModel::kRational, 11, 0.0100)};
  const ModelSelection s =
      JudgeCandidates(c, {Views(0.0100, Noise(0.02)), Views(0.0100, std::vector<double>(20, 0.0))},
                      ModelSelectionOptions{});
  EXPECT_EQ(s.best_held_out, LensModel::kRational);
  EXPECT_EQ(s.chosen, LensModel::kOpenCv5) << s.reason;
  EXPECT_TRUE(s.candidates[0].adequate) << s.candidates[0].assessment;
  EXPECT_LT(s.candidates[0].excess_sigma, 2.0);
  EXPECT_EQ(s.candidates[0].num_views_compared, 20);
  EXPECT_NE(s.reason.find("not significantly worse than rational"), std::string::npos) << s.reason;
}

TEST(ModelSelectionTest, ACandidateWorseOnEveryViewIsNotAdequate) {
  // opencv5 leaves 10% more held-out error on every view (with some spread): significant.
  std::vector<double> worse;
  for (int i = 0; i < 20; ++i) worse.push_back(0.05 + 0.01 * (i % 4));
  const std::vector<ModelCandidate> c = {Candidate(LensModel::kOpenCv5, 8, 0.0110),
                                         Candidate(LensModel::kRational, 11, 0.0100)};
  const ModelSelection s =
      JudgeCandidates(c, {Views(0.0100, worse), Views(0.0100, std::vector<double>(20, 0.0))},
                      ModelSelectionOptions{});
  EXPECT_EQ(s.chosen, LensModel::kRational) << s.reason;
  EXPECT_FALSE(s.candidates[0].adequate);
  EXPECT_GT(s.candidates[0].excess_sigma, 2.0);
  EXPECT_GT(s.candidates[0].held_out_excess, 0.1);
  EXPECT_NE(s.candidates[0].assessment.find("significantly worse"), std::string::npos)
      << s.candidates[0].assessment;
  EXPECT_NE(s.reason.find("simpler and not adequate: opencv5"), std::string::npos) << s.reason;
}

TEST(ModelSelectionTest, AnExcessTooSmallToMatterIsNotCountedWhateverItsSignificance) {
  // 0.2% more on every view: highly significant, below min_relative_excess (1%).
  const std::vector<ModelCandidate> c = {Candidate(LensModel::kOpenCv5, 8, 0.01001),
                                         Candidate(LensModel::kRational, 11, 0.0100)};
  std::vector<double> tiny;
  for (int i = 0; i < 20; ++i) tiny.push_back(0.001 + 0.0001 * (i % 3));
  const ModelSelection s =
      JudgeCandidates(c, {Views(0.0100, tiny), Views(0.0100, std::vector<double>(20, 0.0))}, {});
  EXPECT_GT(s.candidates[0].excess_sigma, 2.0);
  EXPECT_EQ(s.chosen, LensModel::kOpenCv5) << s.reason;
}

TEST(ModelSelectionTest, HalvesThatDisagreeBeyondTheirNoiseRuleACandidateOut) {
  const std::vector<ModelCandidate> c = {Candidate(LensModel::kOpenCv5, 8, 0.0100, 6.0),
                                         Candidate(LensModel::kRational, 11, 0.0100, 1.1)};
  const ModelSelection s = JudgeCandidates(
      c, {Views(0.0100, Noise(0.01)), Views(0.0100, Noise(0.01))}, ModelSelectionOptions{});
  EXPECT_EQ(s.chosen, LensModel::kRational) << s.reason;
  EXPECT_FALSE(s.candidates[0].adequate);
  EXPECT_NE(s.candidates[0].assessment.find("inconsistent"), std::string::npos)
      << s.candidates[0].assessment;
}

TEST(ModelSelectionTest, TiesInParametersGoToTheEarlierCandidate) {
  const std::vector<ModelCandidate> c = {Candidate(LensModel::kOpenCv5, 8, 0.0100),
                                         Candidate(LensModel::kFisheye, 8, 0.0100)};
  const auto v = Views(0.0100, std::vector<double>(20, 0.0));
  EXPECT_EQ(JudgeCandidates(c, {v, v}, {}).chosen, LensModel::kOpenCv5);
  EXPECT_EQ(JudgeCandidates({c[1], c[0]}, {v, v}, {}).chosen, LensModel::kFisheye);
}

TEST(ModelSelectionTest, UnusableCandidatesAreReportedAndSkipped) {
  ModelCandidate broken = Candidate(LensModel::kOpenCv5, 8, 0.0);
  broken.usable = broken.validated = false;
  broken.error = "Levenberg-Marquardt failed";
  const std::vector<ModelCandidate> c = {broken, Candidate(LensModel::kFisheye, 8, 0.0100)};
  const ModelSelection s =
      JudgeCandidates(c, {{}, Views(0.0100, std::vector<double>(20, 0.0))}, {});
  EXPECT_EQ(s.chosen, LensModel::kFisheye);
  EXPECT_EQ(s.candidates[0].assessment, "not usable: Levenberg-Marquardt failed");
  const std::string table = ModelSelectionTable(s);
  EXPECT_NE(table.find("opencv5          8  not usable: Levenberg-Marquardt failed"),
            std::string::npos)
      << table;
  EXPECT_NE(table.find("yes, chosen"), std::string::npos) << table;
}

TEST(ModelSelectionTest, NothingValidatedStillChoosesAndSaysWhy) {
  ModelCandidate a = Candidate(LensModel::kOpenCv5, 8, 0.0);
  a.validated = false;
  a.error = "too few views";
  const ModelSelection s = JudgeCandidates({a}, {{}}, {});
  EXPECT_EQ(s.chosen, LensModel::kOpenCv5);
  EXPECT_NE(s.reason.find("no candidate could be validated"), std::string::npos) << s.reason;
}

TEST(ModelSelectionTest, OptionsAreChecked) {
  ModelSelectionOptions o;
  EXPECT_TRUE(o.Validate().empty());
  o.candidates = {LensModel::kRational, LensModel::kRational};
  o.significance_sigma = 0;
  o.min_relative_excess = 1;
  o.max_split_half_ratio = 0.5;
  const std::vector<std::string> e = o.Validate();
  ASSERT_EQ(e.size(), 4u);
  EXPECT_EQ(e[0], "model_selection.candidates: rational is named twice");
  EXPECT_EQ(e[1], "model_selection.significance_sigma = 0: must be > 0");
  EXPECT_EQ(e[2], "model_selection.min_relative_excess = 1: must be in [0, 1)");
  EXPECT_EQ(e[3], "model_selection.max_split_half_ratio = 0.5: must be >= 1");
  o.candidates.clear();
  EXPECT_EQ(o.Validate()[0], "model_selection.candidates: must name at least one model");
}

TEST(ModelSelectionTest, JsonRoundTrips) {
  const std::vector<ModelCandidate> c = {Candidate(LensModel::kOpenCv5, 8, 0.0101),
                                         Candidate(LensModel::kThinPrism, 15, 0.0100)};
  const auto v = Views(0.0100, Noise(0.02));
  const ModelSelection s = JudgeCandidates(c, {v, v}, {});
  const nlohmann::json j = s;
  EXPECT_EQ(j["chosen"], "opencv5");
  EXPECT_EQ(j["candidates"][1]["model"], "thin_prism");
  EXPECT_EQ(nlohmann::json(j.get<ModelSelection>()), j);
  nlohmann::json bad = j;
  bad["candidates"][0]["model"] = "pinhole";
  EXPECT_THROW(bad.get<ModelSelection>(), nlohmann::json::exception);
}

}  // namespace
}  // namespace calibd
