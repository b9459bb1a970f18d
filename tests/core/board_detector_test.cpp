#include "core/board_detector.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>

#include <gtest/gtest.h>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

// The board's centre `distance_mm` in front of the camera, aimed at pixel-plane offset
// (dx_mm, dy_mm), rotated by `rvec`.
Pose PoseAt(const BoardSpec& board, const Eigen::Vector3d& rvec, double distance_mm,
            double dx_mm = 0.0, double dy_mm = 0.0) {
  Pose p;
  p.rvec = rvec;
  const Eigen::Vector3d centre((board.cols - 1) * board.square_mm / 2,
                               (board.rows - 1) * board.square_mm / 2, 0.0);
  p.tvec_mm = Eigen::Vector3d(dx_mm, dy_mm, distance_mm) - RotationFromAngleAxis(rvec) * centre;
  return p;
}

cv::Mat Render(const BoardSpec& board, const Pose& pose, double blur_sigma_px = 0.8,
               std::uint64_t seed = 1) {
  RenderOptions options;
  options.blur_sigma_px = blur_sigma_px;
  options.seed = seed;
  return RenderBoardView(MantaG201Camera(), MantaG201ImageSize(), board, pose, options);
}

// Largest distance between detected and true corners, index by index.
double MaxError(const std::vector<Eigen::Vector2d>& detected,
                const std::vector<Eigen::Vector2d>& truth) {
  EXPECT_EQ(detected.size(), truth.size());
  double worst = 0.0;
  for (size_t i = 0; i < std::min(detected.size(), truth.size()); ++i) {
    worst = std::max(worst, (detected[i] - truth[i]).norm());
  }
  return worst;
}

TEST(BoardDetector, CanonicalOrderUnderInPlaneRotationsByColour) {
  // 11 x 8: cols + rows odd, so the square colours fix corner 0 in every orientation.
  const BoardSpec board;
  for (double roll_deg : {0.0, 90.0, 180.0, 270.0, 135.0}) {
    SCOPED_TRACE("roll " + std::to_string(roll_deg) + " deg");
    const Eigen::Matrix3d rotation =
        RotationFromAngleAxis(Eigen::Vector3d(0.35, -0.2, 0.0)) *
        RotationFromAngleAxis(Eigen::Vector3d(0, 0, roll_deg * std::numbers::pi / 180));
    const Pose pose = PoseAt(board, AngleAxisFromRotation(rotation), 950.0);
    const BoardDetection d = DetectBoard(Render(board, pose), board);
    ASSERT_TRUE(d.found) << d.BriefReport();
    EXPECT_EQ(d.failure, DetectionFailure::kNone);
    EXPECT_EQ(d.orientation, OrientationRule::kSquareColour);
    EXPECT_LT(MaxError(d.corners_px, TrueCorners(MantaG201Camera(), board, pose)), 0.08);
    EXPECT_EQ(d.num_model_fitted, board.NumCorners());
  }
}

TEST(BoardDetector, EvenBoardsFollowTheImageRule) {
  // 9 x 7: cols + rows even, a half turn maps the colours onto themselves. The image rule
  // puts corner 0 where the board's x axis points right in the image.
  const BoardSpec board{9, 7, 30.0};
  for (double roll : {0.0, std::numbers::pi}) {
    const Eigen::Matrix3d rotation = RotationFromAngleAxis(Eigen::Vector3d(0.2, 0.1, 0.1)) *
                                     RotationFromAngleAxis(Eigen::Vector3d(0, 0, roll));
    const Pose pose = PoseAt(board, AngleAxisFromRotation(rotation), 900.0);
    const BoardDetection d = DetectBoard(Render(board, pose), board);
    ASSERT_TRUE(d.found) << d.BriefReport();
    EXPECT_EQ(d.orientation, OrientationRule::kImageRule);
    std::vector<Eigen::Vector2d> truth = TrueCorners(MantaG201Camera(), board, pose);
    if (roll != 0.0) std::reverse(truth.begin(), truth.end());  // corner 0 swaps ends
    EXPECT_LT(MaxError(d.corners_px, truth), 0.08) << "roll " << roll;
    EXPECT_GT(d.corners_px.back().x(), d.corners_px.front().x());
  }
}

