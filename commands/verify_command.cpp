// `calibd verify`: does a calibration still hold on fresh images of the board?
//
//   calibd verify --images DIR --calibration result.json [--out verification.json]
//                 [--board COLSxROWS] [--square-mm MM] [--quiet]
//
// Reads every PNG/JPEG/PGM/TIFF in DIR in name order, detects the board (by default the one
// named in the calibration file; --board and --square-mm override it, each on its own; a
// ChArUco calibration's board is detected with its corner ids, in views that may show any
// part of it, and --square-mm alone is refused for it), runs
// VerifyCalibration (core/verification.h) and prints the verdict with its figures. With --out
// the "calibd.verification/1" document is written atomically, plus "calibration_file" and
// "images" (every image, used or not, with the reason).
//
// Exit status: 0 ok, 10 degraded, 11 drifted, 1 runtime failure (missing or malformed
// calibration file, no images, no board in any image, images of another size than the
// calibration's; nothing is written), 2 usage error.
#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "commands/arguments.h"
#include "commands/commands.h"
#include "commands/image_folder.h"
#include "core/board_detector.h"
#include "core/calibration_document.h"
#include "core/charuco_detector.h"
#include "core/verification.h"
#include "runtime/atomic_file.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

constexpr const char* kUsage =
    "usage: calibd verify --images DIR --calibration FILE.json [--out FILE.json]\n"
    "                     [--board COLSxROWS] [--square-mm MM] [--quiet]\n"
    "  --images DIR        fresh images of the board (PNG, JPEG, PGM, TIFF)\n"
    "  --calibration FILE  the calibration to verify (calibd calibrate's result.json)\n"
    "  --out FILE.json     write the verification document (calibd.verification/1)\n"
    "  --board, --square-mm  the board in the images (default: the calibration's)\n"
    "exit status: 0 ok, 10 degraded, 11 drifted, 1 runtime failure, 2 usage error\n";

struct Args {
  std::string images;
  std::string calibration;
  std::string out;
  std::optional<std::string> board;
  std::optional<std::string> square_mm;
  bool quiet = false;
};

const CommandLineSpec kSpec = {"verify",
                               kUsage,
                               {"--images", "--calibration", "--out", "--board", "--square-mm"},
                               {"--quiet"},
                               {"--images", "--calibration"},
                               /*last_wins=*/true};

int UsageError(const std::string& message) { return calibd::UsageError(kSpec, message); }
int Failure(const std::string& message) { return calibd::Failure(kSpec, message); }

// Returns an error message, or nothing when the arguments hold together.
std::optional<std::string> ReadArgs(const CommandLine& line, Args* args) {
  args->quiet = line.Flag("--quiet");
  args->images = line.Value("--images");
  args->calibration = line.Value("--calibration");
  if (line.Has("--out")) {
    args->out = line.Value("--out");
    if (fs::path(args->out).extension() != ".json") {
      return "--out '" + args->out + "': must name a .json file";
    }
  }
  if (line.Has("--board")) args->board = line.Value("--board");
  if (line.Has("--square-mm")) args->square_mm = line.Value("--square-mm");
  return std::nullopt;
}

// Applies --board / --square-mm over the calibration's board; returns an error message.
std::optional<std::string> ResolveBoard(const Args& args, BoardSpec* board) {
  if (args.board) {
    std::string error;
    if (!BoardSpec::ParseSize(*args.board, &board->cols, &board->rows, &error)) {
      return "--board: " + error;
    }
  }
  if (args.square_mm) {
    const std::string& text = *args.square_mm;
    double square = 0;
    const auto [ptr, ec] = std::from_chars(text.data(), text.data() + text.size(), square);
    if (ec != std::errc() || ptr != text.data() + text.size() || !(square > 0) ||
        !std::isfinite(square)) {
      return "--square-mm '" + text + "': must be a number > 0";
    }
    board->square_mm = square;
  }
  if (const auto e = board->Validate(); !e.empty()) return e.front();
  return std::nullopt;
}

void PrintFigures(const VerificationResult& r) {
  const ResidualCheck& a = r.residuals;
  const RefitCheck& b = r.refit;
  const VerificationOptions& o = r.options;
  std::printf("\nverdict: %s\n", VerdictName(r.verdict));
  std::printf(
      "residuals, intrinsics fixed (%d views, %d corners): RMS %.4f px, predicted %.4f px\n",
      a.num_views, a.num_points, a.rms_px, a.predicted_rms_px);
  std::printf("  ratio %.3g (measured / predicted variance; degraded at >= %g", a.residual_ratio,
              o.residual_ratio_degraded);
  if (!b.run) std::printf(", drifted at >= %g without a refit", o.residual_ratio_drifted);
  std::printf(")\n");
  if (b.run) {
    std::printf("intrinsics refitted on the fresh views (RMS %.4f px), %s covariance:\n", b.rms_px,
                b.covariance_source.c_str());
    std::printf("  %-5s %14s %14s %12s %10s %8s\n", "", "active", "fresh", "difference", "std",
                "z");
    for (const auto& p : b.parameters) {
      std::printf("  %-5s %14.6g %14.6g %12.4g %10.3g %8.2f\n", p.name.c_str(), p.active, p.fresh,
                  p.difference, p.combined_std, p.z);
    }
    std::printf("  difference: %.3g sigma (chi2 %.4g, %d dof; degraded >= %g, drifted >= %g)\n",
                b.significance_sigma, b.chi2, b.dof, o.degraded_sigma, o.drifted_sigma);
    std::printf(
        "  projection difference over the image: %.4f px RMS, %.4f px max "
        "(degraded >= %g px, drifted >= %g px)\n",
        b.projection_rms_px, b.projection_max_px, o.degraded_projection_px,
        o.drifted_projection_px);
  } else {
    std::printf("no intrinsics refit: %s\n", b.not_run_reason.c_str());
  }
  for (const auto& reason : r.reasons) std::printf("%s\n", reason.c_str());
}

}  // namespace

