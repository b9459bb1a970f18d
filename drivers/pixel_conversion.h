// Turning what a camera delivers into what detection wants, touching each pixel once.
//
// Bayer naming: GenICam (PFNC) names a mosaic by its top-left 2x2 block read row by row
// (BayerRG8 = R G / G B). OpenCV names it by the block starting at the second row and second
// column, so PFNC BayerRG8 is OpenCV's COLOR_BayerBG2*, GB -> GR, GR -> GB, BG -> RG.
// BayerToOpenCvCode() does this mapping; tests/drivers/pixel_conversion_test.cpp checks it
// against a mosaic made from a known colour pattern.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "core/frame.h"
#include "core/internal/enum_names.h"

namespace calibd {

// What a source does with Bayer frames.
enum class BayerOutput {
  kRaw,   // hand on the raw mosaic (pixel_format stays BayerXX8), e.g. for recording
  kGray,  // demosaic straight to 8-bit grey (pixel_format kMono8), what detection uses
  kBgr,   // demosaic to 8-bit BGR (pixel_format kBgr8)
};
inline constexpr internal::EnumName<BayerOutput> kBayerOutputNames[] = {
    {BayerOutput::kRaw, "raw"}, {BayerOutput::kGray, "gray"}, {BayerOutput::kBgr, "bgr"}};
CALIBD_ENUM_JSON(BayerOutput, kBayerOutputNames)
const char* BayerOutputName(BayerOutput output);
// "raw", "gray", "bgr"; false if unknown.
bool ParseBayerOutput(const std::string& name, BayerOutput* output);

// The cv::cvtColor code that demosaics a PFNC Bayer mosaic `bayer` to grey (to_gray) or BGR.
// -1 if `bayer` is not a Bayer format.
int BayerToOpenCvCode(PixelFormat bayer, bool to_gray);

// Converts `camera_image` (a header over the camera's buffer, in `camera_format`) into *out,
// writing each output pixel once: a copy for mono and raw Bayer, a demosaic otherwise. *out's
// memory is reused (written in place) when it already has the right size and type, which is
// how the live sources avoid allocating per frame; the caller makes sure nobody else is reading
// it. Returns the pixel format of *out. When CheckFrameImage refuses `camera_image`, *out is
// left empty (never an exception).
PixelFormat ConvertCameraImage(const cv::Mat& camera_image, PixelFormat camera_format,
                               BayerOutput bayer_output, cv::Mat* out);

// The format ConvertCameraImage produces for `camera_format`.
PixelFormat ConvertedPixelFormat(PixelFormat camera_format, BayerOutput bayer_output);

// The most pixels a frame may have: 2^27 (e.g. 16384 x 8192), far beyond the GigE Vision
// sensors calibd is for, and a bound on what one frame may cost in memory and detection time.
inline constexpr int64_t kMaxFramePixels = int64_t{1} << 27;

// Why `image` cannot be the picture of a frame in `format`, or "" when it can: it must be a
// 2-D, non-empty image of at most kMaxFramePixels pixels, of the OpenCV type `format` implies
// (PixelFormatCvType; kUnknown: 8- or 16-bit single-channel grey). Names the size, the type
// and the format, e.g. "image is 40x30 CV_8UC1, but BGR8 frames are CV_8UC3". Frames come
// from cameras and files: the daemon checks each before anything that would throw or abort on
// a mismatch (cv::cvtColor, the capture scheduler).
std::string CheckFrameImage(const cv::Mat& image, PixelFormat format);

// Converts any frame image to 8-bit grey for detection: mono 8-bit as is (no copy), 16-bit
// scaled to 8 bits (Mono12 by 1/16, Mono16 by 1/256), Bayer demosaiced, BGR converted. An
// empty image when CheckFrameImage refuses the image (never throws).
cv::Mat ToGray8(const cv::Mat& image, PixelFormat format);

}  // namespace calibd
