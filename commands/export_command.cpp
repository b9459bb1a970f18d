// `calibd export`: writes a calibration in another tool's format (core/export.h).
//
//   calibd export --calibration result.json --format opencv|ros|mrcal --out FILE
//                 [--camera-name NAME]
//
// result.json is a "calibd.calibration/1" document (calibd calibrate's output, or the
// daemon's active calibration). FILE is written atomically. Exit status: 0 written, 1 the
// calibration cannot be read or exported (nothing written), 2 usage error.
#include <cstdio>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "core/calibration_document.h"
#include "core/export.h"
#include "runtime/atomic_file.h"
#include "commands/commands.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

constexpr const char* kUsage =
    "usage: calibd export --calibration FILE.json --format opencv|ros|mrcal --out FILE\n"
    "                     [--camera-name NAME]\n"
    "  --format opencv  OpenCV FileStorage YAML (as calibrate writes next to its JSON)\n"
    "  --format ros     ROS camera_info YAML (plumb_bob)\n"
    "  --format mrcal   mrcal .cameramodel (LENSMODEL_OPENCV5; refused when skew != 0)\n"
    "  --camera-name    camera_name of the ROS file (default \"camera\")\n";

int UsageError(const std::string& message) {
  std::fprintf(stderr, "calibd export: %s\n%s", message.c_str(), kUsage);
  return 2;
}

int Failure(const std::string& message) {
  std::fprintf(stderr, "calibd export: %s\n", message.c_str());
  return 1;
}

}  // namespace

int RunExportCommand(const std::vector<std::string>& argv) {
  if (argv.size() == 1 && (argv[0] == "--help" || argv[0] == "-h")) {
    std::printf("%s", kUsage);
    return 0;
  }
  std::map<std::string, std::string> values;
  for (size_t i = 0; i < argv.size(); ++i) {
    const std::string& a = argv[i];
    if (a != "--calibration" && a != "--format" && a != "--out" && a != "--camera-name") {
      return UsageError("unknown option '" + a + "'");
    }
    if (i + 1 >= argv.size()) return UsageError("option " + a + " needs a value");
    if (values.count(a)) return UsageError("option " + a + " given twice");
    values[a] = argv[++i];
  }
  for (const char* required : {"--calibration", "--format", "--out"}) {
    if (!values.count(required)) return UsageError(std::string("missing ") + required);
  }
  ExportFormat format;
  if (!ParseExportFormat(values["--format"], &format)) {
    return UsageError("--format '" + values["--format"] + "': must be one of opencv, ros, mrcal");
  }
  if (values.count("--camera-name") && format != ExportFormat::kRos) {
    return UsageError("--camera-name goes with --format ros");
  }
  const std::string camera_name = values.count("--camera-name") ? values["--camera-name"] : "camera";
  const std::string& in_path = values["--calibration"];
  const fs::path out_path(values["--out"]);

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
  std::printf("wrote %s (%s, %dx%d, fx %.4f fy %.4f cx %.4f cy %.4f)\n", out_path.string().c_str(),
              ExportFormatName(format), calibration.image_size.width,
              calibration.image_size.height, calibration.intrinsics.fx_px,
              calibration.intrinsics.fy_px, calibration.intrinsics.cx_px,
              calibration.intrinsics.cy_px);
  return 0;
}

}  // namespace calibd
