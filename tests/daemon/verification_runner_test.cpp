// The verification runner without a camera: when a periodic verification is due; a request
// on a document the codec refuses is an error naming it; frames of another size than the
// active calibration's end the verification with an error summary and a `drift` event (and
// leave the trend alone); the restored trend's newest entry is the latest verification.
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

json ActiveDocument() {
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

TEST_F(VerificationRunnerTest, ARequestOnADocumentTheCodecRefusesNamesWhatIsWrong) {
  VerificationRunner runner = Runner(0.0);
  std::string error;
  json bad = ActiveDocument();
  bad.erase("image_size");
  EXPECT_FALSE(runner.BeginRequestLocked(bad, &error));
  EXPECT_NE(error.find("image_size"), std::string::npos) << error;
  EXPECT_TRUE(runner.BeginRequestLocked(ActiveDocument(), &error)) << error;
}

TEST_F(VerificationRunnerTest, FramesOfAnotherSizeEndTheVerificationWithAnErrorAndADriftEvent) {
  VerificationRunner runner = Runner(0.0);
  std::string error;
  ASSERT_TRUE(runner.BeginRequestLocked(ActiveDocument(), &error)) << error;
  const CaptureFrame frame{1, 0.0, ""};
  const json active = ActiveDocument();
  EXPECT_TRUE(
      runner.FeedLocked(true, &active, frame, ImageSize{640, 480}, false, BoardDetection{}));
  const json summary = runner.SummaryLocked();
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
  runner.RestoreLocked(
      {{{"verdict", "pass"}, {"verified_at", "a"}}, {{"verdict", "drift"}, {"verified_at", "b"}}});
  EXPECT_EQ(runner.SummaryLocked()["verdict"], "drift");
  EXPECT_EQ(runner.SummaryLocked()["verified_at"], "b");
}

}  // namespace
}  // namespace calibd
