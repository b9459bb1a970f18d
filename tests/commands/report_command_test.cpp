// `calibd report` as a user runs it, on rendered views of the Manta G-201 and a result
// document holding the true camera and poses: the files it writes, their sizes, and the page
// opened in headless Chromium.
//
// How the page is checked in Chromium: the page has no script, and Chromium's log does not
// report a missing <img> on file:// reliably, so the test takes a --screenshot and looks for
// every picture in it. Each picture has a border of one exact dark grey (title band, side
// margins, legend band) on the page's white background, so a loaded picture shows up as one
// connected dark region of exactly its natural size; a picture that failed to load shows as a
// small broken-image icon instead. A second screenshot with one picture deleted must lose
// exactly that region, so the check is known to fail when it should.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/calibration.h"
#include "core/report.h"
#include "tests/commands/calibd_process.h"
#include "tests/support/test_data_cache.h"
#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using testing::CommandRun;

constexpr const char* kChromium = "/usr/bin/chromium";

class ReportCommandTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = new fs::path(fs::temp_directory_path() /
                         ("calibd_report_cli_" + std::to_string(::getpid())));
    fs::remove_all(*root_);
    fs::create_directories(*root_);
    // The rendered views and their document, made once for every case (tests/support).
    data_ = new fs::path(calibd::testing::CachedTestData("report_cli_views", RenderData));
    ASSERT_FALSE(data_->empty());
  }
  static void RenderData(const fs::path& dir) {
    fs::create_directories(dir / "images");
    const BoardSpec board;
    ViewGeneratorOptions vo;
    vo.num_views = 3;
    vo.seed = 11;
    RenderOptions ro;
    std::string error;
    const auto poses = GenerateViews(MantaG201Camera(), MantaG201ImageSize(), board, vo,
                                     ro.margin_squares, &error);
    ASSERT_EQ(poses.size(), 3u) << error;
    // A document as calibrate writes it, with the true camera and poses.
    CalibrationResult r;
    r.termination = CalibrationTermination::kConverged;
    r.usable = true;
    r.image_size = MantaG201ImageSize();
    r.board = board;
    r.intrinsics = MantaG201Camera();
    r.intrinsics.skew_px = 0;
    r.free_parameters = {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"};
    r.rms_px = 0.05;
    r.num_points = 3 * board.NumCorners();
    for (size_t i = 0; i < poses.size(); ++i) {
      ro.seed = ViewRenderSeed(vo.seed, static_cast<int>(i));
      const std::string name = "view0" + std::to_string(i) + ".png";
      cv::imwrite((dir / "images" / name).string(),
                  RenderBoardView(MantaG201Camera(), MantaG201ImageSize(), board, poses[i], ro));
      ViewResult v;
      v.name = name;
      v.num_points = board.NumCorners();
      v.rms_px = 0.04 + 0.01 * i;
      v.pose = poses[i];
      r.views.push_back(v);
    }
    r.uncertainty.ok = true;
    r.uncertainty.names = r.free_parameters;
    r.uncertainty.std = {0.5, 0.5, 0.3, 0.3, 1e-3, 2e-3, 1e-5, 1e-5};
    r.uncertainty.grid_cols = 3;
    r.uncertainty.grid_rows = 2;
    r.uncertainty.projection_std_px = {0.3, 0.1, 0.35, 0.32, 0.12, 0.4};
    r.uncertainty.projection_std_max_px = 0.4;
    std::ofstream(dir / "result.json") << nlohmann::json(r).dump(2);
  }
  static void TearDownTestSuite() {
    fs::remove_all(*root_);
    delete root_;
    delete data_;
  }
  void SetUp() override {
    out_ = *root_ /
           ("out_" + std::string(::testing::UnitTest::GetInstance()->current_test_info()->name()));
    fs::remove_all(out_);
  }
  static std::string Calibration() { return (*data_ / "result.json").string(); }
  static std::string Images() { return (*data_ / "images").string(); }
  CommandRun Report(const std::string& extra = "") const {
    return testing::RunCalibd("report --calibration " + Calibration() + " --out " + out_.string() +
                              " " + extra);
  }
  static fs::path* root_;  // this process's outputs
  static fs::path* data_;  // the shared rendered input, read only
  fs::path out_;
};
fs::path* ReportCommandTest::root_ = nullptr;
fs::path* ReportCommandTest::data_ = nullptr;

