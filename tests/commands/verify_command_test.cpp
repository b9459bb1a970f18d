// `calibd verify` as a user runs it: the real binary on rendered images, its verdicts and exit
// statuses (0 ok, 10 degraded, 11 drifted, 1 runtime failure, 2 usage), its one-line errors,
// and the document it writes.
#include <gtest/gtest.h>

#include <unistd.h>

#include <filesystem>
#include <fstream>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "tests/commands/calibd_process.h"
#include "tests/support/test_data_cache.h"
#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

using testing::CommandRun;
using testing::RunCalibd;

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
constexpr ImageSize kSize{812, 617};

CameraIntrinsics Drifted() {
  CameraIntrinsics k = HalfManta();
  k.fx_px *= 1.015;
  k.fy_px *= 1.015;
  k.cx_px += 10.0;
  k.cy_px += 10.0;
  return k;
}

void RenderViews(const CameraIntrinsics& camera, int num_views, uint64_t seed,
                 const fs::path& dir) {
  fs::create_directories(dir);
  const BoardSpec board;
  ViewGeneratorOptions vo;
  vo.num_views = num_views;
  vo.seed = seed;
  vo.image_margin_px = 10;  // the default 20 px at full resolution
  RenderOptions ro;
  std::string error;
  const auto poses = GenerateViews(camera, kSize, board, vo, ro.margin_squares, &error);
  ASSERT_EQ(static_cast<int>(poses.size()), num_views) << error;
  for (size_t i = 0; i < poses.size(); ++i) {
    ro.seed = ViewRenderSeed(seed, static_cast<int>(i));
    cv::imwrite((dir / ("view0" + std::to_string(i) + ".png")).string(),
                RenderBoardView(camera, kSize, board, poses[i], ro));
  }
}

class VerifyCommandTest : public ::testing::Test {
 protected:
  // A calibration from 6 rendered views (by `calibd calibrate`), and 5 fresh views each from
  // the same camera and from the drifted one.
  static void SetUpTestSuite() {
    root_ = new fs::path(fs::temp_directory_path() /
                         ("calibd_verify_cli_" + std::to_string(::getpid())));
    fs::remove_all(*root_);
    fs::create_directories(*root_);
    // Made once for every case (tests/support/test_data_cache.h), read only.
    data_ = new fs::path(calibd::testing::CachedTestData(
        "verify_cli_views", MakeData, {fs::path(CALIBD_BINARY_DIR) / "bin" / "calibd"}));
    ASSERT_FALSE(data_->empty());
  }
  static void MakeData(const fs::path& dir) {
    RenderViews(HalfManta(), 6, 7, dir / "calibration_images");
    RenderViews(HalfManta(), 5, 21, dir / "same");
    RenderViews(Drifted(), 5, 21, dir / "drifted");
    const CommandRun r = RunCalibd("calibrate --images " + (dir / "calibration_images").string() +
                                   " --board 11x8 --square-mm 30 --method lm --quiet --out " +
                                   (dir / "calibration.json").string());
    // 12: written, with the verdict "fail" (6 views, the gate wants 10): verify reads it all
    // the same.
    ASSERT_EQ(r.status, 12) << r.output;
  }
  static void TearDownTestSuite() {
    fs::remove_all(*root_);
    delete root_;
    delete data_;
  }
  void SetUp() override {
    dir_ = *root_ / ::testing::UnitTest::GetInstance()->current_test_info()->name();
    fs::create_directories(dir_);
  }
  static std::string Calibration() { return (*data_ / "calibration.json").string(); }
  static std::string Images(const char* set) { return (*data_ / set).string(); }
  static CommandRun Verify(const std::string& args) { return RunCalibd("verify " + args); }
  std::vector<std::string> Files() const {
    std::vector<std::string> names;
    for (const auto& e : fs::directory_iterator(dir_)) names.push_back(e.path().filename());
    return names;
  }