TEST(BoardDetector, RejectsBoardsTouchingTheBorder) {
  const BoardSpec board;
  // Board in the top-left region: fully visible, nearest corner ~110 px from the border.
  const Pose pose = PoseAt(board, Eigen::Vector3d(0.1, 0.1, 0.0), 1100.0, -190.0, -150.0);
  const cv::Mat image = Render(board, pose);
  double nearest = 1e9;
  for (const Eigen::Vector2d& c : TrueCorners(MantaG201Camera(), board, pose)) {
    nearest = std::min({nearest, c.x(), c.y()});
  }
  ASSERT_GT(nearest, 30.0);
  ASSERT_LT(nearest, 250.0);
  const BoardDetection ok = DetectBoard(image, board);
  EXPECT_TRUE(ok.found) << ok.BriefReport();
  DetectorOptions strict;
  strict.border_margin_px = nearest + 5.0;
  const BoardDetection rejected = DetectBoard(image, board, strict);
  EXPECT_FALSE(rejected.found);
  EXPECT_EQ(rejected.failure, DetectionFailure::kTouchesBorder);
  EXPECT_EQ(rejected.corners_px.size(), 88u);  // coarse corners, for guidance
  EXPECT_NE(rejected.BriefReport().find("touches_border"), std::string::npos);
}

TEST(BoardDetector, NoBoardImage) {
  const BoardSpec board;
  // The board behind the camera: only the textured background is seen.
  Pose behind;
  behind.tvec_mm = Eigen::Vector3d(0, 0, -1000);
  const BoardDetection d = DetectBoard(Render(board, behind), board);
  EXPECT_FALSE(d.found);
  EXPECT_EQ(d.failure, DetectionFailure::kNoBoard);
  EXPECT_TRUE(d.corners_px.empty());
  EXPECT_EQ(d.sharpness_per_px, 0.0);
  // A board with another corner count is not this board.
  const BoardDetection other = DetectBoard(
      Render(board, PoseAt(board, Eigen::Vector3d(0.1, 0, 0), 900)), BoardSpec{7, 5, 30.0});
  EXPECT_EQ(other.failure, DetectionFailure::kNoBoard);
}

TEST(BoardDetector, SharpnessFallsWithBlurAndIgnoresContrast) {
  const BoardSpec board;
  const Pose pose = PoseAt(board, Eigen::Vector3d(0.3, 0.2, 0.1), 900.0);
  double previous = 1e9;
  for (double blur : {0.5, 1.0, 1.6, 2.4}) {
    const BoardDetection d = DetectBoard(Render(board, pose, blur), board);
    ASSERT_TRUE(d.found) << "blur " << blur << ": " << d.BriefReport();
    EXPECT_LT(d.sharpness_per_px, previous) << "blur " << blur;
    previous = d.sharpness_per_px;
    // The fitted edge sigma is about the optical blur plus the pixel's box (variance 1/12
    // px^2); at small blur their sum is not quite Gaussian, hence the 20%.
    const double expected = std::sqrt(blur * blur + 1.0 / 12.0);
    EXPECT_NEAR(d.edge_sigma_px, expected, 0.2 * expected) << "blur " << blur;
  }
  // Half the contrast, same optics: the same sharpness.
  RenderOptions dim;
  dim.black_level = 60;
  dim.white_level = 150;
  const cv::Mat dim_image =
      RenderBoardView(MantaG201Camera(), MantaG201ImageSize(), board, pose, dim);
  const BoardDetection bright = DetectBoard(Render(board, pose), board);
  const BoardDetection faint = DetectBoard(dim_image, board);
  ASSERT_TRUE(bright.found && faint.found);
  EXPECT_NEAR(faint.sharpness_per_px / bright.sharpness_per_px, 1.0, 0.05);
  EXPECT_NEAR(faint.contrast / bright.contrast, 90.0 / 190.0, 0.05);
}

