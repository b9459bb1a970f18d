// Export of a calibration to the file formats other tools read: OpenCV FileStorage YAML, a
// ROS camera_info YAML, and an mrcal .cameramodel. Pure: every function returns the file's
// text; the daemon writes it (atomically, runtime/atomic_file.h).
//
// Every lens model (core/camera_model.h) goes to each format that has it. K = [[fx, skew, cx],
// [0, fy, cy], [0, 0, 1]]; d = CameraIntrinsics::Distortion(), OpenCV's order for the model:
// opencv5 k1 k2 p1 p2 k3 (5), rational .. k4 k5 k6 (8), thin_prism .. s1 s2 s3 s4 (12),
// fisheye k1 k2 k3 k4 (4, cv::fisheye's D).
//
//          opencv                 ros (distortion_model)     mrcal (lensmodel)
//  opencv5     cv::projectPoints  plumb_bob            (5)   LENSMODEL_OPENCV5  (9 intrinsics)
//  rational    cv::projectPoints  rational_polynomial  (8)   LENSMODEL_OPENCV8  (12)
//  thin_prism  cv::projectPoints  refused                    LENSMODEL_OPENCV12 (16)
//  fisheye     cv::fisheye        equidistant          (4)   refused
//
//  - opencv: what `calibd calibrate` writes next to result.json (and the daemon as its active
//    calibration.yaml), keys in this order: image_width, image_height, camera_matrix (K),
//    distortion_model (calibd's model name: opencv5 | rational | thin_prism | fisheye),
//    fisheye (1 for fisheye, whose K and D go to cv::fisheye's functions; 0 for the others,
//    whose go to cv::projectPoints, cv::undistort, ...), distortion_coefficients (1 x 5, 8, 12
//    or 4: d), avg_reprojection_error (the RMS, px), method. A file without distortion_model
//    (written before there were other models) is opencv5. OpenCV's pinhole functions read fx
//    fy cx cy from K and ignore K(0, 1), so a non-zero skew is written into K but only a
//    cv::fisheye reader that passes alpha = K(0, 1) / K(0, 0) uses it.
//  - ros: the camera_info YAML of camera_calibration_parsers: image_width, image_height,
//    camera_name, camera_matrix {rows: 3, cols: 3, data: K row-major}, distortion_model (see
//    the table; ROS's image_geometry reads plumb_bob and rational_polynomial with
//    cv::projectPoints's formula and equidistant with cv::fisheye's), distortion_coefficients
//    {rows: 1, cols: 5, 8 or 4, data: d}, rectification_matrix identity, projection_matrix
//    {rows: 3, cols: 4, data: [K | 0]} (a monocular camera: no rectification, so P is K with a
//    zero fourth column, as ROS's own calibrator writes it). ROS has no distortion model for
//    OpenCV's thin prism terms: thin_prism is refused (export it as opencv or mrcal, or
//    calibrate with rational for ROS). A non-zero skew is written into K and P as it is; most
//    ROS consumers assume it is 0.
//  - mrcal: a .cameramodel (a Python dict literal) with lensmodel LENSMODEL_OPENCV5, 8 or 12,
//    intrinsics [fx, fy, cx, cy, d...] (mrcal's OpenCV models are cv::projectPoints's, with
//    its distortion vector after fx fy cx cy), extrinsics rt_fromref = identity
//    [0, 0, 0, 0, 0, 0], imagersize [width, height]. mrcal has no Kannala-Brandt model, so
//    fisheye is refused (calibrate with rational or thin_prism for mrcal); mrcal's OpenCV
//    models have no skew term, so a calibration with skew != 0 is refused rather than
//    silently changed.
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
  CameraIntrinsics intrinsics;  // of any model (intrinsics.model)
  double rms_px = 0.0;          // avg_reprojection_error in the OpenCV file
  std::string method;           // e.g. "hybrid"
};

// The fields above from a parsed result document (core/calibration_document.h, which has
// already rejected unusable, malformed and non-finite documents), its lens model included.
ExportCalibration ExportCalibrationFromDocument(const CalibrationDocument& document);

// The name `format` gives the lens model in its file (opencv: its distortion_model key,
// calibd's name; ros: its distortion_model; mrcal: its lensmodel), or nullptr when the format
// has no such model (thin_prism in ros, fisheye in mrcal).
const char* ExportedModelName(ExportFormat format, LensModel model);

// OpenCV FileStorage YAML (cv::FileStorage in memory), the same fields as calibrate's YAML.
// Every model.
std::string ToOpenCvYaml(const ExportCalibration& calibration);

// ROS camera_info YAML. `camera_name` must be non-empty and use only letters, digits and
// "_ - . /" (ROS names; also keeps the YAML scalar unquoted and safe); false with *error
// otherwise, and for thin_prism (no ROS distortion model), *error naming the model and what
// to do instead.
bool ToRosCameraInfoYaml(const ExportCalibration& calibration, const std::string& camera_name,
                         std::string* yaml, std::string* error);

// mrcal .cameramodel, LENSMODEL_OPENCV5, 8 or 12. False with *error for fisheye (no mrcal
// model; *error names the models to calibrate instead) and when skew != 0.
bool ToMrcalCameraModel(const ExportCalibration& calibration, std::string* model,
                        std::string* error);

// Dispatches on `format` (camera_name is used by kRos only).
bool ExportCalibrationAs(const ExportCalibration& calibration, ExportFormat format,
                         const std::string& camera_name, std::string* text, std::string* error);

}  // namespace calibd
