#include "core/export.h"

#include <optional>

#include <charconv>
#include <cmath>
#include <vector>

#include <opencv2/core.hpp>

namespace calibd {
namespace {

// The shortest text that reads back to the same double. Always with a '.' (and a signed
// exponent, which std::to_chars writes), so a YAML 1.1 reader such as PyYAML takes it as a
// float, not an int or (for "1e-06") a string.
std::string FloatText(double value) {
  char buf[64];
  const auto [end, ec] = std::to_chars(buf, buf + sizeof(buf), value);
  std::string s(buf, ec == std::errc() ? end : buf);
  const size_t e = s.find('e');
  if (s.find('.') == std::string::npos) s.insert(e == std::string::npos ? s.size() : e, ".0");
  return s;
}

std::string FloatList(const std::vector<double>& values) {
  std::string out = "[";
  for (size_t i = 0; i < values.size(); ++i) out += (i ? ", " : "") + FloatText(values[i]);
  return out + "]";
}

}  // namespace

bool ParseExportFormat(const std::string& text, ExportFormat* format) {
  const std::optional<ExportFormat> parsed = internal::ParseName(kExportFormatNames, text);
  if (parsed) *format = *parsed;
  return parsed.has_value();
}

const char* ExportFormatName(ExportFormat format) {
  return internal::NameOf(kExportFormatNames, format);
}

ExportCalibration ExportCalibrationFromDocument(const CalibrationDocument& document) {
  ExportCalibration c;
  c.image_size = document.image_size;
  c.intrinsics = document.intrinsics;
  c.rms_px = document.rms_px;
  c.method = document.method;
  return c;
}

std::string ToOpenCvYaml(const ExportCalibration& c) {
  cv::FileStorage fs(
      ".yaml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
  const auto d = c.intrinsics.Distortion();
  fs << "image_width" << c.image_size.width;
  fs << "image_height" << c.image_size.height;
  fs << "camera_matrix" << cv::Mat(c.intrinsics.CameraMatrix());
  fs << "distortion_coefficients" << cv::Mat(std::vector<double>(d.begin(), d.end())).reshape(1, 1);
  fs << "avg_reprojection_error" << c.rms_px;
  fs << "method" << c.method;
  return fs.releaseAndGetString();
}

bool ToRosCameraInfoYaml(const ExportCalibration& c, const std::string& camera_name,
                         std::string* yaml, std::string* error) {
  bool name_ok = !camera_name.empty() && camera_name.size() <= 256;
  for (const char ch : camera_name) {
    name_ok =
        name_ok && ((ch >= 'a' && ch <= 'z') || (ch >= 'A' && ch <= 'Z') ||
                    (ch >= '0' && ch <= '9') || ch == '_' || ch == '-' || ch == '.' || ch == '/');
  }
  if (!name_ok) {
    *error =
        "camera_name '" + camera_name + "': must be 1 to 256 letters, digits, '_', '-', '.' or '/'";
    return false;
  }
  const auto& k = c.intrinsics;
  const auto d = k.Distortion();
  std::string out;
  out += "image_width: " + std::to_string(c.image_size.width) + "\n";
  out += "image_height: " + std::to_string(c.image_size.height) + "\n";
  out += "camera_name: " + camera_name + "\n";
  out += "camera_matrix:\n  rows: 3\n  cols: 3\n  data: " +
         FloatList({k.fx_px, k.skew_px, k.cx_px, 0, k.fy_px, k.cy_px, 0, 0, 1}) + "\n";
  out += "distortion_model: plumb_bob\n";
  out += "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: " +
         FloatList(std::vector<double>(d.begin(), d.end())) + "\n";
  out += "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: " +
         FloatList({1, 0, 0, 0, 1, 0, 0, 0, 1}) + "\n";
  out += "projection_matrix:\n  rows: 3\n  cols: 4\n  data: " +
         FloatList({k.fx_px, k.skew_px, k.cx_px, 0, 0, k.fy_px, k.cy_px, 0, 0, 0, 1, 0}) + "\n";
  *yaml = out;
  return true;
}

bool ToMrcalCameraModel(const ExportCalibration& c, std::string* model, std::string* error) {
  const auto& k = c.intrinsics;
  if (k.skew_px != 0.0) {
    *error = "intrinsics skew = " + FloatText(k.skew_px) +
             " px: mrcal's LENSMODEL_OPENCV5 has no skew term; calibrate without skew (the "
             "default) to export to mrcal";
    return false;
  }
  std::string out;
  out += "# calibd export, from a calibd.calibration/1 result (method " +
         (c.method.empty() ? std::string("unknown") : c.method) + ", RMS " + FloatText(c.rms_px) +
         " px)\n";
  out += "{\n";
  out += "    'lensmodel':  'LENSMODEL_OPENCV5',\n\n";
  out += "    # intrinsics are fx,fy,cx,cy,k1,k2,p1,p2,k3\n";
  out += "    'intrinsics': " +
         FloatList({k.fx_px, k.fy_px, k.cx_px, k.cy_px, k.k1, k.k2, k.p1, k.p2, k.k3}) + ",\n\n";
  out += "    # extrinsics are rt_fromref\n";
  out += "    'extrinsics': [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],\n\n";
  out += "    'imagersize': [" + std::to_string(c.image_size.width) + ", " +
         std::to_string(c.image_size.height) + "],\n";
  out += "}\n";
  *model = out;
  return true;
}

bool ExportCalibrationAs(const ExportCalibration& calibration, ExportFormat format,
                         const std::string& camera_name, std::string* text, std::string* error) {
  switch (format) {
    case ExportFormat::kOpenCv:
      *text = ToOpenCvYaml(calibration);
      return true;
    case ExportFormat::kRos:
      return ToRosCameraInfoYaml(calibration, camera_name, text, error);
    case ExportFormat::kMrcal:
      return ToMrcalCameraModel(calibration, text, error);
  }
  return false;
}

}  // namespace calibd
