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

const char* RosDistortionModel(LensModel model) {
  switch (model) {
    case LensModel::kOpenCv5:
      return "plumb_bob";
    case LensModel::kRational:
      return "rational_polynomial";
    case LensModel::kFisheye:
      return "equidistant";
    case LensModel::kThinPrism:
      return nullptr;
  }
  return nullptr;
}

const char* MrcalLensModel(LensModel model) {
  switch (model) {
    case LensModel::kOpenCv5:
      return "LENSMODEL_OPENCV5";
    case LensModel::kRational:
      return "LENSMODEL_OPENCV8";
    case LensModel::kThinPrism:
      return "LENSMODEL_OPENCV12";
    case LensModel::kFisheye:
      return nullptr;
  }
  return nullptr;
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

const char* ExportedModelName(ExportFormat format, LensModel model) {
  switch (format) {
    case ExportFormat::kOpenCv:
      return LensModelName(model);
    case ExportFormat::kRos:
      return RosDistortionModel(model);
    case ExportFormat::kMrcal:
      return MrcalLensModel(model);
  }
  return nullptr;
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
  const std::vector<double> d = c.intrinsics.Distortion();
  fs << "image_width" << c.image_size.width;
  fs << "image_height" << c.image_size.height;
  fs << "camera_matrix" << cv::Mat(c.intrinsics.CameraMatrix());
  fs << "distortion_model" << LensModelName(c.intrinsics.model);
  fs << "fisheye" << (c.intrinsics.model == LensModel::kFisheye ? 1 : 0);
  fs << "distortion_coefficients" << cv::Mat(d).reshape(1, 1);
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
  const char* distortion_model = RosDistortionModel(k.model);
  if (distortion_model == nullptr) {
    *error = std::string("lens model ") + LensModelName(k.model) +
             " has no ROS camera_info distortion_model (ROS's camera_calibration_parsers and "
             "image_geometry know plumb_bob, rational_polynomial and equidistant, none with "
             "OpenCV's thin prism terms): export it as opencv or mrcal, or calibrate with "
             "--model rational (rational_polynomial) for ROS";
    return false;
  }
  const std::vector<double> d = k.Distortion();
  std::string out;
  out += "image_width: " + std::to_string(c.image_size.width) + "\n";
  out += "image_height: " + std::to_string(c.image_size.height) + "\n";
  out += "camera_name: " + camera_name + "\n";
  out += "camera_matrix:\n  rows: 3\n  cols: 3\n  data: " +
         FloatList({k.fx_px, k.skew_px, k.cx_px, 0, k.fy_px, k.cy_px, 0, 0, 1}) + "\n";
  out += std::string("distortion_model: ") + distortion_model + "\n";
  out += "distortion_coefficients:\n  rows: 1\n  cols: " + std::to_string(d.size()) +
         "\n  data: " + FloatList(d) + "\n";
  out += "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: " +
         FloatList({1, 0, 0, 0, 1, 0, 0, 0, 1}) + "\n";
  out += "projection_matrix:\n  rows: 3\n  cols: 4\n  data: " +
         FloatList({k.fx_px, k.skew_px, k.cx_px, 0, 0, k.fy_px, k.cy_px, 0, 0, 0, 1, 0}) + "\n";
  *yaml = out;
  return true;
}

bool ToMrcalCameraModel(const ExportCalibration& c, std::string* model, std::string* error) {
  const auto& k = c.intrinsics;
  const char* lensmodel = MrcalLensModel(k.model);
  if (lensmodel == nullptr) {
    *error = std::string("lens model ") + LensModelName(k.model) +
             " (cv::fisheye's Kannala-Brandt) has no mrcal lens model (mrcal has "
             "LENSMODEL_OPENCV5, 8 and 12 of OpenCV's, none of cv::fisheye's): calibrate with "
             "--model rational (LENSMODEL_OPENCV8) or thin_prism (LENSMODEL_OPENCV12) to export "
             "to mrcal, or export this one as opencv or ros (equidistant)";
    return false;
  }
  if (k.skew_px != 0.0) {
    *error = "intrinsics skew = " + FloatText(k.skew_px) + " px: mrcal's " + lensmodel +
             " has no skew term; calibrate without skew (the default) to export to mrcal";
    return false;
  }
  // mrcal's intrinsics: fx fy cx cy, then OpenCV's distortion vector for the model.
  const std::vector<double> d = k.Distortion();
  std::vector<double> intrinsics = {k.fx_px, k.fy_px, k.cx_px, k.cy_px};
  intrinsics.insert(intrinsics.end(), d.begin(), d.end());
  static constexpr const char* kOpenCvNames[] = {"k1", "k2", "p1", "p2", "k3", "k4",
                                                 "k5", "k6", "s1", "s2", "s3", "s4"};
  std::string names = "fx,fy,cx,cy";
  for (size_t i = 0; i < d.size(); ++i) names += std::string(",") + kOpenCvNames[i];
  std::string out;
  out += "# calibd export, from a calibd.calibration/1 result (method " +
         (c.method.empty() ? std::string("unknown") : c.method) + ", RMS " + FloatText(c.rms_px) +
         " px)\n";
  out += "{\n";
  out += std::string("    'lensmodel':  '") + lensmodel + "',\n\n";
  out += "    # intrinsics are " + names + "\n";
  out += "    'intrinsics': " + FloatList(intrinsics) + ",\n\n";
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