// The expected pictures and their sizes for the default options.
std::vector<std::pair<std::string, cv::Size>> ExpectedPictures(int num_views) {
  const ReportOptions o;
  const cv::Size overlay = ImagePlotLayout(MantaG201ImageSize(), o).canvas;
  const cv::Size bars(o.bar_chart_width_px, 44 + num_views * o.bar_row_px + 56);
  return {{kReportCoverageFile, overlay},
          {kReportResidualsFile, overlay},
          {kReportErrorBarsFile, bars},
          {kReportUncertaintyFile, overlay},
          {kReportUndistortedFile, overlay}};
}

int CountRed(const cv::Mat& img) {
  int n = 0;
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) {
      const cv::Vec3b p = img.at<cv::Vec3b>(y, x);
      n += p[2] > 120 && p[2] > p[1] + 60 && p[2] > p[0] + 60;
    }
  }
  return n;
}

TEST_F(ReportCommandTest, WithImagesWritesEveryPictureAndThePage) {
  const CommandRun r = Report("--images " + Images());
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("board detected in 3 of 3 used views"), std::string::npos) << r.output;
  for (const auto& [name, size] : ExpectedPictures(3)) {
    SCOPED_TRACE(name);
    const fs::path path = out_ / name;
    ASSERT_TRUE(fs::is_regular_file(path));
    EXPECT_GT(fs::file_size(path), 2000u);
    const cv::Mat img = cv::imread(path.string(), cv::IMREAD_UNCHANGED);
    ASSERT_FALSE(img.empty());
    EXPECT_EQ(img.type(), CV_8UC3);
    EXPECT_EQ(img.size(), size);
    EXPECT_NE(r.output.find("wrote " + path.string() + " (" + std::to_string(size.width) + "x" +
                            std::to_string(size.height)),
              std::string::npos)
        << r.output;
  }
  // Residuals were observed (the board detected again), so lines are drawn.
  EXPECT_GT(CountRed(cv::imread((out_ / kReportResidualsFile).string())), 100);
  // The undistorted sample is the rendered image: mostly bright paper and dark squares, not
  // the grey frame of the distortion grid.
  const cv::Mat undistorted =
      cv::imread((out_ / kReportUndistortedFile).string(), cv::IMREAD_GRAYSCALE);
  const cv::Rect frame = ImagePlotLayout(MantaG201ImageSize(), ReportOptions{}).frame;
  double lo, hi;
  cv::minMaxLoc(undistorted(frame), &lo, &hi);
  EXPECT_GT(hi, 150);
  std::stringstream html;
  html << std::ifstream(out_ / kReportHtmlFile).rdbuf();
  EXPECT_NE(html.str().find("<img src=\"coverage.png\""), std::string::npos);
  EXPECT_NE(html.str().find("Undistorted view"), std::string::npos);
  // Nothing else in the directory (no temporaries).
  EXPECT_EQ(std::distance(fs::directory_iterator(out_), fs::directory_iterator()), 6);
}

TEST_F(ReportCommandTest, WithoutImagesNoResidualsAndTheDistortionGrid) {
  const CommandRun r = Report();
  ASSERT_EQ(r.status, 0) << r.output;
  for (const auto& [name, size] : ExpectedPictures(3)) {
    const cv::Mat img = cv::imread((out_ / name).string());
    ASSERT_FALSE(img.empty()) << name;
    EXPECT_EQ(img.size(), size) << name;
  }
  EXPECT_EQ(CountRed(cv::imread((out_ / kReportResidualsFile).string())), 0);
  std::stringstream html;
  html << std::ifstream(out_ / kReportHtmlFile).rdbuf();
  EXPECT_NE(html.str().find("run calibd report with --images DIR"), std::string::npos);
}

