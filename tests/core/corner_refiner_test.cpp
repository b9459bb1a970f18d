#include "core/corner_refiner.h"

#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

// An image of the refiner's own model: corner (u, v), edge angles phi1, phi2, blur sigma,
// levels a +- b, plus Gaussian noise.
cv::Mat ModelImage(double u, double v, double phi1, double phi2, double sigma, double a, double b,
                   double noise, unsigned seed) {
  cv::Mat image(41, 41, CV_32F);
  std::mt19937 rng(seed);
  std::normal_distribution<double> gauss(0.0, noise);
  for (int y = 0; y < image.rows; ++y) {
    for (int x = 0; x < image.cols; ++x) {
      const double d1 = -(x - u) * std::sin(phi1) + (y - v) * std::cos(phi1);
      const double d2 = -(x - u) * std::sin(phi2) + (y - v) * std::cos(phi2);
      const double k = 1.0 / (std::numbers::sqrt2 * sigma);
      image.at<float>(y, x) =
          static_cast<float>(a + b * std::erf(d1 * k) * std::erf(d2 * k) + gauss(rng));
    }
  }
  return image;
}

TEST(CornerRefiner, RecoversTheModelsOwnCornerFromAFarStart) {
  const double phi1 = 0.3, phi2 = 0.3 + 1.2;  // 69 degrees apart
  const cv::Mat image = ModelImage(20.37, 19.71, phi1, phi2, 1.1, 120.0, -80.0, 1.0, 3);
  CornerRefinerOptions options;
  const CornerFit fit =
      RefineCorner(image, Eigen::Vector2d(20.9, 19.2), phi1 + 0.15, phi2 - 0.15, options);
  ASSERT_EQ(fit.status, CornerFitStatus::kConverged);
  EXPECT_NEAR(fit.corner_px.x(), 20.37, 0.02);
  EXPECT_NEAR(fit.corner_px.y(), 19.71, 0.02);
  EXPECT_NEAR(fit.sigma_px, 1.1, 0.05);
  EXPECT_NEAR(fit.contrast, 160.0, 3.0);
}

// Images and grids come from outside: what the fit cannot use is an error value, never an abort.
TEST(CornerRefiner, UnusableInputIsAnErrorValue) {
  const CornerRefinerOptions options;
  for (const int type : {CV_16UC1, CV_8UC3, CV_64FC1}) {
    const cv::Mat image(41, 41, type, cv::Scalar::all(100));
    const CornerFit fit = RefineCorner(image, Eigen::Vector2d(20, 20), 0.0, 1.57, options);
    EXPECT_EQ(fit.status, CornerFitStatus::kInvalidInput) << type;
    EXPECT_EQ(fit.corner_px, Eigen::Vector2d(20, 20));
  }
  const cv::Mat flat(41, 41, CV_8UC1, cv::Scalar(100));
  const std::vector<Eigen::Vector2d> five(5, Eigen::Vector2d(20, 20));
  for (const auto& [cols, rows] : {std::pair{2, 2}, std::pair{5, 1}, std::pair{1, 5}}) {
    const std::vector<CornerFit> fits = RefineBoardCorners(flat, five, cols, rows, options);
    ASSERT_EQ(fits.size(), five.size());
    for (const CornerFit& fit : fits) EXPECT_EQ(fit.status, CornerFitStatus::kInvalidInput);
  }
  CornerRefinerOptions bad;
  bad.half_window_px = 0;
  const std::vector<Eigen::Vector2d> four(4, Eigen::Vector2d(20, 20));
  for (const CornerFit& fit : RefineBoardCorners(flat, four, 2, 2, bad)) {
    EXPECT_EQ(fit.status, CornerFitStatus::kInvalidInput);
  }
  EXPECT_EQ(nlohmann::json(CornerFitStatus::kInvalidInput), "invalid_input");
}

