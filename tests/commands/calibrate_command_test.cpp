// `calibd calibrate` as a user runs it: the real binary, its exit status, its one-line errors,
// and what it leaves on disk.
#include <gtest/gtest.h>

#include <sys/wait.h>

#include <array>
#include <cstdio>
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

CommandRun Calibd(const std::string& args) { return testing::RunCalibd("calibrate " + args); }

class CalibrateCommandTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    // Five rendered views of the seed camera, shared by the tests.
    // Made once for every case (tests/support/test_data_cache.h), read only.
    views_dir_ = new fs::path(calibd::testing::CachedTestData("calibrate_cli_views", RenderViews));
    ASSERT_FALSE(views_dir_->empty());
  }
  static void RenderViews(const fs::path& dir) {
    const BoardSpec board;
    ViewGeneratorOptions vo;
    vo.num_views = 5;
    vo.seed = 7;
    RenderOptions ro;
    std::string error;
    const auto poses = GenerateViews(MantaG201Camera(), MantaG201ImageSize(), board, vo,
                                     ro.margin_squares, &error);
    for (size_t i = 0; i < poses.size(); ++i) {
      ro.seed = ViewRenderSeed(vo.seed, static_cast<int>(i));
      cv::imwrite((dir / ("view0" + std::to_string(i) + ".png")).string(),
                  RenderBoardView(MantaG201Camera(), MantaG201ImageSize(), board, poses[i], ro));
    }
  }
  static void TearDownTestSuite() { delete views_dir_; }
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("calibd_cli_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_ / "in");
    fs::create_directories(dir_ / "out");
  }
  void TearDown() override { fs::remove_all(dir_); }

  void CopyViews(int n) {
    for (int i = 0; i < n; ++i) {
      const std::string name = "view0" + std::to_string(i) + ".png";
      fs::copy_file(*views_dir_ / name, dir_ / "in" / name);
    }
  }
  std::string Args(const std::string& extra = "") const {
    return "--images " + (dir_ / "in").string() + " --board 11x8 --square-mm 30 --out " +
           (dir_ / "out" / "result.json").string() + " " + extra;
  }
  // Everything in out/, so a test can assert nothing (not even a temporary) was left.
  std::vector<std::string> OutFiles() const {
    std::vector<std::string> names;
    for (const auto& e : fs::directory_iterator(dir_ / "out")) names.push_back(e.path().filename());
    std::sort(names.begin(), names.end());
    return names;
  }

  static fs::path* views_dir_;
  fs::path dir_;
};
fs::path* CalibrateCommandTest::views_dir_ = nullptr;

TEST_F(CalibrateCommandTest, WritesJsonAndYamlAndListsUnreadableImages) {
  CopyViews(5);
  std::ofstream(dir_ / "in" / "bad.png") << "this is not a PNG";
  const CommandRun r = Calibd(Args("--method lm --quiet"));
  ASSERT_EQ(r.status, 12) << r.output;  // written; 5 views fail the quality gate
  EXPECT_EQ(OutFiles(), (std::vector<std::string>{"result.json", "result.yaml"}));
  const auto j = nlohmann::json::parse(std::ifstream(dir_ / "out" / "result.json"));
  EXPECT_EQ(j["schema"], "calibd.calibration/1");
  EXPECT_EQ(j["method"], "lm");
  ASSERT_EQ(j["views"].size(), 6u);
  // Name order: bad.png first, not used, with its reason.
  EXPECT_EQ(j["views"][0]["image"], "bad.png");
  EXPECT_EQ(j["views"][0]["used"], false);
  EXPECT_EQ(j["views"][0]["reason"], "unreadable image");
  EXPECT_EQ(j["views"][1]["image"], "view00.png");
  EXPECT_EQ(j["views"][1]["used"], true);
  EXPECT_LT(j["rms_px"].get<double>(), 0.05);
  cv::FileStorage fs_yaml((dir_ / "out" / "result.yaml").string(), cv::FileStorage::READ);
  ASSERT_TRUE(fs_yaml.isOpened());
  cv::Mat k, d;
  fs_yaml["camera_matrix"] >> k;
  fs_yaml["distortion_coefficients"] >> d;
  EXPECT_EQ(static_cast<int>(fs_yaml["image_width"]), 1624);
  EXPECT_EQ(static_cast<int>(fs_yaml["image_height"]), 1234);
  EXPECT_NEAR(k.at<double>(0, 0), j["camera_matrix"][0][0].get<double>(), 1e-9);
  EXPECT_EQ(d.total(), 5u);
  EXPECT_NEAR(static_cast<double>(fs_yaml["avg_reprojection_error"]), j["rms_px"].get<double>(),
              1e-12);
}

