// `calibd export`: writes a calibration in another tool's format (core/export.h).
//
//   calibd export --calibration result.json --format opencv|ros|mrcal --out FILE
//                 [--camera-name NAME]
//
// result.json is a "calibd.calibration/1" document (calibd calibrate's output, or the
// daemon's active calibration) of any lens model; each format carries the models it has
// (core/export.h's table): opencv all four, ros all but thin_prism, mrcal all but fisheye.
// FILE is written atomically. Exit status: 0 written, 1 the calibration cannot be read or
// exported (nothing written; the error names the model and the format), 2 usage error.
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "commands/arguments.h"
#include "commands/commands.h"
#include "core/calibration_document.h"
#include "core/export.h"
#include "runtime/atomic_file.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

constexpr const char* kUsage =
    "usage: calibd export --calibration FILE.json --format opencv|ros|mrcal --out FILE\n"
    "                     [--camera-name NAME]\n"
    "  --format opencv  OpenCV FileStorage YAML (as calibrate writes next to its JSON): every\n"
    "                   model, named by its distortion_model key; fisheye: 1 for cv::fisheye\n"
    "                   (D 1x4), 0 for cv::projectPoints (opencv5 1x5, rational 1x8,\n"
    "                   thin_prism 1x12)\n"
    "  --format ros     ROS camera_info YAML: opencv5 as plumb_bob, rational as\n"
    "                   rational_polynomial, fisheye as equidistant; not thin_prism (ROS has\n"
    "                   no such distortion_model)\n"
    "  --format mrcal   mrcal .cameramodel: opencv5 as LENSMODEL_OPENCV5, rational as\n"
    "                   LENSMODEL_OPENCV8, thin_prism as LENSMODEL_OPENCV12; not fisheye (mrcal\n"
    "                   has no Kannala-Brandt model); refused when skew != 0\n"
    "  --camera-name    camera_name of the ROS file (default \"camera\")\n";

const CommandLineSpec kSpec = {"export",
                               kUsage,
                               {"--calibration", "--format", "--out", "--camera-name"},
                               {},
                               {"--calibration", "--format", "--out"}};

int UsageError(const std::string& message) { return calibd::UsageError(kSpec, message); }
int Failure(const std::string& message) { return calibd::Failure(kSpec, message); }

}  // namespace

int RunExportCommand(const std::vector<std::string>& argv) {
  CommandLine args;
  if (const auto status = ParseCommandLine(kSpec, argv, &args)) return *status;
  ExportFormat format;
  if (!ParseExportFormat(args.Value("--format"), &format)) {
    return UsageError("--format '" + args.Value("--format") +
                      "': must be one of opencv, ros, mrcal");
  }
  if (args.Has("--camera-name") && format != ExportFormat::kRos) {
    return UsageError("--camera-name goes with --format ros");
  }
  const std::string camera_name = args.ValueOr("--camera-name", "camera");
  const std::string& in_path = args.Value("--calibration");
  const fs::path out_path(args.Value("--out"));

  CalibrationDocument document;
  std::string error;
  if (!ReadCalibrationDocumentFile(in_path, &document, &error)) {
    return Failure("--calibration " + error);
  }
  const ExportCalibration calibration = ExportCalibrationFromDocument(document);
  std::string text;
  if (!ExportCalibrationAs(calibration, format, camera_name, &text, &error)) {
    return Failure("cannot export '" + in_path + "' as " + ExportFormatName(format) + ": " + error);
  }
  std::error_code ec;
  const fs::path out_dir = out_path.parent_path().empty() ? fs::path(".") : out_path.parent_path();
  if (!fs::is_directory(out_dir, ec)) {
    return Failure("--out '" + out_path.string() + "': directory '" + out_dir.string() +
                   "' does not exist");
  }
  if (!WriteFileAtomically(out_path.string(), text, &error)) return Failure(error);
  const LensModel model = calibration.intrinsics.model;
  const char* model_key = format == ExportFormat::kMrcal ? "lensmodel" : "distortion_model";
  std::printf("wrote %s (%s, %dx%d, model %s as %s %s, fx %.4f fy %.4f cx %.4f cy %.4f)\n",
              out_path.string().c_str(), ExportFormatName(format), calibration.image_size.width,
              calibration.image_size.height, LensModelName(model), model_key,
              ExportedModelName(format, model), calibration.intrinsics.fx_px,
              calibration.intrinsics.fy_px, calibration.intrinsics.cx_px,
              calibration.intrinsics.cy_px);
  return 0;
}

}  // namespace calibd
