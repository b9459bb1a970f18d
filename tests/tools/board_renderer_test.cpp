#include "tools/render/board_renderer.h"

#include <cmath>
#include <filesystem>
#include <numbers>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace calibd {
namespace {

// A distortion-free camera for tests that reason about exact pixel coverage.
CameraIntrinsics PinholeCamera() {
  CameraIntrinsics c;
  c.fx_px = c.fy_px = 1000.0;
  c.cx_px = 320.0;
  c.cy_px = 240.0;
  return c;
}

Pose CentredPose(const BoardSpec& board, const Eigen::Vector3d& rvec, double distance_mm) {
  Pose p;
  p.rvec = rvec;
  const Eigen::Vector3d centre((board.cols - 1) * board.square_mm / 2,
                               (board.rows - 1) * board.square_mm / 2, 0.0);
  p.tvec_mm = Eigen::Vector3d(0, 0, distance_mm) - RotationFromAngleAxis(rvec) * centre;
  return p;
}

double Bilinear(const cv::Mat& image, const Eigen::Vector2d& uv) {
  cv::Mat patch;
  cv::getRectSubPix(image, cv::Size(1, 1), cv::Point2f(uv.x(), uv.y()), patch, CV_32F);
  return patch.at<float>(0, 0);
}

TEST(BoardRenderer, TrueCornersAreSaddlesWithTheDocumentedColours) {
  const CameraIntrinsics camera = MantaG201Camera();
  const BoardSpec board;
  const Pose pose = CentredPose(board, Eigen::Vector3d(0.3, -0.25, 0.4), 900.0);
  RenderOptions options;
  const cv::Mat image = RenderBoardView(camera, MantaG201ImageSize(), board, pose, options);
  ASSERT_EQ(image.type(), CV_8UC1);
  ASSERT_EQ(image.cols, 1624);
  ASSERT_EQ(image.rows, 1234);
  const double s = board.square_mm;
  for (const Eigen::Vector3d& corner : board.CornersInBoard()) {
    // The four quadrants around the corner, a quarter square away on the board.
    double value[2][2];
    for (int dy = 0; dy < 2; ++dy) {
      for (int dx = 0; dx < 2; ++dx) {
        const Eigen::Vector3d p =
            corner + Eigen::Vector3d((dx ? 0.25 : -0.25) * s, (dy ? 0.25 : -0.25) * s, 0.0);
        value[dy][dx] = Bilinear(image, ProjectBoardPoint(camera, pose, p));
      }
    }
    // Square (i, j) = floor(x / s), floor(y / s) is black when i + j is even.
    const int i = static_cast<int>(std::lround(corner.x() / s));
    const int j = static_cast<int>(std::lround(corner.y() / s));
    const bool lower_right_black = (i + j) % 2 == 0;
    const double dark = lower_right_black ? value[1][1] : value[1][0];
    const double light = lower_right_black ? value[1][0] : value[1][1];
    EXPECT_LT(dark, options.black_level + 15) << "corner " << i << "," << j;
    EXPECT_GT(light, options.white_level - 15) << "corner " << i << "," << j;
    // Saddle: diagonal quadrants equal, adjacent ones differ by nearly the full contrast.
    EXPECT_NEAR(value[0][0], value[1][1], 15.0);
    EXPECT_NEAR(value[0][1], value[1][0], 15.0);
    EXPECT_GT(std::abs(value[0][0] - value[0][1]), 150.0);
  }
}

TEST(BoardRenderer, IntegratesThePixelAreaWithCentresAtIntegers) {
  // Distortion-free, fronto-parallel: corner 0 projects to (100.25, 200.0), squares are 30 px.
  const CameraIntrinsics camera = PinholeCamera();
  const BoardSpec board{5, 4, 30.0};
  Pose pose;
  pose.tvec_mm = Eigen::Vector3d(100.25 - camera.cx_px, 200.0 - camera.cy_px, 1000.0);
  RenderOptions options;
  options.blur_sigma_px = 0.0;
  options.noise_sigma = 0.0;
  const cv::Mat image = RenderBoardView(camera, {640, 480}, board, pose, options);
  // Pixel u = 100 spans [99.5, 100.5): 3/4 in square (-1, 0) (white), 1/4 in (0, 0) (black).
  const double expected = 0.75 * options.white_level + 0.25 * options.black_level;
  EXPECT_NEAR(image.at<uint8_t>(210, 100), expected, 1.5);
  EXPECT_EQ(image.at<uint8_t>(210, 99), options.white_level);
  EXPECT_EQ(image.at<uint8_t>(210, 101), options.black_level);
  // Row v = 200 spans [199.5, 200.5): half in square (0, -1) (white), half in (0, 0).
  EXPECT_NEAR(image.at<uint8_t>(200, 110), 0.5 * (options.white_level + options.black_level), 1.5);
}

TEST(BoardRenderer, DeterministicFromTheSeed) {
  const CameraIntrinsics camera = PinholeCamera();
  const BoardSpec board{6, 5, 20.0};
  const Pose pose = CentredPose(board, Eigen::Vector3d(0.2, 0.3, 0.1), 500.0);
  RenderOptions options;
  options.seed = 7;
  const cv::Mat a = RenderBoardView(camera, {640, 480}, board, pose, options);
  const cv::Mat b = RenderBoardView(camera, {640, 480}, board, pose, options);
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0);
  // The same bytes on one thread.
  const int threads = cv::getNumThreads();
  cv::setNumThreads(1);
  const cv::Mat single = RenderBoardView(camera, {640, 480}, board, pose, options);
  cv::setNumThreads(threads);
  EXPECT_EQ(cv::norm(a, single, cv::NORM_INF), 0.0);
  options.seed = 8;
  const cv::Mat c = RenderBoardView(camera, {640, 480}, board, pose, options);
  EXPECT_GT(cv::norm(a, c, cv::NORM_L1), 0.0);
}

