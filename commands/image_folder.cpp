#include "commands/image_folder.h"

#include <algorithm>
#include <cctype>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace calibd {

bool IsImageFile(const std::filesystem::path& path) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return std::tolower(c); });
  return ext == ".png" || ext == ".jpg" || ext == ".jpeg" || ext == ".pgm" || ext == ".tif" ||
         ext == ".tiff";
}

cv::Mat ReadGray(const std::string& path) {
  cv::Mat raw = cv::imread(path, cv::IMREAD_ANYDEPTH | cv::IMREAD_ANYCOLOR);
  if (raw.empty()) return raw;
  if (raw.channels() == 3) cv::cvtColor(raw, raw, cv::COLOR_BGR2GRAY);
  if (raw.channels() == 4) cv::cvtColor(raw, raw, cv::COLOR_BGRA2GRAY);
  if (raw.depth() != CV_8U && raw.depth() != CV_16U) return cv::Mat();
  return raw;
}

std::string DetectionReason(const BoardDetection& d) {
  switch (d.failure) {
    case DetectionFailure::kTouchesBorder:
      return "board touches the image border";
    case DetectionFailure::kNoBoard:
      return "no board found";
    case DetectionFailure::kRefinementFailed:
      return "corner refinement failed" + (d.message.empty() ? "" : ": " + d.message);
    default:
      return "board detection failed" + (d.message.empty() ? "" : ": " + d.message);
  }
}

std::string CharucoDetectionReason(const CharucoDetection& detection) {
  return std::string(internal::NameOf(kCharucoFailureNames, detection.failure)) +
         (detection.reason.empty() ? "" : ": " + detection.reason);
}

bool CharucoView(const BoardSpec& board, std::string name, const CharucoDetection& detection,
                 CalibrationView* view, std::string* reason) {
  if (!detection.found) {
    *reason = CharucoDetectionReason(detection);
    return false;
  }
  std::vector<int> ids;
  std::vector<Eigen::Vector2d> corners;
  for (const CharucoCorner& c : detection.corners) {
    ids.push_back(c.id);
    corners.push_back(c.px);
  }
  *view = CalibrationData::PartialView(board, std::move(name), std::move(ids), std::move(corners));
  if (const std::string degenerate = view->DegenerateReason(); !degenerate.empty()) {
    *reason = "board found, but " + degenerate;
    return false;
  }
  return true;
}

}  // namespace calibd
