// Reading a folder of board images, as the offline commands (`calibd calibrate`,
// `calibd verify`) do: which files count as images, how one is read, and how a detection that
// found nothing is worded in their per-image lines.
#pragma once

#include <filesystem>
#include <string>

#include <opencv2/core.hpp>

#include "core/board_detector.h"
#include "core/calibration_data.h"
#include "core/charuco_detector.h"

namespace calibd {

// PNG, JPEG, PGM or TIFF, by extension (any case).
bool IsImageFile(const std::filesystem::path& path);

// An 8- or 16-bit single-channel image (colour is converted to grey), or empty when the file
// cannot be read as one.
cv::Mat ReadGray(const std::string& path);

// Why a detection found no board, in a few words ("no board found", "board touches the image
// border", ...).
std::string DetectionReason(const BoardDetection& detection);

// The same for a ChArUco detection: the failure's name and its reason
// ("too_few_markers: 2 markers of DICT_5X5_1000 found, min_markers = 3").
std::string CharucoDetectionReason(const CharucoDetection& detection);

// A ChArUco detection as a calibration view of `board` (the ChArUco board's corners,
// CharucoBoardSpec::ChessboardEquivalent()): its corners with their ids. False with *reason
// (the per-image line's words) when the board was not found, or its corners give no pose
// (CalibrationView::DegenerateReason: one row of the board at the image's edge).
bool CharucoView(const BoardSpec& board, std::string name, const CharucoDetection& detection,
                 CalibrationView* view, std::string* reason);

}  // namespace calibd
