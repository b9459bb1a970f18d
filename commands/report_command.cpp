// `calibd report`: pictures and a one-page HTML report of a calibration (core/report.h).
//
//   calibd report --calibration result.json --out DIR [--images DIR]
//
// Writes into DIR (created if missing), each file atomically: coverage.png, residuals.png,
// view_errors.png, uncertainty.png, undistorted.png and report.html, which shows them by
// relative path and opens offline. The result JSON holds each view's pose and RMS but not its
// corners, so without --images the coverage dots are the corners projected through the poses
// and no per-corner residuals can be drawn. With --images DIR (the folder the calibration was
// made from) the board is detected again in every used view's image to get the observed
// corners and their residuals, and the first used image found is the undistorted sample.
// (Views that calibrate averaged over several still frames, --replay, are detected in their
// one named frame, so their residuals differ slightly from the fitted ones.)
// Exit status: 0 written, 1 runtime failure, 2 usage error.
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "commands/arguments.h"
#include "commands/commands.h"
#include "core/board_detector.h"
#include "core/calibration_document.h"
#include "core/report.h"
#include "runtime/atomic_file.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

constexpr const char* kUsage =
    "usage: calibd report --calibration FILE.json --out DIR [--images DIR]\n"
    "  --out DIR      where the PNGs and report.html go (created if missing)\n"
    "  --images DIR   the calibration's images: observed corners, residuals and an\n"
    "                 undistorted sample view (without it: projected corners, no residuals,\n"
    "                 a distortion grid)\n";

const CommandLineSpec kSpec = {
    "report", kUsage, {"--calibration", "--out", "--images"}, {}, {"--calibration", "--out"}};

int Failure(const std::string& message) { return calibd::Failure(kSpec, message); }

}  // namespace

int RunReportCommand(const std::vector<std::string>& argv) {
  CommandLine args;
  if (const auto status = ParseCommandLine(kSpec, argv, &args)) return *status;
  const std::string& in_path = args.Value("--calibration");
  const fs::path out_dir(args.Value("--out"));

  CalibrationDocument document;
  std::string error;
  if (!ReadCalibrationDocumentFile(in_path, &document, &error)) {
    return Failure("--calibration " + error);
  }
  ReportInput input;
  if (!ReportInputFromDocument(document, &input, &error)) {
    return Failure("--calibration '" + in_path + "': " + error);
  }

  cv::Mat sample;
  std::string sample_name;
  std::error_code ec;
  if (args.Has("--images")) {
    const fs::path images(args.Value("--images"));
    if (!fs::is_directory(images, ec)) {
      return Failure("--images '" + images.string() + "': no such directory");
    }
    int detected = 0, missing = 0, not_found = 0;
    for (auto& view : input.views) {
      const fs::path file = images / view.name;
      if (!fs::is_regular_file(file, ec)) {
        ++missing;
        continue;
      }
      cv::Mat raw = cv::imread(file.string(), cv::IMREAD_ANYDEPTH | cv::IMREAD_ANYCOLOR);
      if (raw.empty()) {
        ++missing;
        continue;
      }
      if (raw.channels() == 4) cv::cvtColor(raw, raw, cv::COLOR_BGRA2BGR);
      if (sample.empty() && raw.cols == input.image_size.width &&
          raw.rows == input.image_size.height && (raw.depth() == CV_8U || raw.depth() == CV_16U)) {
        sample = raw;
        sample_name = view.name;
      }
      if (view.corners_observed) continue;  // the document had them
      cv::Mat gray = raw;
      if (raw.channels() == 3) cv::cvtColor(raw, gray, cv::COLOR_BGR2GRAY);
      const BoardDetection d = DetectBoard(gray, input.board, DetectorOptions{});
      std::string e;
      if (d.found &&
          SetObservedCorners(input.board, input.intrinsics, d.corners_px, {}, &view, &e)) {
        ++detected;
      } else {
        ++not_found;
      }
    }
    std::printf(
        "%s: board detected in %d of %zu used views (%d images missing or unreadable, "
        "%d without a board)\n",
        images.string().c_str(), detected, input.views.size(), missing, not_found);
  }

  Report report;
  if (!BuildReport(input, sample, sample_name, ReportOptions{}, &report, &error)) {
    return Failure(error);
  }
  fs::create_directories(out_dir, ec);
  if (!fs::is_directory(out_dir, ec)) {
    return Failure("--out '" + out_dir.string() + "': cannot create the directory" +
                   (ec ? ": " + ec.message() : ""));
  }
  for (const auto& picture : report.pictures) {
    std::vector<uint8_t> png;
    if (!cv::imencode(".png", picture.image, png)) {
      return Failure("cannot encode " + picture.file_name + " as PNG");
    }
    const fs::path path = out_dir / picture.file_name;
    if (!WriteFileAtomically(path.string(), std::string(png.begin(), png.end()), &error)) {
      return Failure(error);
    }
    std::printf("wrote %s (%dx%d, %zu bytes)\n", path.string().c_str(), picture.image.cols,
                picture.image.rows, png.size());
  }
  // The page last, so it never references a picture not yet written.
  const fs::path html = out_dir / kReportHtmlFile;
  if (!WriteFileAtomically(html.string(), report.html, &error)) return Failure(error);
  std::printf("wrote %s (%zu bytes)\n", html.string().c_str(), report.html.size());
  return 0;
}

}  // namespace calibd