TEST(BoardRenderer, NoiseHasTheRequestedSigma) {
  const CameraIntrinsics camera = PinholeCamera();
  const BoardSpec board{6, 5, 20.0};
  const Pose pose = CentredPose(board, Eigen::Vector3d(0.1, 0.0, 0.0), 500.0);
  RenderOptions options;
  options.noise_sigma = 0.0;
  cv::Mat clean, noisy;
  RenderBoardView(camera, {640, 480}, board, pose, options).convertTo(clean, CV_64F);
  options.noise_sigma = 3.0;
  RenderBoardView(camera, {640, 480}, board, pose, options).convertTo(noisy, CV_64F);
  cv::Scalar mean, stddev;
  cv::meanStdDev(noisy - clean, mean, stddev);
  EXPECT_NEAR(mean[0], 0.0, 0.05);
  EXPECT_NEAR(stddev[0], std::sqrt(9.0 + 1.0 / 6.0), 0.1);  // noise plus double rounding
}

TEST(BoardRenderer, MotionBlurSpreadsEdgesAlongTheMotion) {
  const CameraIntrinsics camera = PinholeCamera();
  const BoardSpec board{6, 5, 20.0};
  const Pose pose = CentredPose(board, Eigen::Vector3d(0.0, 0.0, 0.0), 500.0);
  Pose end = pose;
  end.tvec_mm.x() += 5.0;  // 10 px to the right over the exposure
  RenderOptions options;
  options.noise_sigma = 0.0;
  const cv::Mat still = RenderBoardView(camera, {640, 480}, board, pose, options);
  const cv::Mat moving = RenderBoardView(camera, {640, 480}, board, pose, options, end);
  auto gradient_energy = [](const cv::Mat& image, int dx, int dy) {
    cv::Mat g;
    cv::Sobel(image, g, CV_64F, dx, dy);
    return cv::norm(g, cv::NORM_L2SQR);
  };
  // Vertical edges (x gradient) blur, horizontal edges (y gradient) stay nearly as sharp.
  EXPECT_LT(gradient_energy(moving, 1, 0), 0.6 * gradient_energy(still, 1, 0));
  EXPECT_GT(gradient_energy(moving, 0, 1), 0.9 * gradient_energy(still, 0, 1));
}