TEST_F(ReportCommandTest, Errors) {
  CommandRun r = testing::RunCalibd("report --out " + out_.string());
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("calibd report: missing --calibration"), std::string::npos) << r.output;
  r = testing::RunCalibd("report --calibration " + Calibration() + " --out " + out_.string() +
                         " --colour red");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("calibd report: unknown option '--colour'"), std::string::npos);
  const std::string missing = (*root_ / "nope.json").string();
  r = testing::RunCalibd("report --calibration " + missing + " --out " + out_.string());
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("calibd report: --calibration '" + missing + "'"), std::string::npos)
      << r.output;
  r = Report("--images " + (*root_ / "no_such_dir").string());
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(
      r.output.find("--images '" + (*root_ / "no_such_dir").string() + "': no such directory"),
      std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(out_));  // nothing written on failure
}

// Connected regions of the pictures' border grey in a screenshot, as bounding-box sizes.
std::vector<cv::Size> DarkRegions(const cv::Mat& screenshot) {
  cv::Mat mask;
  cv::inRange(screenshot, cv::Scalar(23, 23, 23), cv::Scalar(33, 33, 33), mask);
  cv::Mat labels, stats, centroids;
  const int n = cv::connectedComponentsWithStats(mask, labels, stats, centroids, 8);
  std::vector<cv::Size> sizes;
  for (int i = 1; i < n; ++i) {
    if (stats.at<int>(i, cv::CC_STAT_WIDTH) >= 100 && stats.at<int>(i, cv::CC_STAT_HEIGHT) >= 40) {
      sizes.push_back({stats.at<int>(i, cv::CC_STAT_WIDTH), stats.at<int>(i, cv::CC_STAT_HEIGHT)});
    }
  }
  return sizes;
}

cv::Mat Screenshot(const fs::path& html, const fs::path& work, int height, std::string* log) {
  const fs::path shot = work / "screenshot.png";
  fs::remove(shot);
  const std::string cmd = std::string("timeout 120 ") + kChromium +
                          " --headless --no-sandbox --disable-gpu --hide-scrollbars"
                          " --force-device-scale-factor=1 --user-data-dir=" +
                          (work / "profile").string() + " --window-size=1300," +
                          std::to_string(height) + " --screenshot=" + shot.string() + " file://" +
                          html.string() + " 2>&1";
  FILE* p = ::popen(cmd.c_str(), "r");
  if (p == nullptr) return {};
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof(buf), p)) > 0) log->append(buf, n);
  ::pclose(p);
  return cv::imread(shot.string(), cv::IMREAD_COLOR);
}

TEST_F(ReportCommandTest, PageOpensInHeadlessChromiumWithEveryPicture) {
  if (::access(kChromium, X_OK) != 0) {
    GTEST_SKIP() << kChromium << " is not installed (Debian package chromium): cannot open the "
                 << "report in a browser";
  }
  const CommandRun r = Report("--images " + Images());
  ASSERT_EQ(r.status, 0) << r.output;
  const auto pictures = ExpectedPictures(3);
  int height = 2500;
  for (const auto& [name, size] : pictures) height += size.height + 60;
  std::string log;
  const cv::Mat shot =
      Screenshot(out_ / kReportHtmlFile, out_.parent_path() / "chromium", height, &log);
  ASSERT_FALSE(shot.empty()) << "no screenshot; chromium said:\n" << log;
  EXPECT_EQ(log.find("ERR_FILE_NOT_FOUND"), std::string::npos) << log;
  EXPECT_EQ(log.find("Failed to load"), std::string::npos) << log;
  // Exactly one region per picture, each of its picture's natural size.
  auto sorted = [](std::vector<cv::Size> v) {
    std::sort(v.begin(), v.end(), [](const cv::Size& a, const cv::Size& b) {
      return std::pair(a.width, a.height) < std::pair(b.width, b.height);
    });
    return v;
  };
  std::vector<cv::Size> expected;
  for (const auto& [name, size] : pictures) expected.push_back(size);
  const std::vector<cv::Size> regions = sorted(DarkRegions(shot));
  EXPECT_EQ(regions, sorted(expected));
  // The check fails when a picture does not load.
  fs::remove(out_ / kReportUncertaintyFile);
  log.clear();
  const cv::Mat broken =
      Screenshot(out_ / kReportHtmlFile, out_.parent_path() / "chromium", height, &log);
  ASSERT_FALSE(broken.empty()) << log;
  EXPECT_EQ(DarkRegions(broken).size() + 1, DarkRegions(shot).size());
}

}  // namespace
}  // namespace calibd