TEST(BoardDetector, MotionBlurLowersSharpnessButKeepsTheCorners) {
  // A hand-held exposure: the board moves 3 mm (about 6 px) sideways, centred on `pose`.
  const BoardSpec board;
  const Pose pose = PoseAt(board, Eigen::Vector3d(0.25, -0.3, 0.2), 900.0);
  Pose start = pose, end = pose;
  start.tvec_mm.x() -= 1.5;
  end.tvec_mm.x() += 1.5;
  const cv::Mat moving =
      RenderBoardView(MantaG201Camera(), MantaG201ImageSize(), board, start, RenderOptions(), end);
  const BoardDetection blurred = DetectBoard(moving, board);
  const BoardDetection still = DetectBoard(Render(board, pose), board);
  ASSERT_TRUE(blurred.found) << blurred.BriefReport();
  ASSERT_TRUE(still.found) << still.BriefReport();
  EXPECT_LT(blurred.sharpness_per_px, 0.8 * still.sharpness_per_px);
  EXPECT_LT(MaxError(blurred.corners_px, TrueCorners(MantaG201Camera(), board, pose)), 0.1);
}

TEST(BoardDetector, LocateThenRefineIsDetectBoard) {
  const BoardSpec board;
  const Pose pose = PoseAt(board, Eigen::Vector3d(0.3, -0.25, 0.15), 950.0, 40.0, -20.0);
  const cv::Mat image = Render(board, pose);
  const std::vector<Eigen::Vector2d> truth = TrueCorners(MantaG201Camera(), board, pose);
  LocatedBoard located = LocateBoard(image, board);
  ASSERT_TRUE(located.detection.found) << located.detection.BriefReport();
  EXPECT_TRUE(located.detection.located_only);
  EXPECT_EQ(located.detection.sharpness_per_px, 0.0);
  EXPECT_EQ(located.detection.num_model_fitted, 0);
  EXPECT_LT(MaxError(located.detection.corners_px, truth), 0.3) << "cornerSubPix precision";
  EXPECT_NE(located.detection.BriefReport().find("not fitted"), std::string::npos);
  EXPECT_TRUE(nlohmann::json(located.detection).at("located_only").get<bool>());

  const BoardDetection refined = RefineLocatedBoard(std::move(located), board);
  const BoardDetection direct = DetectBoard(image, board);
  ASSERT_TRUE(refined.found) << refined.BriefReport();
  EXPECT_FALSE(refined.located_only);
  EXPECT_EQ(refined.corners_px, direct.corners_px);
  EXPECT_EQ(refined.sharpness_per_px, direct.sharpness_per_px);
  EXPECT_EQ(refined.num_model_fitted, direct.num_model_fitted);
  EXPECT_LT(MaxError(refined.corners_px, truth), 0.05);
  // What is not a located detection comes back unchanged.
  const BoardDetection again = RefineLocatedBoard(LocatedBoard{direct, {}, {}, 0.0}, board);
  EXPECT_EQ(again.corners_px, direct.corners_px);
  LocatedBoard none = LocateBoard(cv::Mat(1234, 1624, CV_8UC1, cv::Scalar(128)), board);
  EXPECT_FALSE(none.detection.found);
  EXPECT_EQ(RefineLocatedBoard(std::move(none), board).failure, DetectionFailure::kNoBoard);
}

TEST(BoardDetector, EveryPyramidLevelMapsBackToFullResolution) {
  // 1624 x 1234 halves to 812 x 617, whose odd last row is dropped before the next halving:
  // the corners found at half and at quarter resolution land on the same full-resolution
  // corners.
  const BoardSpec board;
  const Pose pose = PoseAt(board, Eigen::Vector3d(-0.2, 0.3, 0.1), 700.0);
  const cv::Mat image = Render(board, pose);
  const std::vector<Eigen::Vector2d> truth = TrueCorners(MantaG201Camera(), board, pose);
  for (int level : {1, 2}) {
    SCOPED_TRACE("level " + std::to_string(level));
    DetectorOptions options;
    options.first_level = options.last_level = level;
    options.min_search_width_px = 0;
    const BoardDetection d = DetectBoard(image, board, options);
    ASSERT_TRUE(d.found) << d.BriefReport();
    EXPECT_EQ(d.pyramid_level, level);
    EXPECT_LT(MaxError(d.corners_px, truth), 0.05);
  }
}

