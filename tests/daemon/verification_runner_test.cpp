// The verification runner without a camera: when a periodic verification is due; frames of
// another size than the active calibration's end the verification with an error summary and
// a `drift` event (and leave the trend alone); without a calibration a periodic one does not
// start; the restored trend's newest entry is the latest verification.
#include "daemon/verification_runner.h"

#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "daemon/state_store.h"
#include "tests/daemon/daemon_harness.h"

namespace calibd {
namespace {

using json = nlohmann::json;

json ActiveJson() {
  return {{"schema", "calibd.calibration/1"},
          {"usable", true},
          {"method", "lm"},
          {"termination", "converged"},
          {"image_size", {1624, 1234}},
          {"board", {{"cols", 11}, {"rows", 8}, {"square_mm", 30.0}}},
          {"intrinsics", {{"fx", 1200.0}, {"fy", 1201.0}, {"cx", 812.0}, {"cy", 617.0}}},
          {"free_parameters", {"fx", "fy", "cx", "cy"}},
          {"rms_px", 0.25},
          {"id", "20261217T120000.000Z"},
          {"activated_at", "2026-12-17T12:00:00.000Z"},
          {"verdict", "pass"},
          {"verdict_reasons", json::array()}};
}

// The store's typed form of it (what the service hands the runner).
std::shared_ptr<const CalibrationDocument> ActiveDocument() {
  auto document = std::make_shared<CalibrationDocument>();
  std::string error;
  EXPECT_TRUE(CalibrationDocumentFromJson(ActiveJson(), document.get(), &error)) << error;
  return document;
}

class VerificationRunnerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string error;
    auto store = StateStore::Open(dir_.path() + "/state", &error);
    ASSERT_TRUE(store) << error;
    store_ = std::make_unique<StateStore>(std::move(*store));
  }
  VerificationRunner Runner(double every_s) {
    VerificationRunner::Options options;
    options.every_s = every_s;
    options.views = 3;
    return VerificationRunner(options, store_.get(), &events_);
  }

  calibd::testing::TempDir dir_{"verification-runner"};
  std::unique_ptr<StateStore> store_;
  std::vector<std::pair<std::string, json>> published_;
  EventQueue events_{
      [this](const std::string& kind, const json& data) { published_.emplace_back(kind, data); }};
};

TEST_F(VerificationRunnerTest, APeriodicVerificationIsDueOnlyWithAPeriodAnActiveOneAndAnIdleState) {
  EXPECT_FALSE(Runner(0.0).PeriodicDueLocked(true, true));
  EXPECT_FALSE(Runner(60.0).PeriodicDueLocked(true, false));
  EXPECT_FALSE(Runner(60.0).PeriodicDueLocked(false, true));
  EXPECT_TRUE(Runner(60.0).PeriodicDueLocked(true, true));  // none ran yet
}

TEST_F(VerificationRunnerTest, WithoutACalibrationAPeriodicVerificationDoesNotStart) {
  VerificationRunner runner = Runner(60.0);
  const CaptureFrame frame{1, 0.0, ""};
  EXPECT_FALSE(
      runner.FeedLocked(false, nullptr, frame, ImageSize{1624, 1234}, false, BoardDetection{}));
  EXPECT_FALSE(runner.ProgressLocked());
  EXPECT_FALSE(runner.SummaryLocked());
  events_.Flush();
  EXPECT_TRUE(published_.empty());
}

TEST_F(VerificationRunnerTest, FramesOfAnotherSizeEndTheVerificationWithAnErrorAndADriftEvent) {
  VerificationRunner runner = Runner(0.0);
  runner.BeginRequestLocked(ActiveDocument());
  const CaptureFrame frame{1, 0.0, ""};
  EXPECT_TRUE(runner.FeedLocked(true, ActiveDocument(), frame, ImageSize{640, 480}, false,
                                BoardDetection{}));
  ASSERT_TRUE(runner.SummaryLocked());
  const json summary = *runner.SummaryLocked();
  EXPECT_TRUE(summary["verdict"].is_null());
  EXPECT_NE(summary.value("error", "").find("640x480"), std::string::npos) << summary.dump();
  EXPECT_FALSE(runner.ProgressLocked());
  events_.Flush();
  ASSERT_EQ(published_.size(), 1u);
  EXPECT_EQ(published_[0].first, "drift");
  EXPECT_TRUE(runner.trend().empty());  // a failed verification is not a trend entry
  EXPECT_FALSE(std::filesystem::exists(store_->VerificationTrendPath()));
}

TEST_F(VerificationRunnerTest, TheRestoredTrendsNewestEntryIsTheLatestVerification) {
  VerificationRunner runner = Runner(0.0);
  protocol::VerificationSummary a, b;
  a.verdict = "ok";
  a.verified_at = "a";
  b.verdict = "drifted";
  b.verified_at = "b";
  runner.RestoreLocked({a, b});
  ASSERT_TRUE(runner.SummaryLocked());
  EXPECT_EQ(runner.SummaryLocked()->verdict, "drifted");
  EXPECT_EQ(runner.SummaryLocked()->verified_at, "b");
}

}  // namespace
}  // namespace calibd