TEST_F(CalibrateCommandTest, PrintsTheTableOneProgress) {
  CopyViews(4);
  const CommandRun r = Calibd(Args("--method paper --iterations 200"));
  ASSERT_EQ(r.status, 12) << r.output;  // written; 4 views fail the quality gate
  EXPECT_NE(r.output.find("Table 1 (paper)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("alpha"), std::string::npos);
  EXPECT_NE(r.output.find("f [px^2]"), std::string::npos);
}

// The exit status tells a script on the line whether the calibration can be used: 0 when
// the quality gate passed, 12 when it failed. Either way both files are written (a failing
// calibration is what an operator needs the report for) and the reasons are printed.
TEST_F(CalibrateCommandTest, ExitStatusSaysWhetherTheQualityGatePassed) {
  const std::string bundled = std::string(CALIBD_SOURCE_DIR) + "/replay_data/manta_seed15";
  const CommandRun pass = Calibd("--images " + bundled + " --board 11x8 --square-mm 30 --out " +
                                 (dir_ / "out" / "result.json").string() + " --method lm --quiet");
  ASSERT_EQ(pass.status, 0) << pass.output;
  EXPECT_NE(pass.output.find("verdict: pass"), std::string::npos) << pass.output;
  EXPECT_EQ(nlohmann::json::parse(std::ifstream(dir_ / "out" / "result.json"))["verdict"], "pass");

  CopyViews(5);
  const CommandRun fail = Calibd(Args("--method lm --quiet"));
  ASSERT_EQ(fail.status, 12) << fail.output;
  EXPECT_NE(fail.output.find("verdict: fail\n  views = 5: must be >= 10"), std::string::npos)
      << fail.output;
  EXPECT_EQ(OutFiles(), (std::vector<std::string>{"result.json", "result.yaml"}));
  EXPECT_EQ(nlohmann::json::parse(std::ifstream(dir_ / "out" / "result.json"))["verdict"], "fail");

  const CommandRun help = Calibd("--help");
  EXPECT_EQ(help.status, 0);
  EXPECT_NE(help.output.find("exit status: 0 written, verdict pass; 12 written, verdict fail"),
            std::string::npos)
      << help.output;
}

TEST_F(CalibrateCommandTest, MissingFolder) {
  const CommandRun r = Calibd("--images /nonexistent/dir --board 11x8 --square-mm 30 --out " +
                              (dir_ / "out" / "r.json").string());
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(r.output, "calibd calibrate: --images '/nonexistent/dir': no such directory\n");
  EXPECT_TRUE(OutFiles().empty());
}

TEST_F(CalibrateCommandTest, FolderWithoutImages) {
  std::ofstream(dir_ / "in" / "notes.txt") << "hello";
  const CommandRun r = Calibd(Args());
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("no images (PNG, JPEG, PGM, TIFF) in"), std::string::npos) << r.output;
  EXPECT_TRUE(OutFiles().empty());
}

TEST_F(CalibrateCommandTest, NoBoardInAnyImage) {
  cv::Mat blank(1234, 1624, CV_8UC1, cv::Scalar(128));
  cv::imwrite((dir_ / "in" / "a.png").string(), blank);
  cv::imwrite((dir_ / "in" / "b.png").string(), blank);
  const CommandRun r = Calibd(Args("--quiet"));
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(r.output, "calibd calibrate: no board found in any of 2 images\n");
  EXPECT_TRUE(OutFiles().empty());
}

TEST_F(CalibrateCommandTest, MalformedBoard) {
  CopyViews(1);
  const CommandRun r =
      Calibd("--images " + (dir_ / "in").string() + " --board 11by8 --square-mm 30 --out " +
             (dir_ / "out" / "r.json").string());
  EXPECT_EQ(r.status, 2);
  EXPECT_EQ(r.output.substr(0, r.output.find('\n')),
            "calibd calibrate: --board: board size '11by8' is malformed: expected COLSxROWS "
            "inner corners, each >= 3, e.g. 11x8");
  EXPECT_TRUE(OutFiles().empty());
}

TEST_F(CalibrateCommandTest, BadNumbersAndMethod) {
  EXPECT_EQ(Calibd(Args("--method newton")).status, 2);
  EXPECT_EQ(Calibd(Args("--particles 0")).status, 2);
  EXPECT_EQ(Calibd(Args("--iterations x")).status, 2);
  const CommandRun r =
      Calibd("--images " + (dir_ / "in").string() + " --board 11x8 --square-mm -3 --out " +
             (dir_ / "out" / "r.json").string());
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("--square-mm '-3': must be a number > 0"), std::string::npos);
  EXPECT_TRUE(OutFiles().empty());
}