TEST(CornerRefiner, RejectsWhatIsNotACorner) {
  CornerRefinerOptions options;
  // A flat patch: no contrast.
  const cv::Mat flat(41, 41, CV_8UC1, cv::Scalar(100));
  CornerFit fit = RefineCorner(flat, Eigen::Vector2d(20, 20), 0.0, 1.57, options);
  EXPECT_FALSE(fit.ok());
  EXPECT_EQ(fit.corner_px, Eigen::Vector2d(20, 20));  // failed fits keep their start
  // A window reaching outside the image.
  fit = RefineCorner(flat, Eigen::Vector2d(3, 20), 0.0, 1.57, options);
  EXPECT_EQ(fit.status, CornerFitStatus::kOutsideImage);
  fit = RefineCorner(flat, Eigen::Vector2d(NAN, 20), 0.0, 1.57, options);
  EXPECT_EQ(fit.status, CornerFitStatus::kOutsideImage);
  // A start 4 px from the true corner is beyond max_shift_px = 2 (if the fit finds it at all).
  const cv::Mat corner = ModelImage(20.0, 20.0, 0.0, 1.57, 0.9, 120, 80, 1.0, 4);
  fit = RefineCorner(corner, Eigen::Vector2d(24.0, 20.0), 0.0, 1.57, options);
  EXPECT_FALSE(fit.ok());
  EXPECT_EQ(fit.corner_px, Eigen::Vector2d(24.0, 20.0));
  // Pure noise.
  cv::Mat noise(41, 41, CV_8UC1);
  cv::randn(noise, 100, 20);
  fit = RefineCorner(noise, Eigen::Vector2d(20, 20), 0.0, 1.57, options);
  EXPECT_FALSE(fit.ok());
}

TEST(CornerRefiner, ValidatesOptions) {
  CornerRefinerOptions options;
  EXPECT_TRUE(options.Validate().empty());
  options.half_window_px = 1;
  options.max_relative_residual = 0.0;
  options.min_sigma_px = 7.0;
  const auto errors = options.Validate();
  ASSERT_EQ(errors.size(), 3u);
  EXPECT_EQ(errors[0], "refiner.half_window_px = 1: must be in [2, 20]");
  EXPECT_EQ(errors[1], "refiner.max_relative_residual = 0: must be in (0, 1]");
  EXPECT_EQ(errors[2],
            "refiner.min_sigma_px = 7, max_sigma_px = 6: must be 0 < min_sigma_px < max_sigma_px");
}

// The acceptance test of issue 2: on rendered Manta G-201 views (noise sigma 2, optical blur
// 0.8 px) the refiner's RMS corner error against ground truth is below cv::cornerSubPix's
// with an 11 x 11 window on the same images, and below an absolute bound.
TEST(CornerRefiner, BeatsCornerSubPixOnRenderedMantaViews) {
  const CameraIntrinsics camera = MantaG201Camera();
  const ImageSize size = MantaG201ImageSize();
  const BoardSpec board;
  ViewGeneratorOptions views;
  views.num_views = 4;
  views.seed = 2024;
  std::string error;
  const std::vector<Pose> poses = GenerateViews(camera, size, board, views, 1.0, &error);
  ASSERT_EQ(poses.size(), 4u) << error;
  double se_subpix = 0.0, se_model = 0.0;
  int n = 0, num_fitted = 0;
  for (size_t k = 0; k < poses.size(); ++k) {
    RenderOptions render;
    render.seed = ViewRenderSeed(views.seed, static_cast<int>(k));
    const cv::Mat image = RenderBoardView(camera, size, board, poses[k], render);
    const std::vector<Eigen::Vector2d> truth = TrueCorners(camera, board, poses[k]);
    // Start as a coarse detector would leave it: up to ~0.7 px off.
    std::mt19937 rng(static_cast<unsigned>(k));
    std::uniform_real_distribution<double> offset(-0.5, 0.5);
    std::vector<cv::Point2f> subpix;
    for (const Eigen::Vector2d& t : truth) {
      subpix.emplace_back(static_cast<float>(t.x() + offset(rng)),
                          static_cast<float>(t.y() + offset(rng)));
    }
    cv::cornerSubPix(image, subpix, cv::Size(5, 5), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 30, 0.001));
    std::vector<Eigen::Vector2d> start;
    for (const cv::Point2f& p : subpix) start.emplace_back(p.x, p.y);
    const std::vector<CornerFit> fits =
        RefineBoardCorners(image, start, board.cols, board.rows, CornerRefinerOptions());
    for (size_t i = 0; i < truth.size(); ++i) {
      se_subpix += (start[i] - truth[i]).squaredNorm();
      se_model += (fits[i].corner_px - truth[i]).squaredNorm();
      num_fitted += fits[i].ok();
      ++n;
    }
  }
  const double rms_subpix = std::sqrt(se_subpix / n);
  const double rms_model = std::sqrt(se_model / n);
  std::printf(
      "RMS corner error over %d corners: cv::cornerSubPix 11x11 %.4f px, "
      "X-junction fit %.4f px (%d fitted)\n",
      n, rms_subpix, rms_model, num_fitted);
  EXPECT_EQ(num_fitted, n);
  EXPECT_LT(rms_model, rms_subpix);
  EXPECT_LT(rms_model, 0.6 * rms_subpix);
  EXPECT_LT(rms_model, 0.02);
}

}  // namespace
}  // namespace calibd
