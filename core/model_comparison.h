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

// The same comparison reported over the whole image and over its outer ring: the grid pixels
// within ring_fraction of the image's width of its left or right edge, or of its height of its
// top or bottom edge, in (0, 0.5] (the default 0.1: the corners and edges, where distortion is
// largest and where only views that run out of the image put corners). The rotation is fitted
// once, over the whole grid, so both figures are of one alignment.
struct ProjectionDifferenceByRegion {
  ProjectionDifference whole;
  ProjectionDifference outer_ring;
};
ProjectionDifferenceByRegion CompareProjectionsByRegion(const CameraIntrinsics& a,
                                                        const CameraIntrinsics& b, ImageSize size,
                                                        double ring_fraction = 0.1,
                                                        int grid_cols = 64, int grid_rows = 48,
                                                        bool fit_rotation = true);

}  // namespace calibd