TEST(BoardDetector, Accepts16BitImagesByScaling) {
  const BoardSpec board;
  const Pose pose = PoseAt(board, Eigen::Vector3d(-0.3, 0.25, 0.2), 1000.0);
  const cv::Mat image8 = Render(board, pose);
  double max8 = 0;
  cv::minMaxLoc(image8, nullptr, &max8);
  cv::Mat image16;
  image8.convertTo(image16, CV_16U, 4080.0 / max8);  // 12-bit data in a 16-bit container
  const BoardDetection d8 = DetectBoard(image8, board);
  const BoardDetection d16 = DetectBoard(image16, board);
  ASSERT_TRUE(d8.found);
  ASSERT_TRUE(d16.found) << d16.BriefReport();
  EXPECT_LT(MaxError(d16.corners_px, d8.corners_px), 0.01);
  EXPECT_LT(MaxError(d16.corners_px, TrueCorners(MantaG201Camera(), board, pose)), 0.08);
}

TEST(BoardDetector, RejectsBadInputWithAClearMessage) {
  const BoardSpec board;
  BoardDetection d = DetectBoard(cv::Mat(100, 100, CV_8UC3, cv::Scalar::all(0)), board);
  EXPECT_EQ(d.failure, DetectionFailure::kInvalidInput);
  EXPECT_EQ(d.message, "image type CV_8UC3: expected CV_8UC1 or CV_16UC1 (single-channel grey)");
  d = DetectBoard(cv::Mat(100, 100, CV_32FC1, cv::Scalar::all(0)), board);
  EXPECT_EQ(d.failure, DetectionFailure::kInvalidInput);
  EXPECT_NE(d.message.find("CV_32FC1"), std::string::npos);
  d = DetectBoard(cv::Mat(), board);
  EXPECT_EQ(d.failure, DetectionFailure::kInvalidInput);
  EXPECT_EQ(d.message, "image is empty");
  d = DetectBoard(cv::Mat(100, 100, CV_8UC1, cv::Scalar::all(0)), BoardSpec{2, 8, 30.0});
  EXPECT_EQ(d.failure, DetectionFailure::kInvalidInput);
  EXPECT_EQ(d.message, "board.cols = 2: must be >= 3");
  DetectorOptions options;
  options.first_level = 3;
  options.refiner.max_iterations = 0;
  d = DetectBoard(cv::Mat(100, 100, CV_8UC1, cv::Scalar::all(0)), board, options);
  EXPECT_EQ(d.failure, DetectionFailure::kInvalidInput);
  EXPECT_NE(d.message.find("detector.first_level = 3: must be <= detector.last_level = 2"),
            std::string::npos);
  EXPECT_NE(d.message.find("detector.refiner.max_iterations = 0"), std::string::npos);
  // An all-black 16-bit frame is no board, not a division by zero.
  d = DetectBoard(cv::Mat(200, 200, CV_16UC1, cv::Scalar::all(0)), board);
  EXPECT_EQ(d.failure, DetectionFailure::kNoBoard);
}

