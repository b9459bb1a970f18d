// A frame: one image from the camera (or from a recording) with what is known about how it was
// taken. Frame sources (drivers/) produce frames; the capture scheduler and the daemon consume
// them without knowing which source they came from.
#pragma once

#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <opencv2/core.hpp>

#include "core/internal/enum_names.h"

namespace calibd {

// Pixel formats by their GenICam PFNC names. A camera delivers one of the first eight; kBgr8
// only appears after a Bayer frame was converted to colour (drivers/pixel_conversion.h).
enum class PixelFormat {
  kUnknown = 0,
  kMono8,     // CV_8UC1
  kMono12,    // CV_16UC1, values 0..4095 (unpacked, one pixel per 16-bit word)
  kMono16,    // CV_16UC1
  kBayerRG8,  // CV_8UC1 raw mosaic, top-left 2x2 block is R G / G B
  kBayerGB8,  // CV_8UC1 raw mosaic, G B / R G
  kBayerGR8,  // CV_8UC1 raw mosaic, G R / B G
  kBayerBG8,  // CV_8UC1 raw mosaic, B G / G R
  kBgr8,      // CV_8UC3, OpenCV's channel order
};

// The PFNC names, in the order above: the camera formats, then kBgr8.
inline constexpr internal::EnumName<PixelFormat> kPixelFormatNames[] = {
    {PixelFormat::kMono8, "Mono8"},       {PixelFormat::kMono12, "Mono12"},
    {PixelFormat::kMono16, "Mono16"},     {PixelFormat::kBayerRG8, "BayerRG8"},
    {PixelFormat::kBayerGB8, "BayerGB8"}, {PixelFormat::kBayerGR8, "BayerGR8"},
    {PixelFormat::kBayerBG8, "BayerBG8"}, {PixelFormat::kBgr8, "BGR8"}};

// The PFNC name ("Mono8", "BayerRG8", ...); "Unknown" for kUnknown.
inline const char* PixelFormatName(PixelFormat format) {
  return internal::NameOf(kPixelFormatNames, format, "Unknown");
}

// The formats a camera may be asked to deliver, by name, in the order above.
inline std::vector<std::string> CameraPixelFormatNames() {
  std::vector<std::string> names;
  for (const auto& [format, name] : kPixelFormatNames) {
    if (format != PixelFormat::kBgr8) names.push_back(name);
  }
  return names;
}

// Parses a PFNC name (exact, case-sensitive, as GenICam spells it). nullopt if unknown.
inline std::optional<PixelFormat> ParsePixelFormat(std::string_view name) {
  return internal::ParseName(kPixelFormatNames, name);
}

inline bool IsBayer(PixelFormat format) {
  return format == PixelFormat::kBayerRG8 || format == PixelFormat::kBayerGB8 ||
         format == PixelFormat::kBayerGR8 || format == PixelFormat::kBayerBG8;
}

// The OpenCV element type an image of `format` has (CV_8UC1, CV_16UC1 or CV_8UC3); -1 for
// kUnknown.
inline int PixelFormatCvType(PixelFormat format) {
  switch (format) {
    case PixelFormat::kMono12:
    case PixelFormat::kMono16:
      return CV_16UC1;
    case PixelFormat::kBgr8:
      return CV_8UC3;
    case PixelFormat::kUnknown:
      return -1;
    default:
      return CV_8UC1;
  }
}

struct Frame {
  // The pixels. Its depth is CV_8U or CV_16U; `pixel_format` says how to read it. A frame
  // from a live source may share its pixels with the source's buffer pool: the source does
  // not reuse that memory while any cv::Mat still refers to it, so holding a frame is safe,
  // but hold few (the pool is small) and clone() what must be kept for long.
  cv::Mat image;
  // What `image` holds (after any Bayer conversion the source was asked to do).
  PixelFormat pixel_format = PixelFormat::kUnknown;
  // What the camera delivered (equal to pixel_format unless the source converted Bayer).
  PixelFormat camera_pixel_format = PixelFormat::kUnknown;
  // The camera's frame counter (GigE Vision block id); for a replay, the recorded id, or the
  // index in the folder when there is no manifest. Restarts when the camera is power-cycled.
  uint64_t frame_id = 0;
  // The camera's own clock at exposure, ns; 0 when the source does not know it.
  uint64_t camera_timestamp_ns = 0;
  // Host std::chrono::steady_clock time when the frame was received (time_since_epoch, ns);
  // for a paced replay, when it was due.
  int64_t host_timestamp_ns = 0;
  // Exposure and gain in effect, as read back from the camera when it was configured; NaN when
  // not known. gain_db is in dB when the camera exposes Gain in dB, otherwise the camera's raw
  // gain units (see drivers/aravis_source.h, AravisSettings::gain_is_raw).
  double exposure_us = std::numeric_limits<double>::quiet_NaN();
  double gain_db = std::numeric_limits<double>::quiet_NaN();
};

}  // namespace calibd