int RunVerifyCommand(const std::vector<std::string>& argv) {
  CommandLine line;
  if (const auto status = ParseCommandLine(kSpec, argv, &line)) return *status;
  Args args;
  if (auto error = ReadArgs(line, &args)) return UsageError(*error);

  CalibrationDocument active;
  std::string error;
  if (!ReadCalibrationDocumentFile(args.calibration, &active, &error)) {
    return Failure("--calibration " + error);
  }
  // A ChArUco calibration is verified on its own board, detected with its corner ids;
  // --board says the fresh images show a chessboard instead.
  const std::optional<CharucoBoardSpec> charuco = args.board ? std::nullopt : active.charuco;
  if (charuco && args.square_mm) {
    return UsageError("--square-mm: the calibration's target is a ChArUco board (" +
                      charuco->Describe() + "); give --board too to verify on a chessboard");
  }
  BoardSpec board = active.board;
  if (auto e = ResolveBoard(args, &board)) return UsageError(*e);

  std::error_code ec;
  if (!fs::is_directory(args.images, ec)) {
    return Failure("--images '" + args.images + "': no such directory");
  }
  std::vector<fs::path> files;
  for (const auto& entry : fs::directory_iterator(args.images, ec)) {
    if (entry.is_regular_file() && IsImageFile(entry.path())) files.push_back(entry.path());
  }
  if (ec) return Failure("--images '" + args.images + "': " + ec.message());
  std::sort(files.begin(), files.end());
  if (files.empty()) return Failure("no images (PNG, JPEG, PGM, TIFF) in '" + args.images + "'");
  if (!args.out.empty()) {
    const fs::path out_dir =
        fs::path(args.out).parent_path().empty() ? fs::path(".") : fs::path(args.out).parent_path();
    if (!fs::is_directory(out_dir, ec)) {
      return Failure("--out '" + args.out + "': directory '" + out_dir.string() +
                     "' does not exist");
    }
  }

  CalibrationData data;
  data.board = board;
  data.charuco = charuco;
  data.image_size = active.image_size;
  nlohmann::json images = nlohmann::json::array();
  for (const auto& file : files) {
    const std::string name = file.filename().string();
    std::string reason;
    const cv::Mat image = ReadGray(file.string());
    if (image.empty()) {
      reason = "unreadable image";
    } else if (!(ImageSize{image.cols, image.rows} == active.image_size)) {
      return Failure("'" + name + "' is " + std::to_string(image.cols) + "x" +
                     std::to_string(image.rows) + ", the calibration '" + args.calibration +
                     "' is for " + std::to_string(active.image_size.width) + "x" +
                     std::to_string(active.image_size.height) + " images");
    } else if (charuco) {
      CalibrationView view;
      if (CharucoView(board, name, DetectCharuco(image, *charuco), &view, &reason)) {
        data.views.push_back(std::move(view));
      }
    } else {
      const BoardDetection d = DetectBoard(image, board, DetectorOptions{});
      if (d.found) {
        data.views.push_back(CalibrationData::FullBoardView(board, name, d.corners_px));
      } else {
        reason = DetectionReason(d);
      }
    }
    if (!args.quiet) {
      std::printf("%-28s %s\n", name.c_str(), reason.empty() ? "board found" : reason.c_str());
    }
    images.push_back(reason.empty()
                         ? nlohmann::json{{"image", name}, {"used", true}}
                         : nlohmann::json{{"image", name}, {"used", false}, {"reason", reason}});
  }
  if (data.views.empty()) {
    return Failure("no board (" + std::to_string(board.cols) + "x" + std::to_string(board.rows) +
                   ") found in any of " + std::to_string(files.size()) + " images");
  }

  const VerificationResult result = VerifyCalibration(active, data, VerificationOptions{});
  if (!result.usable) return Failure(result.BriefReport());

  if (!args.out.empty()) {
    nlohmann::json doc = result;
    doc["calibration_file"] = args.calibration;
    doc["board"] = board;
    doc["images"] = images;
    if (!WriteFileAtomically(args.out, doc.dump(2) + "\n", &error)) return Failure(error);
  }
  if (!args.quiet) PrintFigures(result);
  std::printf("%s\n", result.BriefReport().c_str());
  if (!args.out.empty()) std::printf("wrote %s\n", args.out.c_str());
  switch (result.verdict) {
    case Verdict::kOk:
      return 0;
    case Verdict::kDegraded:
      return kExitVerifyDegraded;
    case Verdict::kDrifted:
      return kExitVerifyDrifted;
  }
  return 1;
}

}  // namespace calibd