TEST(BoardRenderer, ValidatesOptions) {
  RenderOptions options;
  EXPECT_TRUE(options.Validate().empty());
  options.supersample = 0;
  options.black_level = 230;
  options.noise_sigma = -1;
  const auto errors = options.Validate();
  ASSERT_EQ(errors.size(), 3u);
  EXPECT_EQ(errors[0], "render.supersample = 0: must be in [1, 16]");
  EXPECT_NE(errors[1].find("render.noise_sigma = -1"), std::string::npos);
  EXPECT_NE(errors[2].find("render.black_level = 230: must be < render.white_level"),
            std::string::npos);
}

TEST(ViewGenerator, ViewsAreDiverseAndKeepTheBoardInsideTheImage) {
  const CameraIntrinsics camera = MantaG201Camera();
  const ImageSize size = MantaG201ImageSize();
  const BoardSpec board;
  ViewGeneratorOptions options;
  options.num_views = 27;
  options.seed = 15;
  std::string error;
  const std::vector<Pose> views = GenerateViews(camera, size, board, options, 1.0, &error);
  ASSERT_EQ(views.size(), 27u) << error;
  double min_distance = 1e9, max_distance = 0, max_tilt = 0;
  int left = 0, right = 0, top = 0, bottom = 0, central = 0;
  std::vector<double> tilt_directions;
  for (const Pose& view : views) {
    EXPECT_TRUE(BoardInsideImage(camera, size, board, view, 1.0, options.image_margin_px));
    for (const Eigen::Vector2d& c : TrueCorners(camera, board, view)) {
      EXPECT_GE(c.x(), options.image_margin_px);
      EXPECT_GE(c.y(), options.image_margin_px);
      EXPECT_LE(c.x(), size.width - 1 - options.image_margin_px);
      EXPECT_LE(c.y(), size.height - 1 - options.image_margin_px);
    }
    const Eigen::Vector3d centre =
        RotationFromAngleAxis(view.rvec) *
            Eigen::Vector3d((board.cols - 1) * 15.0, (board.rows - 1) * 15.0, 0) +
        view.tvec_mm;
    min_distance = std::min(min_distance, centre.norm());
    max_distance = std::max(max_distance, centre.norm());
    const Eigen::Vector3d normal = RotationFromAngleAxis(view.rvec).col(2);
    const double tilt_deg = std::acos(normal.z()) * 180.0 / std::numbers::pi;
    max_tilt = std::max(max_tilt, tilt_deg);
    tilt_directions.push_back(std::atan2(normal.y(), normal.x()));
    const Eigen::Vector2d uv = Project(camera, centre);
    left += uv.x() < 0.4 * size.width;
    right += uv.x() > 0.6 * size.width;
    top += uv.y() < 0.4 * size.height;
    bottom += uv.y() > 0.6 * size.height;
    central += std::abs(uv.x() - size.width / 2.0) < 0.1 * size.width &&
               std::abs(uv.y() - size.height / 2.0) < 0.1 * size.height;
  }
  EXPECT_GE(min_distance, 550.0);
  EXPECT_LE(max_distance, 1400.0);
  EXPECT_GE(max_distance - min_distance, 450.0);
  EXPECT_LE(max_tilt, 45.5);
  EXPECT_GE(max_tilt, 35.0);
  EXPECT_GE(left, 3);
  EXPECT_GE(right, 3);
  EXPECT_GE(top, 3);
  EXPECT_GE(bottom, 3);
  EXPECT_GE(central, 1);
  // Tilt directions in all four quadrants.
  int quadrants[4] = {0, 0, 0, 0};
  for (double a : tilt_directions) {
    ++quadrants[static_cast<int>(std::floor((a + std::numbers::pi) / (std::numbers::pi / 2))) % 4];
  }
  for (int q : quadrants) EXPECT_GE(q, 2);

  // Deterministic from the seed, different for another seed.
  const std::vector<Pose> again = GenerateViews(camera, size, board, options, 1.0, &error);
  ASSERT_EQ(again.size(), views.size());
  for (size_t i = 0; i < views.size(); ++i) {
    EXPECT_EQ(again[i].rvec, views[i].rvec);
    EXPECT_EQ(again[i].tvec_mm, views[i].tvec_mm);
  }
  options.seed = 16;
  const std::vector<Pose> other = GenerateViews(camera, size, board, options, 1.0, &error);
  ASSERT_EQ(other.size(), views.size());
  EXPECT_NE(other[0].tvec_mm, views[0].tvec_mm);
}