  static fs::path* root_;  // this process's outputs
  static fs::path* data_;  // the shared rendered views and their calibration, read only
  fs::path dir_;
};
fs::path* VerifyCommandTest::root_ = nullptr;
fs::path* VerifyCommandTest::data_ = nullptr;

TEST_F(VerifyCommandTest, SameCameraIsOkAndWritesTheDocument) {
  const std::string out = (dir_ / "verification.json").string();
  const CommandRun r =
      Verify("--images " + Images("same") + " --calibration " + Calibration() + " --out " + out);
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("verdict: ok"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("view00.png"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("wrote " + out), std::string::npos) << r.output;
  EXPECT_EQ(Files(), std::vector<std::string>{"verification.json"});  // no temporary left
  const auto j = nlohmann::json::parse(std::ifstream(out));
  EXPECT_EQ(j["schema"], "calibd.verification/1");
  EXPECT_EQ(j["verdict"], "ok");
  EXPECT_EQ(j["calibration_file"], Calibration());
  EXPECT_EQ(j["board"]["cols"], 11);
  ASSERT_EQ(j["images"].size(), 5u);
  EXPECT_EQ(j["images"][0]["image"], "view00.png");
  EXPECT_EQ(j["images"][0]["used"], true);
  EXPECT_EQ(j["residuals"]["num_views"], 5);
  EXPECT_LT(j["residuals"]["residual_ratio"].get<double>(), 2.0);
  EXPECT_EQ(j["refit"]["run"], true);
  std::printf("%s", r.output.c_str());
}

TEST_F(VerifyCommandTest, DriftedCameraExitsEleven) {
  const std::string out = (dir_ / "verification.json").string();
  const CommandRun r = Verify("--images " + Images("drifted") + " --calibration " + Calibration() +
                              " --quiet --out " + out);
  ASSERT_EQ(r.status, 11) << r.output;
  EXPECT_EQ(r.output.rfind("drifted: ", 0), 0u) << r.output;  // --quiet: the brief line only
  const auto j = nlohmann::json::parse(std::ifstream(out));
  EXPECT_EQ(j["verdict"], "drifted");
  EXPECT_GT(j["refit"]["significance_sigma"].get<double>(), 5.0);
  EXPECT_GT(j["refit"]["projection_rms_px"].get<double>(), 0.5);
  std::printf("%s", r.output.c_str());
}

TEST_F(VerifyCommandTest, DegradedExitsTen) {
  // A calibration claiming half the corner noise it had: the same camera's fresh residuals are
  // then about 4x the predicted variance, and the refit finds the intrinsics unchanged.
  auto j = nlohmann::json::parse(std::ifstream(Calibration()));
  j["uncertainty"]["residual_sigma_px"] = j["uncertainty"]["residual_sigma_px"].get<double>() / 2;
  const std::string edited = (dir_ / "optimistic.json").string();
  std::ofstream(edited) << j.dump();
  const CommandRun r = Verify("--images " + Images("same") + " --calibration " + edited);
  ASSERT_EQ(r.status, 10) << r.output;
  EXPECT_NE(r.output.find("verdict: degraded"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("degraded: residuals"), std::string::npos) << r.output;
}

TEST_F(VerifyCommandTest, BadInputGetsOneLineAndNoFile) {
  const std::string out = (dir_ / "v.json").string();
  const std::string same = " --images " + Images("same");
  struct Case {
    std::string args;
    int status;
    std::string message;
  };
  std::ofstream(dir_ / "not_calibration.json") << R"({"schema": "calibd.ground_truth/1"})";
  std::ofstream(dir_ / "broken.json") << R"({"schema": "calibd.calibration/1", )";
  auto j = nlohmann::json::parse(std::ifstream(Calibration()));
  j["intrinsics"].erase("fx");
  std::ofstream(dir_ / "no_fx.json") << j.dump();
  j = nlohmann::json::parse(std::ifstream(Calibration()));
  j["image_size"] = {800, 600};
  std::ofstream(dir_ / "small.json") << j.dump();
  fs::create_directories(dir_ / "blank");
  cv::imwrite((dir_ / "blank" / "a.png").string(), cv::Mat(617, 812, CV_8UC1, cv::Scalar(128)));
  fs::create_directories(dir_ / "empty");
  // One view of the board is enough to show that no 9x7 board is in it (OpenCV takes about a
  // second to give up on an image).
  fs::create_directories(dir_ / "one");
  fs::copy_file(Images("same") + "/view00.png", dir_ / "one" / "view00.png");
  const std::string missing = (dir_ / "missing.json").string();
  const Case cases[] = {
      {"--calibration " + Calibration(), 2, "calibd verify: missing --images"},
      {same, 2, "calibd verify: missing --calibration"},
      {same + " --calibration " + Calibration() + " --frobnicate", 2,
       "calibd verify: unknown option '--frobnicate'"},
      {same + " --calibration " + Calibration() + " --out " + (dir_ / "v.txt").string(), 2,
       "calibd verify: --out '" + (dir_ / "v.txt").string() + "': must name a .json file"},
      {same + " --calibration " + Calibration() + " --board 11by8", 2, "calibd verify: --board: "},
      {same + " --calibration " + Calibration() + " --square-mm -1", 2,
       "calibd verify: --square-mm '-1': must be a number > 0"},
      {same + " --calibration " + missing, 1,
       "calibd verify: --calibration '" + missing + "': no such file"},
      {same + " --calibration " + (dir_ / "not_calibration.json").string(), 1,
       "calibd verify: --calibration '" + (dir_ / "not_calibration.json").string() +
           "': schema: must be \"calibd.calibration/1\", got \"calibd.ground_truth/1\""},
      {same + " --calibration " + (dir_ / "broken.json").string(), 1,
       "calibd verify: --calibration '" + (dir_ / "broken.json").string() + "': not JSON: "},
      {same + " --calibration " + (dir_ / "no_fx.json").string(), 1,
       "calibd verify: --calibration '" + (dir_ / "no_fx.json").string() +
           "': intrinsics.fx: missing"},
      {same + " --calibration " + (dir_ / "small.json").string(), 1,
       "calibd verify: 'view00.png' is 812x617, the calibration '" +
           (dir_ / "small.json").string() + "' is for 800x600 images"},
      {"--images " + (dir_ / "nowhere").string() + " --calibration " + Calibration(), 1,
       "calibd verify: --images '" + (dir_ / "nowhere").string() + "': no such directory"},
      {"--images " + (dir_ / "empty").string() + " --calibration " + Calibration(), 1,
       "calibd verify: no images (PNG, JPEG, PGM, TIFF) in '" + (dir_ / "empty").string() + "'"},
      {"--images " + (dir_ / "blank").string() + " --calibration " + Calibration(), 1,
       "calibd verify: no board (11x8) found in any of 1 images"},
      // --board overrides the calibration's board: no 9x7 board in these images.
      {"--images " + (dir_ / "one").string() + " --calibration " + Calibration() + " --board 9x7",
       1, "calibd verify: no board (9x7) found in any of 1 images"},
  };
  for (const auto& c : cases) {
    // The case's own options come last and win (as --out does in the .txt case).
    const CommandRun r = Verify("--quiet --out " + out + " " + c.args);
    EXPECT_EQ(r.status, c.status) << c.args << "\n" << r.output;
    EXPECT_EQ(r.output.rfind(c.message, 0), 0u) << c.args << "\n" << r.output;
    EXPECT_FALSE(fs::exists(out)) << c.args;
  }
}

TEST_F(VerifyCommandTest, Help) {
  const CommandRun r = Verify("--help");
  EXPECT_EQ(r.status, 0);
  EXPECT_NE(r.output.find("exit status: 0 ok, 10 degraded, 11 drifted"), std::string::npos);
}

}  // namespace
}  // namespace calibd