TEST_F(CalibrateCommandTest, ModelFlag) {
  const CommandRun bad = Calibd(Args("--model fish"));
  EXPECT_EQ(bad.status, 2);
  EXPECT_EQ(bad.output.substr(0, bad.output.find('\n')),
            "calibd calibrate: --model 'fish': must be one of auto, opencv5, rational, "
            "thin_prism, fisheye");
  const CommandRun paper = Calibd(Args("--method paper --model rational"));
  EXPECT_EQ(paper.status, 2);
  EXPECT_NE(paper.output.find("--model rational: the paper method fits opencv5 only"),
            std::string::npos)
      << paper.output;
  EXPECT_TRUE(OutFiles().empty());
  CopyViews(5);
  const CommandRun r = Calibd(Args("--method lm --model rational --quiet"));
  ASSERT_EQ(r.status, 12) << r.output;  // written; 5 views fail the quality gate
  EXPECT_NE(r.output.find("model rational, distortion (OpenCV's order):"), std::string::npos)
      << r.output;
  const auto j = nlohmann::json::parse(std::ifstream(dir_ / "out" / "result.json"));
  EXPECT_EQ(j["model"], "rational");
  EXPECT_EQ(j["distortion"].size(), 8u);
  EXPECT_FALSE(j.contains("model_selection"));
  const CommandRun paper_auto = Calibd(Args("--method paper --model auto"));
  EXPECT_EQ(paper_auto.status, 2);
  EXPECT_NE(paper_auto.output.find("--model auto: the paper method fits opencv5 only"),
            std::string::npos)
      << paper_auto.output;
}

// --model auto fits every candidate, prints the table and the reason, and the document carries
// the selection (which model wins on which lens: tests/core/lens_model_test.cpp).
TEST_F(CalibrateCommandTest, ModelAutoPrintsTheSelection) {
  CopyViews(5);
  const CommandRun r = Calibd(Args("--method lm --model auto --quiet"));
  ASSERT_TRUE(r.status == 0 || r.status == 12) << r.output;
  EXPECT_NE(r.output.find("model selection (held-out: leave-one-view-out"), std::string::npos)
      << r.output;
  for (const char* model : {"opencv5 ", "fisheye ", "rational ", "thin_prism "}) {
    EXPECT_NE(r.output.find(std::string("\n") + model), std::string::npos) << model << r.output;
  }
  EXPECT_NE(r.output.find("chosen: "), std::string::npos) << r.output;
  const auto j = nlohmann::json::parse(std::ifstream(dir_ / "out" / "result.json"));
  ASSERT_TRUE(j.contains("model_selection")) << j.dump();
  EXPECT_EQ(j["model_selection"]["candidates"].size(), 4u);
  EXPECT_EQ(j.value("model", std::string("opencv5")), j["model_selection"]["chosen"]);
}