TEST(ViewGenerator, ReportsABoardThatCannotFit) {
  ViewGeneratorOptions options;
  options.distance_min_mm = 50.0;
  options.distance_max_mm = 60.0;
  std::string error;
  const auto views =
      GenerateViews(MantaG201Camera(), MantaG201ImageSize(), BoardSpec(), options, 1.0, &error);
  EXPECT_TRUE(views.empty());
  EXPECT_NE(error.find("does not fit"), std::string::npos) << error;
  options.num_views = 0;
  GenerateViews(MantaG201Camera(), MantaG201ImageSize(), BoardSpec(), options, 1.0, &error);
  EXPECT_EQ(error, "views.num_views = 0: must be >= 1");
}

TEST(GroundTruth, RoundTripsThroughAFile) {
  GroundTruth truth;
  truth.camera = MantaG201Camera();
  truth.image_size = MantaG201ImageSize();
  truth.board = BoardSpec{4, 3, 25.0};
  truth.render.noise_sigma = 1.5;
  GroundTruthView view;
  view.image = "view00.png";
  view.cam_from_board.rvec = Eigen::Vector3d(0.1, -0.2, 0.3);
  view.cam_from_board.tvec_mm = Eigen::Vector3d(-40, 20, 800);
  view.corners_px = TrueCorners(truth.camera, truth.board, view.cam_from_board);
  view.render_seed = 15001;
  truth.views.push_back(view);
  const std::string path =
      (std::filesystem::path(CALIBD_BINARY_DIR) / "board_renderer_test_truth.json").string();
  std::string error;
  ASSERT_TRUE(WriteGroundTruthFile(path, truth, &error)) << error;
  GroundTruth back;
  ASSERT_TRUE(ReadGroundTruthFile(path, &back, &error)) << error;
  std::filesystem::remove(path);
  EXPECT_EQ(back.camera.fx_px, truth.camera.fx_px);
  EXPECT_EQ(back.camera.p2, truth.camera.p2);
  EXPECT_EQ(back.image_size, truth.image_size);
  EXPECT_EQ(back.board.cols, 4);
  EXPECT_EQ(back.render.noise_sigma, 1.5);
  ASSERT_EQ(back.views.size(), 1u);
  EXPECT_EQ(back.views[0].image, "view00.png");
  EXPECT_EQ(back.views[0].render_seed, 15001u);
  EXPECT_EQ(back.views[0].cam_from_board.tvec_mm, view.cam_from_board.tvec_mm);
  ASSERT_EQ(back.views[0].corners_px.size(), 12u);
  EXPECT_EQ(back.views[0].corners_px[11], view.corners_px[11]);

  nlohmann::json j = GroundTruthToJson(truth);
  j["views"][0]["corners_px"].erase(0);
  EXPECT_FALSE(GroundTruthFromJson(j, &back, &error));
  EXPECT_NE(error.find("views[0].corners_px has 11 corners"), std::string::npos) << error;
  EXPECT_FALSE(ReadGroundTruthFile("/nonexistent/truth.json", &back, &error));
  EXPECT_NE(error.find("cannot read"), std::string::npos);
}

