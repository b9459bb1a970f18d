// How far apart two camera models are, the way mrcal compares models
// (mrcal-show-projection-diff): unproject a grid of pixels with model A, rotate the rays by
// the rotation that best aligns the two models' camera coordinate systems (a calibration
// cannot tell a small rotation of the camera from a shift of the principal point, so it is
// absorbed), project with model B, and measure the pixel distance to where the grid started.
#pragma once

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/camera_model.h"

namespace calibd {

struct ProjectionDifference {
  double rms_px = 0.0;
  double max_px = 0.0;
  int num_points = 0;  // grid pixels compared (both models unproject them)
  Eigen::Matrix3d b_from_a = Eigen::Matrix3d::Identity();  // the absorbed rotation
};

// Compares a and b over a grid_cols x grid_rows grid spanning the whole image (corners
// included). With fit_rotation = false the camera coordinate systems are taken as equal.
ProjectionDifference CompareProjections(const CameraIntrinsics& a, const CameraIntrinsics& b,
                                        ImageSize size, int grid_cols = 32, int grid_rows = 24,
                                        bool fit_rotation = true);

}  // namespace calibd
