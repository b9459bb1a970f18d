// `calibd target` as a user runs it: the real binary writes SVG, PDF and PNG targets; the
// project's own detectors find every corner of the written target with its id, at the scale
// asked for (the squares and the 100 mm bar measured in pixels at the dpi).
#include <gtest/gtest.h>

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/board_detector.h"
#include "core/charuco_detector.h"
#include "core/printable_target.h"
#include "tests/commands/calibd_process.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using testing::CommandRun;

CommandRun Target(const std::string& args) { return testing::RunCalibd("target " + args); }

constexpr const char* kCharucoArgs =
    "--target charuco --squares 8x6 --square-mm 25 --marker-mm 18 --dictionary DICT_5X5_1000 "
    "--paper A4";

class TargetCommandTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("calibd_target_cli_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string Out(const std::string& name) const { return (dir_ / name).string(); }
  static std::string Read(const std::string& path) {
    std::stringstream s;
    s << std::ifstream(path, std::ios::binary).rdbuf();
    return s.str();
  }
  fs::path dir_;
};

CharucoBoardSpec TestBoard() {
  CharucoBoardSpec b;
  b.squares_x = 8;
  b.squares_y = 6;
  b.square_mm = 25.0;
  b.marker_mm = 18.0;
  return b;
}

// The longest run of dark pixels in any row between v0 and v1: the scale bar.
int LongestDarkRun(const cv::Mat& image, int v0, int v1) {
  int best = 0;
  for (int v = std::max(0, v0); v < std::min(image.rows, v1); ++v) {
    int run = 0;
    for (int u = 0; u < image.cols; ++u) {
      run = image.at<uchar>(v, u) < 128 ? run + 1 : 0;
      best = std::max(best, run);
    }
  }
  return best;
}

// Detects the ChArUco test board in a page image at `dpi` and checks every id, the corner
// positions against the page's geometry and the scale (squares and the 100 mm bar).
// The page as a camera sees a print, roughly: calibd's X-junction fit models edges blurred by
// optics, and a page image's edges are one pixel's area wide (the fit's sigma would sit at its
// lower bound), so the page is blurred by a Gaussian of 0.8 px first (symmetric: it moves no
// corner).
cv::Mat AsSeen(const cv::Mat& page) {
  cv::Mat seen;
  cv::GaussianBlur(page, seen, cv::Size(0, 0), 0.8);
  return seen;
}

void CheckCharucoPage(const cv::Mat& page_image, double dpi, const Eigen::Vector2d& origin_mm,
                      const std::string& what) {
  const CharucoBoardSpec board = TestBoard();
  const double ppmm = dpi / 25.4;
  const cv::Mat image = AsSeen(page_image);
  const CharucoDetection d = DetectCharuco(image, board);
  ASSERT_TRUE(d.found) << what << ": " << d.BriefReport();
  ASSERT_EQ(static_cast<int>(d.corners.size()), board.NumCorners()) << what;
  double max_error = 0.0, spacing_sum = 0.0;
  int spacing_n = 0;
  for (int i = 0; i < board.NumCorners(); ++i) {
    const CharucoCorner& c = d.corners[i];
    ASSERT_EQ(c.id, i) << what;  // every id, in order
    const int col = i % board.CornerCols(), row = i / board.CornerCols();
    // Corner (col, row) is the bottom-right corner of square (col, row); pixel centres are at
    // page (u + 0.5) / ppmm.
    const Eigen::Vector2d expected((origin_mm.x() + (col + 1) * board.square_mm) * ppmm - 0.5,
                                   (origin_mm.y() + (row + 1) * board.square_mm) * ppmm - 0.5);
    max_error = std::max(max_error, (c.px - expected).norm());
    if (col > 0) {
      spacing_sum += (c.px - d.corners[i - 1].px).norm();
      ++spacing_n;
    }
  }
  const double square_px = spacing_sum / spacing_n;
  EXPECT_LT(max_error, 0.05) << what;
  EXPECT_NEAR(square_px, board.square_mm * ppmm, 0.01) << what;
  const int bottom = static_cast<int>((origin_mm.y() + board.squares_y * board.square_mm) * ppmm);
  const int bar_px = LongestDarkRun(image, bottom + 2, bottom + static_cast<int>(12 * ppmm));
  EXPECT_NEAR(bar_px, 100.0 * ppmm, 1.0) << what;
  std::printf(
      "%s: %zu corners, ids 0..%d, max error %.4f px, square %.3f px (%.3f expected), "
      "bar %d px (%.1f expected)\n",
      what.c_str(), d.corners.size(), board.NumCorners() - 1, max_error, square_px,
      board.square_mm * ppmm, bar_px, 100.0 * ppmm);
}