// The bundled replay set is what tools/make_replay_data.sh says: its ground truth is the
// projection of its poses, and re-rendering a view from the recorded options and seed gives
// the committed pixels exactly.
TEST(ReplayData, MantaSeed15IsReproducible) {
  const std::filesystem::path dir =
      std::filesystem::path(CALIBD_SOURCE_DIR) / "replay_data" / "manta_seed15";
  GroundTruth truth;
  std::string error;
  ASSERT_TRUE(ReadGroundTruthFile((dir / "ground_truth.json").string(), &truth, &error)) << error;
  ASSERT_EQ(truth.views.size(), 15u);
  EXPECT_EQ(truth.image_size, MantaG201ImageSize());
  EXPECT_EQ(truth.camera.fx_px, MantaG201Camera().fx_px);
  EXPECT_EQ(truth.camera.p1, MantaG201Camera().p1);
  EXPECT_EQ(truth.board.cols, 11);
  EXPECT_EQ(truth.board.rows, 8);
  EXPECT_EQ(truth.render.noise_sigma, 2.0);
  for (const GroundTruthView& view : truth.views) {
    const auto corners = TrueCorners(truth.camera, truth.board, view.cam_from_board);
    ASSERT_EQ(corners.size(), view.corners_px.size());
    for (size_t i = 0; i < corners.size(); ++i) {
      EXPECT_LT((corners[i] - view.corners_px[i]).norm(), 1e-9) << view.image << " corner " << i;
    }
  }
  const GroundTruthView& view = truth.views[3];
  RenderOptions options = truth.render;
  options.seed = view.render_seed;
  const cv::Mat rendered =
      RenderBoardView(truth.camera, truth.image_size, truth.board, view.cam_from_board, options);
  const cv::Mat stored = cv::imread((dir / view.image).string(), cv::IMREAD_UNCHANGED);
  ASSERT_EQ(stored.type(), CV_8UC1) << view.image;
  EXPECT_EQ(cv::norm(rendered, stored, cv::NORM_INF), 0.0) << view.image;
}

// A fronto-parallel ChArUco view with a pinhole camera (1 mm = 2 px): every square's and every
// marker cell's centre has the colour the board's layout gives it (core/charuco_board.h).
TEST(BoardRenderer, CharucoSquaresAndMarkerCellsHaveTheBoardsColours) {
  CharucoBoardSpec board;
  board.squares_x = 6;
  board.squares_y = 5;
  board.square_mm = 30.0;
  board.marker_mm = 21.0;  // 7 cells of 3 mm = 6 px
  CameraIntrinsics camera = PinholeCamera();
  camera.fx_px = camera.fy_px = 1000.0;
  Pose pose;
  // Board origin (inner corner 0) at 500 mm: 2 px per mm; squares span [-30, 150] x [-30, 120].
  pose.tvec_mm = Eigen::Vector3d(-60.0, -45.0, 500.0);
  RenderOptions options;
  options.noise_sigma = 0.0;
  options.blur_sigma_px = 0.0;
  const ImageSize size{640, 480};
  const cv::Mat image = RenderCharucoView(camera, size, board, pose, options);
  auto at_board = [&](double x, double y) {
    const Eigen::Vector2d px = ProjectBoardPoint(camera, pose, Eigen::Vector3d(x, y, 0.0));
    return image.at<uchar>(static_cast<int>(std::lround(px.y())),
                           static_cast<int>(std::lround(px.x())));
  };
  int checked = 0;
  for (int j = 0; j < board.squares_y; ++j) {
    for (int i = 0; i < board.squares_x; ++i) {
      const double x0 = (i - 1) * 30.0, y0 = (j - 1) * 30.0;
      const int id = board.MarkerAt(i, j);
      if (id < 0) {
        EXPECT_EQ(at_board(x0 + 15.0, y0 + 15.0), options.black_level) << i << "," << j;
        ++checked;
        continue;
      }
      // The white rim, then every cell.
      EXPECT_EQ(at_board(x0 + 2.0, y0 + 15.0), options.white_level) << i << "," << j;
      const auto cells = board.MarkerCells(id);
      const auto corners = board.MarkerCornersInBoard(id);
      for (int r = 0; r < 7; ++r) {
        for (int c = 0; c < 7; ++c) {
          const double level = cells[r * 7 + c] ? options.black_level : options.white_level;
          EXPECT_EQ(at_board(corners[0].x() + 3.0 * c + 1.5, corners[0].y() + 3.0 * r + 1.5), level)
              << "marker " << id << " cell " << r << "," << c;
          ++checked;
        }
      }
    }
  }
  EXPECT_EQ(checked, 15 + 15 * 49);
}

