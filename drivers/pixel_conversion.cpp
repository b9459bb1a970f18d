#include "drivers/pixel_conversion.h"

#include <opencv2/imgproc.hpp>

namespace calibd {

const char* BayerOutputName(BayerOutput output) {
  return internal::NameOf(kBayerOutputNames, output);
}

bool ParseBayerOutput(const std::string& name, BayerOutput* output) {
  const auto parsed = internal::ParseName(kBayerOutputNames, name);
  if (parsed) *output = *parsed;
  return parsed.has_value();
}

int BayerToOpenCvCode(PixelFormat bayer, bool to_gray) {
  // OpenCV names the 2x2 block at (row 1, col 1); PFNC the one at (0, 0). Shifting the block
  // by one row and one column swaps both diagonals: RG <-> BG, GB <-> GR.
  switch (bayer) {
    case PixelFormat::kBayerRG8:
      return to_gray ? cv::COLOR_BayerBG2GRAY : cv::COLOR_BayerBG2BGR;
    case PixelFormat::kBayerGB8:
      return to_gray ? cv::COLOR_BayerGR2GRAY : cv::COLOR_BayerGR2BGR;
    case PixelFormat::kBayerGR8:
      return to_gray ? cv::COLOR_BayerGB2GRAY : cv::COLOR_BayerGB2BGR;
    case PixelFormat::kBayerBG8:
      return to_gray ? cv::COLOR_BayerRG2GRAY : cv::COLOR_BayerRG2BGR;
    default:
      return -1;
  }
}

PixelFormat ConvertedPixelFormat(PixelFormat camera_format, BayerOutput bayer_output) {
  if (!IsBayer(camera_format) || bayer_output == BayerOutput::kRaw) return camera_format;
  return bayer_output == BayerOutput::kGray ? PixelFormat::kMono8 : PixelFormat::kBgr8;
}

PixelFormat ConvertCameraImage(const cv::Mat& camera_image, PixelFormat camera_format,
                               BayerOutput bayer_output, cv::Mat* out) {
  const PixelFormat out_format = ConvertedPixelFormat(camera_format, bayer_output);
  if (!CheckFrameImage(camera_image, camera_format).empty()) {
    out->release();  // the consumer's CheckFrameImage says why
    return out_format;
  }
  // create() keeps the existing allocation when size and type already match.
  out->create(camera_image.size(), PixelFormatCvType(out_format));
  if (out_format == camera_format) {
    camera_image.copyTo(*out);
  } else {
    cv::cvtColor(camera_image, *out,
                 BayerToOpenCvCode(camera_format, bayer_output == BayerOutput::kGray));
  }
  return out_format;
}

std::string CheckFrameImage(const cv::Mat& image, PixelFormat format) {
  const std::string what = "image is " + std::to_string(image.cols) + "x" +
                           std::to_string(image.rows) + " " + cv::typeToString(image.type());
  if (image.empty()) return what + ": empty";
  if (image.dims != 2) return "image has " + std::to_string(image.dims) + " dimensions, not 2";
  if (static_cast<int64_t>(image.total()) > kMaxFramePixels) {
    return what + ": more than " + std::to_string(kMaxFramePixels) + " pixels";
  }
  const int expected = PixelFormatCvType(format);
  if (expected < 0) {
    if (image.type() == CV_8UC1 || image.type() == CV_16UC1) return "";
    return what + ", pixel format Unknown: only 8- or 16-bit grey is taken without a format";
  }
  if (image.type() != expected) {
    return what + ", but " + PixelFormatName(format) + " frames are " + cv::typeToString(expected);
  }
  return "";
}

cv::Mat ToGray8(const cv::Mat& image, PixelFormat format) {
  cv::Mat gray;
  if (!CheckFrameImage(image, format).empty()) return gray;
  switch (format) {
    case PixelFormat::kMono8:
      return image;
    case PixelFormat::kMono12:
      image.convertTo(gray, CV_8U, 1.0 / 16.0);
      return gray;
    case PixelFormat::kMono16:
      image.convertTo(gray, CV_8U, 1.0 / 256.0);
      return gray;
    case PixelFormat::kBgr8:
      cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
      return gray;
    default:
      if (IsBayer(format)) {
        cv::cvtColor(image, gray, BayerToOpenCvCode(format, /*to_gray=*/true));
        return gray;
      }
      if (image.depth() == CV_8U && image.channels() == 1) return image;
      return gray;
  }
}

}  // namespace calibd