TEST_F(TargetCommandTest, CharucoPngIsDetectedWithEveryIdAtScale) {
  const CommandRun r = Target(std::string(kCharucoArgs) + " --dpi 150 --out " + Out("b.png"));
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("A4 (297 x 210 mm) landscape, 150 dpi: 1754x1240 px"), std::string::npos)
      << r.output;
  const cv::Mat image = cv::imread(Out("b.png"), cv::IMREAD_UNCHANGED);
  ASSERT_EQ(image.type(), CV_8UC1);
  ASSERT_EQ(image.cols, 1754);
  // The PNG records its resolution (pHYs, pixels per metre: 150 dpi = 5906).
  const std::string bytes = Read(Out("b.png"));
  const size_t phys = bytes.find("pHYs");
  ASSERT_NE(phys, std::string::npos);
  const auto* p = reinterpret_cast<const unsigned char*>(bytes.data() + phys + 4);
  EXPECT_EQ((p[0] << 24) | (p[1] << 16) | (p[2] << 8) | p[3], 5906);
  EXPECT_EQ(p[8], 1);
  // The board centred on the landscape page, 10 mm from the top.
  CheckCharucoPage(image, 150.0, Eigen::Vector2d((297.0 - 200.0) / 2.0, 10.0), "png 150 dpi");
}

// The SVG's and the PDF's own rectangles, rasterized with exact pixel coverage at 150 dpi (no
// SVG or PDF rasterizer is installed; this checks the geometry the files hold).
TEST_F(TargetCommandTest, CharucoSvgIsDetectedWithEveryIdAtScale) {
  const CommandRun r = Target(std::string(kCharucoArgs) + " --out " + Out("b.svg"));
  ASSERT_EQ(r.status, 0) << r.output;
  const std::string svg = Read(Out("b.svg"));
  EXPECT_NE(svg.find("width=\"297mm\" height=\"210mm\" viewBox=\"0 0 297 210\""),
            std::string::npos);
  EXPECT_NE(svg.find("ChArUco, 8x6 squares of 25 mm, markers 18 mm, DICT_5X5_1000"),
            std::string::npos);
  EXPECT_NE(svg.find(">100 mm<"), std::string::npos);
  TargetPage page;
  page.width_mm = 297.0;
  page.height_mm = 210.0;
  const std::regex rect(
      "<rect x=\"([0-9.e+-]+)\" y=\"([0-9.e+-]+)\" width=\"([0-9.e+-]+)\" "
      "height=\"([0-9.e+-]+)\"/>");
  for (auto it = std::sregex_iterator(svg.begin(), svg.end(), rect); it != std::sregex_iterator();
       ++it) {
    page.rects.push_back(
        {std::stod((*it)[1]), std::stod((*it)[2]), std::stod((*it)[3]), std::stod((*it)[4])});
  }
  ASSERT_GT(page.rects.size(), 24u);
  CheckCharucoPage(TargetPageRaster(page, 150.0), 150.0, Eigen::Vector2d(48.5, 10.0), "svg");
}

