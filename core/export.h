// Export of a calibration to the file formats other tools read: OpenCV FileStorage YAML, a
// ROS camera_info YAML, and an mrcal .cameramodel. Pure: every function returns the file's
// text; the daemon writes it (atomically, runtime/atomic_file.h).
//
// What each format holds (K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]], d = k1 k2 p1 p2 k3):
//  - opencv: what `calibd calibrate` writes next to result.json: image_width, image_height,
//    camera_matrix (K), distortion_coefficients (1x5, d), avg_reprojection_error (the RMS,
//    px), method.
//  - ros: the camera_info YAML of camera_calibration_parsers: image_width, image_height,
//    camera_name, camera_matrix {rows: 3, cols: 3, data: K row-major}, distortion_model:
//    plumb_bob, distortion_coefficients {rows: 1, cols: 5, data: d}, rectification_matrix
//    identity, projection_matrix {rows: 3, cols: 4, data: [K | 0]} (a monocular camera: no
//    rectification, so P is K with a zero fourth column, as ROS's own calibrator writes it).
//    A non-zero skew is written into K and P as it is; most ROS consumers assume it is 0.
//  - mrcal: a .cameramodel (a Python dict literal) with lensmodel LENSMODEL_OPENCV5,
//    intrinsics [fx, fy, cx, cy, k1, k2, p1, p2, k3], extrinsics rt_fromref = identity
//    [0, 0, 0, 0, 0, 0], imagersize [width, height]. mrcal's OpenCV models have no skew term,
//    so a calibration with skew != 0 is refused rather than silently changed.
#pragma once

#include <string>

#include "core/calibration_document.h"
#include "core/camera_model.h"
#include "core/internal/enum_names.h"

namespace calibd {

enum class ExportFormat { kOpenCv, kRos, kMrcal };
inline constexpr internal::EnumName<ExportFormat> kExportFormatNames[] = {
    {ExportFormat::kOpenCv, "opencv"},
    {ExportFormat::kRos, "ros"},
    {ExportFormat::kMrcal, "mrcal"}};
// "opencv" | "ros" | "mrcal"; false for anything else.
bool ParseExportFormat(const std::string& text, ExportFormat* format);
const char* ExportFormatName(ExportFormat format);

// What every format needs from a calibration.
struct ExportCalibration {
  ImageSize image_size;
  CameraIntrinsics intrinsics;
  double rms_px = 0.0;  // avg_reprojection_error in the OpenCV file
  std::string method;   // e.g. "hybrid"
};

// The fields above from a parsed result document (core/calibration_document.h, which has
// already rejected unusable, malformed and non-finite documents).
ExportCalibration ExportCalibrationFromDocument(const CalibrationDocument& document);

// OpenCV FileStorage YAML (cv::FileStorage in memory), the same fields as calibrate's YAML.
std::string ToOpenCvYaml(const ExportCalibration& calibration);

// ROS camera_info YAML. `camera_name` must be non-empty and use only letters, digits and
// "_ - . /" (ROS names; also keeps the YAML scalar unquoted and safe); false with *error
// otherwise.
bool ToRosCameraInfoYaml(const ExportCalibration& calibration, const std::string& camera_name,
                         std::string* yaml, std::string* error);

// mrcal .cameramodel, LENSMODEL_OPENCV5. False with *error when skew != 0.
bool ToMrcalCameraModel(const ExportCalibration& calibration, std::string* model,
                        std::string* error);

// Dispatches on `format` (camera_name is used by kRos only).
bool ExportCalibrationAs(const ExportCalibration& calibration, ExportFormat format,
                         const std::string& camera_name, std::string* text, std::string* error);

}  // namespace calibd
