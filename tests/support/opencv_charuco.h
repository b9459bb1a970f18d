// OpenCV's own dictionary and board for a calibd ChArUco definition, for the tests that run
// OpenCV's ChArUco pipeline (detectMarkers, interpolateCornersCharuco) beside calibd's.
#pragma once

#include <opencv2/aruco/charuco.hpp>

#include "core/charuco_board.h"

namespace calibd::testing {

struct OpenCvCharucoBoard {
  cv::Ptr<cv::aruco::Dictionary> dictionary;
  cv::Ptr<cv::aruco::CharucoBoard> board;
};

// `spec` must name a known dictionary (CharucoBoardSpec::Validate()).
inline OpenCvCharucoBoard MakeOpenCvCharucoBoard(const CharucoBoardSpec& spec) {
  const ArucoDictionaryInfo* info = FindArucoDictionary(spec.dictionary);
  OpenCvCharucoBoard out;
  out.dictionary = cv::aruco::getPredefinedDictionary(
      static_cast<cv::aruco::PREDEFINED_DICTIONARY_NAME>(info->opencv_id));
  out.board = cv::aruco::CharucoBoard::create(spec.squares_x, spec.squares_y,
                                              static_cast<float>(spec.square_mm),
                                              static_cast<float>(spec.marker_mm), out.dictionary);
  return out;
}

}  // namespace calibd::testing