TEST_F(TargetCommandTest, CharucoPdfIsDetectedWithEveryIdAtScale) {
  const CommandRun r = Target(std::string(kCharucoArgs) + " --out " + Out("b.pdf"));
  ASSERT_EQ(r.status, 0) << r.output;
  const std::string pdf = Read(Out("b.pdf"));
  ASSERT_EQ(pdf.rfind("%PDF-1.4\n", 0), 0u);
  EXPECT_EQ(pdf.substr(pdf.size() - 6), "%%EOF\n");
  // The cross-reference table points at each object.
  const size_t xref = pdf.rfind("\nxref\n");
  ASSERT_NE(xref, std::string::npos);
  const size_t startxref = pdf.rfind("startxref\n");
  EXPECT_EQ(std::stoul(pdf.substr(startxref + 10)), xref + 1);
  std::istringstream table(pdf.substr(xref + 6));
  int first = 0, count = 0;
  table >> first >> count;
  ASSERT_EQ(count, 7);
  for (int k = 0; k < count; ++k) {
    std::string offset, generation, kind;
    table >> offset >> generation >> kind;
    if (k == 0) continue;
    EXPECT_EQ(
        pdf.compare(std::stoul(offset), std::to_string(k).size() + 6, std::to_string(k) + " 0 obj"),
        0)
        << "object " << k;
  }
  EXPECT_NE(pdf.find("/MediaBox [0 0 841.8898 595.2756]"), std::string::npos);
  EXPECT_NE(pdf.find("(ChArUco, 8x6 squares of 25 mm, markers 18 mm, DICT_5X5_1000) Tj"),
            std::string::npos);
  const double pt = 72.0 / 25.4;
  TargetPage page;
  page.width_mm = 297.0;
  page.height_mm = 210.0;
  const std::regex re("([0-9.]+) ([0-9.]+) ([0-9.]+) ([0-9.]+) re\n");
  for (auto it = std::sregex_iterator(pdf.begin(), pdf.end(), re); it != std::sregex_iterator();
       ++it) {
    const double x = std::stod((*it)[1]) / pt, y = std::stod((*it)[2]) / pt;
    const double w = std::stod((*it)[3]) / pt, h = std::stod((*it)[4]) / pt;
    page.rects.push_back({x, page.height_mm - y - h, w, h});
  }
  ASSERT_GT(page.rects.size(), 24u);
  CheckCharucoPage(TargetPageRaster(page, 150.0), 150.0, Eigen::Vector2d(48.5, 10.0), "pdf");
}

TEST_F(TargetCommandTest, ChessboardPngIsDetectedAtScale) {
  const CommandRun r =
      Target("--board 11x8 --square-mm 18 --paper A4 --dpi 200 --out " + Out("c.png"));
  ASSERT_EQ(r.status, 0) << r.output;
  const cv::Mat image = cv::imread(Out("c.png"), cv::IMREAD_GRAYSCALE);
  ASSERT_FALSE(image.empty());
  BoardSpec board;
  board.square_mm = 18.0;
  const BoardDetection d = DetectBoard(AsSeen(image), board);
  ASSERT_TRUE(d.found) << d.BriefReport();
  const double ppmm = 200.0 / 25.4;
  const Eigen::Vector2d origin((297.0 - 12 * 18.0) / 2.0, 10.0);
  double max_error = 0.0;
  for (int i = 0; i < board.NumCorners(); ++i) {
    const int col = i % board.cols, row = i / board.cols;
    const Eigen::Vector2d expected((origin.x() + (col + 1) * 18.0) * ppmm - 0.5,
                                   (origin.y() + (row + 1) * 18.0) * ppmm - 0.5);
    max_error = std::max(max_error, (d.corners_px[i] - expected).norm());
  }
  EXPECT_LT(max_error, 0.05);
  const int bottom = static_cast<int>((10.0 + 9 * 18.0) * ppmm);
  EXPECT_NEAR(LongestDarkRun(image, bottom + 2, bottom + static_cast<int>(12 * ppmm)), 100.0 * ppmm,
              1.0);
  std::printf("chessboard png 200 dpi: 88 corners in canonical order, max error %.4f px\n",
              max_error);
}