// Real photographs: OpenCV's sample views (Debian package opencv-doc, 9 x 6 corners, 25 mm,
// 640 x 480). Every board is found, and OpenCV's calibrateCamera fits DetectBoard's corners
// more closely than the plain OpenCV corners (findChessboardCorners + cornerSubPix 11 x 11).
TEST(BoardDetector, RealPhotographsFromOpenCvSamples) {
  const std::string dir = "/usr/share/doc/opencv-doc/examples/data/";
  const BoardSpec board{9, 6, 25.0};
  std::vector<cv::Point3f> object;
  for (const Eigen::Vector3d& p : board.CornersInBoard()) object.emplace_back(p.x(), p.y(), 0);
  std::vector<std::vector<cv::Point3f>> objects;
  std::vector<std::vector<cv::Point2f>> ours, opencv;
  int num_images = 0;
  for (int i = 1; i <= 14; ++i) {
    char name[32];
    std::snprintf(name, sizeof(name), "left%02d.jpg", i);
    const cv::Mat image = cv::imread(dir + name, cv::IMREAD_GRAYSCALE);
    if (image.empty()) continue;  // the sample set has no left10.jpg
    ++num_images;
    const BoardDetection d = DetectBoard(image, board);
    EXPECT_TRUE(d.found) << name << ": " << d.BriefReport();
    std::vector<cv::Point2f> reference;
    if (!d.found || !cv::findChessboardCorners(image, cv::Size(9, 6), reference)) continue;
    cv::cornerSubPix(image, reference, cv::Size(5, 5), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 30, 0.001));
    std::vector<cv::Point2f> mine;
    for (const Eigen::Vector2d& c : d.corners_px) mine.emplace_back(c.x(), c.y());
    ours.push_back(mine);
    opencv.push_back(reference);
    objects.push_back(object);
  }
  if (num_images == 0) GTEST_SKIP() << "opencv-doc sample images not installed in " << dir;
  ASSERT_GE(ours.size(), 10u);
  cv::Mat k, dist;
  std::vector<cv::Mat> rvecs, tvecs;
  const double rms_ours =
      cv::calibrateCamera(objects, ours, cv::Size(640, 480), k, dist, rvecs, tvecs);
  const double rms_opencv =
      cv::calibrateCamera(objects, opencv, cv::Size(640, 480), k, dist, rvecs, tvecs);
  std::printf(
      "calibrateCamera RMS on %zu photos: DetectBoard corners %.4f px, "
      "findChessboardCorners + cornerSubPix %.4f px\n",
      ours.size(), rms_ours, rms_opencv);
  EXPECT_LT(rms_ours, rms_opencv);
}

// The bundled replay set: every board found, corners close to the ground truth.
TEST(BoardDetector, FindsEveryBoardOfTheReplaySet) {
  const std::string dir = std::string(CALIBD_SOURCE_DIR) + "/replay_data/manta_seed15/";
  GroundTruth truth;
  std::string error;
  ASSERT_TRUE(ReadGroundTruthFile(dir + "ground_truth.json", &truth, &error)) << error;
  double se = 0.0;
  int n = 0;
  for (const GroundTruthView& view : truth.views) {
    const cv::Mat image = cv::imread(dir + view.image, cv::IMREAD_UNCHANGED);
    const BoardDetection d = DetectBoard(image, truth.board);
    ASSERT_TRUE(d.found) << view.image << ": " << d.BriefReport();
    EXPECT_EQ(d.num_model_fitted, truth.board.NumCorners()) << view.image;
    EXPECT_LT(MaxError(d.corners_px, view.corners_px), 0.06) << view.image;
    for (size_t i = 0; i < d.corners_px.size(); ++i) {
      se += (d.corners_px[i] - view.corners_px[i]).squaredNorm();
      ++n;
    }
  }
  const double rms = std::sqrt(se / n);
  std::printf("replay set: %d corners, RMS error %.4f px\n", n, rms);
  EXPECT_LT(rms, 0.02);
}

TEST(BoardDetector, OptionsJsonRoundTripsAndKeepsDefaults) {
  DetectorOptions options;
  options.border_margin_px = 25.0;
  options.refiner.half_window_px = 4;
  const nlohmann::json j = options;
  EXPECT_EQ(j.at("refiner").at("half_window_px"), 4);
  const DetectorOptions back = j.get<DetectorOptions>();
  EXPECT_EQ(back.border_margin_px, 25.0);
  EXPECT_EQ(back.refiner.half_window_px, 4);
  const DetectorOptions partial = nlohmann::json{{"last_level", 3}}.get<DetectorOptions>();
  EXPECT_EQ(partial.last_level, 3);
  EXPECT_EQ(partial.first_level, DetectorOptions().first_level);
  EXPECT_EQ(partial.refiner.max_iterations, CornerRefinerOptions().max_iterations);
}

TEST(BoardDetector, DetectionJsonCarriesTheFailure) {
  const BoardDetection d = DetectBoard(cv::Mat(), BoardSpec());
  const nlohmann::json j = d;
  EXPECT_EQ(j.at("failure"), "invalid_input");
  EXPECT_EQ(j.at("found"), false);
  EXPECT_EQ(j.at("message"), "image is empty");
}

}  // namespace
}  // namespace calibd
