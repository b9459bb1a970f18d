// Reading a folder of board images, as the offline commands (`calibd calibrate`,
// `calibd verify`) do: which files count as images, how one is read, and how a detection that
// found nothing is worded in their per-image lines.
#pragma once

#include <filesystem>
#include <string>

#include <opencv2/core.hpp>

#include "core/board_detector.h"

namespace calibd {

// PNG, JPEG, PGM or TIFF, by extension (any case).
bool IsImageFile(const std::filesystem::path& path);

// An 8- or 16-bit single-channel image (colour is converted to grey), or empty when the file
// cannot be read as one.
cv::Mat ReadGray(const std::string& path);

// Why a detection found no board, in a few words ("no board found", "board touches the image
// border", ...).
std::string DetectionReason(const BoardDetection& detection);

}  // namespace calibd