TEST_F(TargetCommandTest, ABoardThatDoesNotFitIsRefusedWithTheLargestSquareThatWould) {
  const CommandRun r = Target("--target charuco --paper A4 --out " + Out("b.svg"));
  EXPECT_EQ(r.status, 2) << r.output;
  EXPECT_NE(r.output.find("calibd target: the board (12x9 squares of 30 mm: 360 x 270 mm) needs "
                          "380 x 317 mm"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("does not fit A4 (210 x 297 mm) either way round: use a larger paper "
                          "or a square of at most"),
            std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(Out("b.svg")));
  const CommandRun custom = Target("--paper 300x200 --board 11x8 --square-mm 30 --out x.svg");
  EXPECT_EQ(custom.status, 2);
  EXPECT_NE(custom.output.find("does not fit 300 x 200 mm"), std::string::npos) << custom.output;
}

TEST_F(TargetCommandTest, HostileArgumentsGetAnErrorNamingWhatIsWrong) {
  const std::string out = " --out " + Out("b.svg");
  const std::pair<std::string, std::string> cases[] = {
      {"--paper A4", "missing --out"},
      {"--out " + Out("b.svg"), "missing --paper"},
      {"--paper B5" + out, "paper 'B5': expected A4, A3, letter or WIDTHxHEIGHT in mm"},
      {"--paper 300x" + out, "paper '300x'"},
      {"--paper 10x10" + out, "each in [50, 5000]"},
      {"--paper A4 --out " + Out("b.jpg"), "the extension must be .svg, .pdf or .png"},
      {"--paper A4 --dpi 300" + out, "--dpi goes with a .png --out"},
      {"--paper A4 --dpi 0 --out " + Out("b.png"), "--dpi '0': must be a number in [50, 1200]"},
      {"--paper A4 --dpi abc --out " + Out("b.png"), "--dpi 'abc'"},
      {"--paper A4 --target aruco" + out, "--target 'aruco': must be chessboard or charuco"},
      {"--paper A4 --squares 12x9" + out, "--squares goes with --target charuco"},
      {"--paper A4 --target charuco --board 11x8" + out, "--board is the chessboard's"},
      {"--paper A4 --square-mm -3" + out, "--square-mm '-3': must be a number > 0"},
      {"--paper A4 --square-mm nan" + out, "--square-mm 'nan'"},
      {"--paper A4 --board 2x8" + out, "--board: board size '2x8' is malformed"},
      {"--paper A4 --target charuco --squares 12" + out, "--squares: squares '12' is malformed"},
      {"--paper A4 --target charuco --square-mm 10 --marker-mm 10" + out,
       "board.marker_mm = 10: must be < board.square_mm = 10"},
      {"--paper A4 --target charuco --dictionary DICT_5X5_9" + out,
       "board.dictionary = \"DICT_5X5_9\": unknown"},
      {"--paper A4 --target charuco --squares 12x9 --dictionary DICT_4X4_50" + out,
       "board.dictionary = DICT_4X4_50 has 50 markers: a 12x9 board needs 54"},
      {"--paper A4 --colour red" + out, "unknown option '--colour'"},
  };
  for (const auto& [args, expected] : cases) {
    const CommandRun r = Target(args);
    EXPECT_EQ(r.status, 2) << args << "\n" << r.output;
    EXPECT_NE(r.output.find("calibd target: "), std::string::npos) << r.output;
    EXPECT_NE(r.output.find(expected), std::string::npos) << args << "\n" << r.output;
  }
  EXPECT_FALSE(fs::exists(Out("b.svg")));
  const CommandRun missing_dir =
      Target("--paper A3 --square-mm 20 --out " + Out("no/such/dir/b.svg"));
  EXPECT_EQ(missing_dir.status, 1) << missing_dir.output;
  EXPECT_NE(missing_dir.output.find("does not exist"), std::string::npos) << missing_dir.output;
}

}  // namespace
}  // namespace calibd
