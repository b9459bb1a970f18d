// Bayer conversion checked against mosaics made from a known colour, for all four PFNC
// layouts: a wrong mapping to OpenCV's shifted names swaps or mixes the channels.
#include "drivers/pixel_conversion.h"

#include <gtest/gtest.h>

#include <opencv2/imgproc.hpp>

namespace calibd {
namespace {

// Mosaics a BGR image the PFNC way: `layout` names the top-left 2x2 block row by row.
cv::Mat Mosaic(const cv::Mat& bgr, const std::string& layout) {
  cv::Mat raw(bgr.size(), CV_8UC1);
  for (int y = 0; y < bgr.rows; ++y) {
    for (int x = 0; x < bgr.cols; ++x) {
      const char c = layout[(y % 2) * 2 + (x % 2)];
      const cv::Vec3b p = bgr.at<cv::Vec3b>(y, x);
      raw.at<uint8_t>(y, x) = c == 'B' ? p[0] : c == 'G' ? p[1] : p[2];
    }
  }
  return raw;
}

struct Layout {
  PixelFormat format;
  const char* pattern;
};

class BayerTest : public ::testing::TestWithParam<Layout> {};

TEST_P(BayerTest, DemosaicRecoversAKnownColour) {
  const cv::Vec3b colour(30, 120, 220);  // B, G, R: all different, so any swap shows
  const cv::Mat bgr(40, 48, CV_8UC3, cv::Scalar(colour[0], colour[1], colour[2]));
  const cv::Mat raw = Mosaic(bgr, GetParam().pattern);

  cv::Mat out;
  ASSERT_EQ(ConvertCameraImage(raw, GetParam().format, BayerOutput::kBgr, &out),
            PixelFormat::kBgr8);
  ASSERT_EQ(out.type(), CV_8UC3);
  for (int y = 4; y < 36; ++y) {
    for (int x = 4; x < 44; ++x) {
      const cv::Vec3b p = out.at<cv::Vec3b>(y, x);
      ASSERT_NEAR(p[0], colour[0], 1) << "B at " << x << "," << y;
      ASSERT_NEAR(p[1], colour[1], 1) << "G at " << x << "," << y;
      ASSERT_NEAR(p[2], colour[2], 1) << "R at " << x << "," << y;
    }
  }

  cv::Mat gray;
  ASSERT_EQ(ConvertCameraImage(raw, GetParam().format, BayerOutput::kGray, &gray),
            PixelFormat::kMono8);
  const double expected = 0.299 * colour[2] + 0.587 * colour[1] + 0.114 * colour[0];
  EXPECT_NEAR(gray.at<uint8_t>(20, 20), expected, 1.0);
  EXPECT_NEAR(ToGray8(raw, GetParam().format).at<uint8_t>(20, 21), expected, 1.0);

  cv::Mat kept;
  ASSERT_EQ(ConvertCameraImage(raw, GetParam().format, BayerOutput::kRaw, &kept),
            GetParam().format);
  EXPECT_EQ(cv::norm(kept, raw, cv::NORM_INF), 0.0);
}

INSTANTIATE_TEST_SUITE_P(Pfnc, BayerTest,
                         ::testing::Values(Layout{PixelFormat::kBayerRG8, "RGGB"},
                                           Layout{PixelFormat::kBayerGB8, "GBRG"},
                                           Layout{PixelFormat::kBayerGR8, "GRBG"},
                                           Layout{PixelFormat::kBayerBG8, "BGGR"}),
                         [](const auto& info) { return PixelFormatName(info.param.format); });

TEST(BayerCodeTest, MapsPfncNamesToOpenCvsShiftedNames) {
  EXPECT_EQ(BayerToOpenCvCode(PixelFormat::kBayerRG8, false), cv::COLOR_BayerBG2BGR);
  EXPECT_EQ(BayerToOpenCvCode(PixelFormat::kBayerBG8, true), cv::COLOR_BayerRG2GRAY);
  EXPECT_EQ(BayerToOpenCvCode(PixelFormat::kMono8, true), -1);
}

TEST(ConvertCameraImageTest, ReusesTheOutputBufferWhenItFits) {
  cv::Mat raw(10, 12, CV_8UC1, cv::Scalar(7));
  cv::Mat out(10, 12, CV_8UC1);
  const uint8_t* before = out.data;
  ConvertCameraImage(raw, PixelFormat::kMono8, BayerOutput::kGray, &out);
  EXPECT_EQ(out.data, before);
  EXPECT_EQ(out.at<uint8_t>(3, 4), 7);
}

TEST(ToGray8Test, ScalesDeepFormatsAndKeepsMono8WithoutACopy) {
  cv::Mat mono8(4, 4, CV_8UC1, cv::Scalar(9));
  EXPECT_EQ(ToGray8(mono8, PixelFormat::kMono8).data, mono8.data);
  cv::Mat mono12(4, 4, CV_16UC1, cv::Scalar(4095));
  EXPECT_EQ(ToGray8(mono12, PixelFormat::kMono12).at<uint8_t>(1, 1), 255);
  cv::Mat mono16(4, 4, CV_16UC1, cv::Scalar(32768));
  EXPECT_EQ(ToGray8(mono16, PixelFormat::kMono16).at<uint8_t>(1, 1), 128);
}

// Frames come from cameras and files: an image whose type contradicts its pixel format is
// refused with a reason, and converting it gives an empty image instead of OpenCV's exception.
TEST(CheckFrameImageTest, RefusesWhatContradictsTheFormatAndToGray8NeverThrows) {
  const int types[] = {CV_8UC1, CV_16UC1, CV_8UC3, CV_8UC4, CV_32FC1, CV_16UC3};
  const PixelFormat formats[] = {
      PixelFormat::kUnknown,  PixelFormat::kMono8,    PixelFormat::kMono12,
      PixelFormat::kMono16,   PixelFormat::kBayerRG8, PixelFormat::kBayerGB8,
      PixelFormat::kBayerGR8, PixelFormat::kBayerBG8, PixelFormat::kBgr8};
  for (const int type : types) {
    for (const PixelFormat format : formats) {
      for (const cv::Size size : {cv::Size(0, 0), cv::Size(1, 1), cv::Size(3, 1), cv::Size(7, 5)}) {
        const cv::Mat image(size, type, cv::Scalar::all(100));
        const std::string why = CheckFrameImage(image, format);
        const bool matches = format == PixelFormat::kUnknown ? (type == CV_8UC1 || type == CV_16UC1)
                                                             : type == PixelFormatCvType(format);
        EXPECT_EQ(why.empty(), matches && !image.empty())
            << PixelFormatName(format) << " " << cv::typeToString(type) << ": " << why;
        cv::Mat gray;
        ASSERT_NO_THROW(gray = ToGray8(image, format))
            << PixelFormatName(format) << " " << cv::typeToString(type);
        if (!why.empty()) EXPECT_TRUE(gray.empty());
        for (const BayerOutput output :
             {BayerOutput::kRaw, BayerOutput::kGray, BayerOutput::kBgr}) {
          cv::Mat converted(2, 2, CV_8UC1);
          ASSERT_NO_THROW(ConvertCameraImage(image, format, output, &converted))
              << PixelFormatName(format) << " " << cv::typeToString(type);
          if (!why.empty()) EXPECT_TRUE(converted.empty());
        }
      }
    }
  }
  EXPECT_EQ(CheckFrameImage(cv::Mat(30, 40, CV_8UC1), PixelFormat::kBgr8),
            "image is 40x30 CV_8UC1, but BGR8 frames are CV_8UC3");
  EXPECT_EQ(CheckFrameImage(cv::Mat(), PixelFormat::kMono8), "image is 0x0 CV_8UC1: empty");
  const int sizes[] = {2, 3, 4};
  EXPECT_EQ(CheckFrameImage(cv::Mat(3, sizes, CV_8UC1), PixelFormat::kMono8),
            "image has 3 dimensions, not 2");
}

TEST(CheckFrameImageTest, RefusesFramesOverThePixelLimitWithoutTouchingThem) {
  // A header over one byte, claiming more pixels than allowed: only its size is read.
  uint8_t pixel = 0;
  const cv::Mat huge(1 << 14, (1 << 13) + 1, CV_8UC1, &pixel, 0);
  EXPECT_NE(CheckFrameImage(huge, PixelFormat::kMono8).find("more than 134217728 pixels"),
            std::string::npos);
  EXPECT_TRUE(ToGray8(huge, PixelFormat::kMono8).empty());
}

TEST(PixelFormatTest, NamesRoundTrip) {
  for (const auto& name : CameraPixelFormatNames()) {
    const auto format = ParsePixelFormat(name);
    ASSERT_TRUE(format.has_value()) << name;
    EXPECT_EQ(PixelFormatName(*format), name);
  }
  EXPECT_FALSE(ParsePixelFormat("mono8").has_value());
  EXPECT_EQ(PixelFormatCvType(PixelFormat::kMono12), CV_16UC1);
}

}  // namespace
}  // namespace calibd