TEST_F(CalibrateCommandTest, ImagesOfDifferentSizesAreAnError) {
  CopyViews(2);
  cv::imwrite((dir_ / "in" / "z_small.png").string(), cv::Mat(480, 640, CV_8UC1, cv::Scalar(0)));
  const CommandRun r = Calibd(Args("--quiet"));
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(r.output,
            "calibd calibrate: images of different sizes: 'view00.png' is 1624x1234, "
            "'z_small.png' is 640x480\n");
  EXPECT_TRUE(OutFiles().empty());
}

// `calibd calibrate --target charuco` on a folder of rendered ChArUco views of the seed camera,
// most of them running out of the image (tools/render: PartialCharucoPoses).
class CalibrateCharucoCommandTest : public CalibrateCommandTest {
 protected:
  static void SetUpTestSuite() {
    charuco_dir_ = new fs::path(calibd::testing::CachedTestData("calibrate_cli_charuco", Render));
    ASSERT_FALSE(charuco_dir_->empty());
  }
  static void TearDownTestSuite() { delete charuco_dir_; }
  static void Render(const fs::path& dir) {
    const CharucoBoardSpec board;
    const auto poses = PartialCharucoPoses(MantaG201Camera(), MantaG201ImageSize(), board);
    for (size_t i = 0; i < poses.size(); ++i) {
      RenderOptions ro;
      ro.seed = ViewRenderSeed(16, static_cast<int>(i));
      char name[32];
      std::snprintf(name, sizeof(name), "view%02zu.png", i);
      cv::imwrite((dir / name).string(),
                  RenderCharucoView(MantaG201Camera(), MantaG201ImageSize(), board, poses[i], ro));
    }
  }
  std::string CharucoArgs(const std::string& extra = "") const {
    return "--images " + charuco_dir_->string() +
           " --target charuco --squares 12x9 --square-mm 30 --marker-mm 22 --dictionary "
           "DICT_5X5_1000 --out " +
           (dir_ / "out" / "result.json").string() + " " + extra;
  }
  static fs::path* charuco_dir_;
};
fs::path* CalibrateCharucoCommandTest::charuco_dir_ = nullptr;

TEST_F(CalibrateCharucoCommandTest, CalibratesPartialViewsAndSaysWhichCornerIsWhich) {
  const CommandRun r = Calibd(CharucoArgs());
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("view01.png                   board found (44 of 88 corners)"),
            std::string::npos)
      << r.output;
  const auto j = nlohmann::json::parse(std::ifstream(dir_ / "out" / "result.json"));
  EXPECT_EQ(j["board"]["type"], "charuco");
  EXPECT_EQ(j["board"]["squares_x"], 12);
  EXPECT_EQ(j["board"]["squares_y"], 9);
  EXPECT_EQ(j["board"]["marker_mm"], 22.0);
  EXPECT_EQ(j["board"]["dictionary"], "DICT_5X5_1000");
  EXPECT_EQ(j["method"], "hybrid");
  ASSERT_EQ(j["views"].size(), 20u);
  int used = 0, partial = 0;
  for (const auto& v : j["views"]) {
    if (v["image"] == "view12.png") {
      // Only the board's first row, along the image's edge: no pose from it.
      EXPECT_EQ(v["used"], false);
      EXPECT_EQ(v["reason"],
                "board found, but its 11 corners lie on one line of the board: no pose");
      continue;
    }
    ASSERT_TRUE(v.contains("corner_ids")) << v["image"];
    EXPECT_EQ(v["corner_ids"].size(), v["corners_px"].size()) << v["image"];
    used += v["used"].get<bool>() ? 1 : 0;
    partial += v["corner_ids"].size() < 88 ? 1 : 0;
  }
  EXPECT_EQ(used, 19);
  EXPECT_GT(partial, 10);
  EXPECT_LT(j["rms_px"].get<double>(), 0.03);
  EXPECT_EQ(j["verdict"], "pass");

  // The report draws the views' own corners; verify detects the ChArUco board again.
  const CommandRun report =
      testing::RunCalibd("report --calibration " + (dir_ / "out" / "result.json").string() +
                         " --out " + (dir_ / "report").string());
  EXPECT_EQ(report.status, 0) << report.output;
  EXPECT_TRUE(fs::exists(dir_ / "report" / "report.html"));
  const CommandRun verify =
      testing::RunCalibd("verify --quiet --images " + charuco_dir_->string() + " --calibration " +
                         (dir_ / "out" / "result.json").string());
  EXPECT_EQ(verify.status, 0) << verify.output;
  const CommandRun square = testing::RunCalibd("verify --images " + charuco_dir_->string() +
                                               " --square-mm 25 --calibration " +
                                               (dir_ / "out" / "result.json").string());
  EXPECT_EQ(square.status, 2) << square.output;
  EXPECT_NE(square.output.find("--square-mm: the calibration's target is a ChArUco board"),
            std::string::npos)
      << square.output;
}

