// Zhang's method (Z. Zhang, "A flexible new technique for camera calibration", PAMI 2000):
// the closed-form start every calibration here begins from.
//
// 1. A homography board -> image per view (cv::findHomography, least squares + LM).
// 2. The image of the absolute conic B = K^-T K^-1 from the homographies' orthonormality
//    constraints, solved by SVD; K from B (Zhang's appendix B).
// 3. Each view's pose from K^-1 H, with the rotation made orthonormal (SVD).
// 4. A joint LM refinement of the pinhole part (fx fy [skew] cx cy) and the poses with the
//    distortion held at zero: Zhang's "maximum likelihood" step, without distortion.
//
// With 2 views skew is fixed at 0; with 1 view the principal point is fixed at the image
// centre and fx = fy is assumed.
#pragma once

#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/calibration_data.h"
#include "core/camera_model.h"

namespace calibd {

struct ZhangOptions {
  // Estimate the skew (needs >= 3 views); otherwise skew = 0.
  bool estimate_skew = false;
  // Run step 4 (pinhole LM refinement). Without it the result is the bare closed form.
  bool refine = true;
  std::vector<std::string> Validate() const { return {}; }
};

struct ZhangResult {
  bool ok = false;
  std::string error;                 // why not, when !ok
  CameraIntrinsics intrinsics;       // distortion is zero
  std::vector<Pose> poses;           // one per view
  double sse_px2 = 0.0;              // of the returned estimate
  double closed_form_sse_px2 = 0.0;  // before step 4
};

ZhangResult ZhangInitialEstimate(const CalibrationData& data, const ZhangOptions& options);

// The start for the fisheye model (LensModel::kFisheye), where Zhang's homographies do not
// hold (a fisheye view of a board is no homography of it). The principal point at the image
// centre and fx = fy = f, the equidistant model (k1..k4 = 0); f is scanned over a geometric
// grid so that the image's half diagonal lies 1/8 to 2 rad from the axis (cv::fisheye's own start
// takes f = max(width, height) / pi, one point of the grid): for each f every view's pose by
// cv::solvePnP on the corners made pinhole (x = tan(theta_d) direction, corners at or beyond 90
// degrees left out), the f with the least SSE through the equidistant projection kept. Then
// step 4 as Zhang's: LM of fx fy cx cy [skew] and the poses with the distortion at zero.
ZhangResult FisheyeInitialEstimate(const CalibrationData& data, const ZhangOptions& options);

}  // namespace calibd
