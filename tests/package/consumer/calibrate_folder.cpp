// calibrate_folder FOLDER COLSxROWS SQUARE_MM: calibrates from every .png in FOLDER with
// calibd's core library, as another program would, and prints the result as JSON.
// Exit status 0 when the result is usable.
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>

#include "core/board_detector.h"
#include "core/calibration.h"

int main(int argc, char** argv) {
  if (argc != 4) {
    std::fprintf(stderr, "usage: calibrate_folder FOLDER COLSxROWS SQUARE_MM\n");
    return 2;
  }
  calibd::BoardSpec board;
  if (std::sscanf(argv[2], "%dx%d", &board.cols, &board.rows) != 2) return 2;
  board.square_mm = std::stod(argv[3]);

  std::vector<std::filesystem::path> files;
  for (const auto& entry : std::filesystem::directory_iterator(argv[1])) {
    if (entry.path().extension() == ".png") files.push_back(entry.path());
  }
  std::sort(files.begin(), files.end());

  calibd::CalibrationData data;
  data.board = board;
  for (const auto& file : files) {
    const cv::Mat image = cv::imread(file.string(), cv::IMREAD_GRAYSCALE);
    if (image.empty()) continue;
    data.image_size = {image.cols, image.rows};
    const calibd::BoardDetection detection = calibd::DetectBoard(image, board);
    if (!detection.found) continue;
    calibd::CalibrationView view;
    view.name = file.filename().string();
    view.p_in_board = board.CornersInBoard();
    view.corners_px = detection.corners_px;
    data.views.push_back(std::move(view));
  }
  calibd::CalibrationOptions options;
  options.method = calibd::CalibrationMethod::kLm;
  const calibd::CalibrationResult result = calibd::Calibrate(data, options);
  nlohmann::json j = result;
  std::printf("%s\n", j.dump(1).c_str());
  std::fprintf(stderr, "%zu images, %zu views, rms %.4f px, usable %d\n", files.size(),
               data.views.size(), result.rms_px, result.usable ? 1 : 0);
  return result.usable ? 0 : 1;
}