TEST_F(CalibrateCharucoCommandTest, TheWrongDictionaryFindsNoBoard) {
  const std::string args =
      "--images " + charuco_dir_->string() +
      " --target charuco --squares 12x9 --square-mm 30 --marker-mm 22 --dictionary "
      "DICT_4X4_1000 --quiet --out " +
      (dir_ / "out" / "result.json").string();
  const CommandRun r = Calibd(args);
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_EQ(r.output, "calibd calibrate: no board found in any of 20 images\n");
  EXPECT_TRUE(OutFiles().empty());
}

TEST_F(CalibrateCharucoCommandTest, BadCombinationsNameTheFlag) {
  const std::string in = "--images " + charuco_dir_->string();
  const std::string out = " --out " + (dir_ / "out" / "r.json").string();
  const std::string charuco = " --target charuco --square-mm 30 --marker-mm 22 --squares 12x9";
  const std::vector<std::pair<std::string, std::string>> cases = {
      {in + out + " --target aruco --board 11x8 --square-mm 30",
       "--target 'aruco': must be chessboard or charuco"},
      {in + out + " --board 11x8 --square-mm 30 --squares 12x9",
       "--squares goes with --target charuco"},
      {in + out + " --board 11x8 --square-mm 30 --dictionary DICT_5X5_1000",
       "--dictionary goes with --target charuco"},
      {in + out + charuco + " --dictionary DICT_5X5_1000 --board 11x8",
       "--board is the chessboard's; a ChArUco board takes --squares XxY"},
      {in + out + charuco,
       "missing --dictionary (--target charuco needs --squares, --square-mm, --marker-mm and "
       "--dictionary)"},
      {in + out + " --target charuco --square-mm 30 --squares 12x9 --dictionary DICT_5X5_1000",
       "missing --marker-mm"},
      {in + out + charuco + " --dictionary DICT_9X9",
       "invalid ChArUco board: board.dictionary = \"DICT_9X9\": unknown"},
      {in + out +
           " --target charuco --square-mm 30 --marker-mm 30 --squares 12x9 "
           "--dictionary DICT_5X5_1000",
       "invalid ChArUco board: board.marker_mm = 30: must be < board.square_mm = 30"},
      {in + out +
           " --target charuco --square-mm 30 --marker-mm x --squares 12x9 "
           "--dictionary DICT_5X5_1000",
       "--marker-mm 'x': must be a number > 0"},
      {in + out +
           " --target charuco --square-mm 30 --marker-mm 22 --squares 12by9 "
           "--dictionary DICT_5X5_1000",
       "--squares: "},
  };
  for (const auto& [args, expected] : cases) {
    const CommandRun r = Calibd(args);
    EXPECT_EQ(r.status, 2) << args << "\n" << r.output;
    EXPECT_EQ(r.output.rfind("calibd calibrate: " + expected, 0), 0u) << args << "\n" << r.output;
  }
  EXPECT_TRUE(OutFiles().empty());
}

}  // namespace
}  // namespace calibd
