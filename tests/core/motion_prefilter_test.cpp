#include "core/motion_prefilter.h"

#include <cmath>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

// The exact mean of each r x r block, the last cols % r columns and rows % r rows left out.
cv::Mat BlockMeans(const cv::Mat& image, int r) {
  cv::Mat out(image.rows / r, image.cols / r, CV_64F);
  for (int y = 0; y < out.rows; ++y) {
    for (int x = 0; x < out.cols; ++x) {
      out.at<double>(y, x) = cv::mean(image(cv::Rect(x * r, y * r, r, r)))[0];
    }
  }
  return out;
}

cv::Mat Noise(int rows, int cols, int seed) {
  cv::Mat image(rows, cols, CV_8UC1);
  cv::theRNG().state = seed;
  cv::randu(image, 0, 256);
  return image;
}

TEST(MotionPrefilter, ReducesToTheMeansOfWholeBlocks) {
  // 1234 rows are not a multiple of 8 (nor of 6): the two last rows are left out, and every
  // reduced pixel is a block mean (halving three times rounds three times: within 1.5 grey
  // levels; one resize by a factor that is not a power of two: within 0.5).
  const cv::Mat image = Noise(1234, 1624, 7);
  for (int r : {2, 6, 8}) {
    SCOPED_TRACE("reduction " + std::to_string(r));
    MotionPrefilterOptions options;
    options.reduction = r;
    MotionPrefilter prefilter(options);
    EXPECT_FALSE(prefilter.Changed(image)) << "the first frame is never changed";
    const cv::Mat& reduced = prefilter.LastReduced();
    ASSERT_EQ(reduced.cols, 1624 / r);
    ASSERT_EQ(reduced.rows, 1234 / r);
    ASSERT_EQ(reduced.type(), CV_8UC1);
    const cv::Mat truth = BlockMeans(image, r);
    cv::Mat reduced64;
    reduced.convertTo(reduced64, CV_64F);
    double worst = 0.0;
    cv::minMaxLoc(cv::abs(reduced64 - truth), nullptr, &worst);
    EXPECT_LE(worst, (r & (r - 1)) == 0 ? 1.5 : 0.5 + 1e-9);
  }
}

TEST(MotionPrefilter, ImagesSmallerThanABlockStillCompare) {
  MotionPrefilter prefilter;  // reduction 8
  const cv::Mat tiny = Noise(5, 7, 1);
  EXPECT_FALSE(prefilter.Changed(tiny));
  EXPECT_EQ(prefilter.LastReduced().size(), cv::Size(1, 1));
  EXPECT_FALSE(prefilter.Changed(tiny));
  EXPECT_TRUE(prefilter.Changed(cv::Mat(5, 7, CV_8UC1, cv::Scalar(255))));
}

TEST(MotionPrefilter, AHeldBoardIsStillAndAMovedOneIsChanged) {
  const BoardSpec board;
  const CameraIntrinsics camera = MantaG201Camera();
  const ImageSize size = MantaG201ImageSize();
  Pose pose;
  pose.rvec = Eigen::Vector3d(0.3, -0.2, 0.05);
  pose.tvec_mm = Eigen::Vector3d(-150.0, -100.0, 900.0);
  RenderOptions options;
  options.noise_sigma = 0.0;
  // The same scene with fresh sensor noise (sigma 2 grey levels) in every frame.
  auto noisy = [](const cv::Mat& clean, int seed) {
    cv::Mat noise(clean.size(), CV_16SC1), out;
    cv::theRNG().state = seed;
    cv::randn(noise, 0.0, 2.0);
    cv::Mat sum;
    cv::add(clean, noise, sum, cv::noArray(), CV_16S);
    sum.convertTo(out, CV_8U);
    return out;
  };
  const cv::Mat clean = RenderBoardView(camera, size, board, pose, options);
  const cv::Mat first = noisy(clean, 3);
  const cv::Mat held = noisy(clean, 4);
  Pose moved = pose;
  moved.tvec_mm.x() += 6.0;  // about 12 px
  const cv::Mat away = noisy(RenderBoardView(camera, size, board, moved, options), 5);

  MotionPrefilter prefilter;
  double fraction = -1.0;
  EXPECT_FALSE(prefilter.Changed(first, &fraction));
  EXPECT_EQ(fraction, 0.0);
  EXPECT_FALSE(prefilter.Changed(held, &fraction));
  EXPECT_LT(fraction, MotionPrefilterOptions().changed_fraction);
  const cv::Mat reference = prefilter.LastReduced().clone();
  EXPECT_TRUE(prefilter.Changed(away, &fraction));
  EXPECT_GT(fraction, MotionPrefilterOptions().changed_fraction);
  EXPECT_TRUE(prefilter.LastDiffersFrom(reference));
  // 16-bit frames are scaled by their maximum: the same decisions.
  MotionPrefilter sixteen;
  cv::Mat a16, b16;
  held.convertTo(a16, CV_16U, 16.0);
  away.convertTo(b16, CV_16U, 16.0);
  EXPECT_FALSE(sixteen.Changed(a16));
  EXPECT_TRUE(sixteen.Changed(b16));
}

}  // namespace
}  // namespace calibd