// An occluder's pixels take its level over exactly the fraction of their area it covers: over
// a uniform background, the image's sum is the polygon's area.
TEST(BoardRenderer, OccluderCoverageIsExact) {
  CharucoBoardSpec board;
  Pose behind;  // the board behind the camera: background only
  behind.tvec_mm = Eigen::Vector3d(0, 0, -1000);
  RenderOptions options;
  options.noise_sigma = 0.0;
  options.blur_sigma_px = 0.0;
  options.background_texture = 0.0;
  options.background_level = 20.0;
  Occluder hand;
  hand.level = 220.0;
  // A triangle with vertices at fractional positions, clockwise; area by the shoelace formula.
  hand.polygon_px = {{100.3, 50.7}, {400.25, 120.1}, {180.6, 390.45}};
  double area = 0.0;
  for (size_t i = 0; i < 3; ++i) {
    const Eigen::Vector2d& a = hand.polygon_px[i];
    const Eigen::Vector2d& b = hand.polygon_px[(i + 1) % 3];
    area += a.x() * b.y() - b.x() * a.y();
  }
  area = std::abs(area) / 2.0;
  const cv::Mat image =
      RenderCharucoView(PinholeCamera(), ImageSize{640, 480}, board, behind, options, {hand});
  cv::Mat f;
  image.convertTo(f, CV_64F);
  const double covered = (cv::sum(f)[0] - 20.0 * 640 * 480) / (220.0 - 20.0);
  // 8-bit rounding: at most 0.5 / 200 per edge pixel.
  EXPECT_NEAR(covered, area, 2.0) << "area " << area;
  EXPECT_EQ(image.at<uchar>(200, 220), 220);
  EXPECT_EQ(image.at<uchar>(400, 600), 20);
}

TEST(BoardRenderer, OccludersAreValidated) {
  EXPECT_TRUE(ValidateOccluders({}).empty());
  const auto two = ValidateOccluders({Occluder{{{0, 0}, {1, 1}}, 10.0}});
  ASSERT_EQ(two.size(), 1u);
  EXPECT_EQ(two[0], "occluders[0].polygon_px has 2 vertices: must have >= 3");
  const auto concave =
      ValidateOccluders({Occluder{{{0, 0}, {10, 0}, {5, 2}, {10, 10}, {0, 10}}, 10.0}});
  ASSERT_EQ(concave.size(), 1u);
  EXPECT_EQ(concave[0], "occluders[0].polygon_px: must be convex");
  const auto level = ValidateOccluders({Occluder{{{0, 0}, {10, 0}, {0, 10}}, 300.0}});
  ASSERT_EQ(level.size(), 1u);
  EXPECT_EQ(level[0], "occluders[0].level = 300: must be in [0, 255]");
}

// A board partly out of the image renders; its corner truths are given for every id, in the
// image or not.
TEST(BoardRenderer, CharucoPartialViewHasTruthForEveryId) {
  const CharucoBoardSpec board;
  const CameraIntrinsics camera = MantaG201Camera();
  const Pose pose = PoseAimedAt(camera, Eigen::Vector3d(150, 105, 0), Eigen::Vector2d(0, 0), 600.0,
                                Eigen::Matrix3d::Identity());
  const auto truth = TrueCharucoCorners(camera, board, pose);
  ASSERT_EQ(static_cast<int>(truth.size()), board.NumCorners());
  int inside = 0;
  for (const Eigen::Vector2d& p : truth) inside += p.x() >= 0 && p.y() >= 0;
  EXPECT_GT(inside, 0);
  EXPECT_LT(inside, board.NumCorners());
  // PoseAimedAt puts the board point on the target pixel.
  const Eigen::Vector2d centre = ProjectBoardPoint(camera, pose, Eigen::Vector3d(150, 105, 0));
  EXPECT_LT(centre.norm(), 1e-6);
  const cv::Mat image =
      RenderCharucoView(camera, MantaG201ImageSize(), board, pose, RenderOptions());
  EXPECT_EQ(image.cols, 1624);
}

}  // namespace
}  // namespace calibd
