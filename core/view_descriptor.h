// The pose descriptor of a board view, as the capture scheduler compares views: where the
// board is in the image, how big it looks and how it is turned (core/capture_scheduler.h,
// step 5), and the four tilt directions readiness asks for.
#pragma once

#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/board.h"
#include "core/camera_model.h"

namespace calibd {

// Where a view is and how it is turned.
struct ViewDescriptor {
  double center_u = 0.0;    // board centre, fraction of the image width, [0, 1]
  double center_v = 0.0;    // board centre, fraction of the image height, [0, 1]
  double size = 0.0;        // sqrt(board area in the image / image area), (0, 1]
  double tilt_x_deg = 0.0;  // about the image's vertical axis; + = right side away
  double tilt_y_deg = 0.0;  // about the image's horizontal axis; + = bottom side away
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(ViewDescriptor, center_u, center_v, size, tilt_x_deg, tilt_y_deg)

// The descriptor of `corners_px` in an image of `image_size`: centre and size from the
// corners, tilt from the homography of board corners to normalized image coordinates of a
// pinhole camera of focal length `focal_px` (<= 0: the image width) centred in the image.
// `corner_ids` empty: corners_px is every corner of `board` in canonical order. Otherwise
// corners_px[k] is corner corner_ids[k] (a partial view, e.g. ChArUco running out of the
// image or partly covered): the homography of those corners' board points to their pixels
// places every corner of the board, and the descriptor is that whole board's, so a pose has
// one descriptor however much of the board is seen (the centre may then lie outside the image:
// it is clamped to [0, 1]; the size may exceed 1). A descriptor of zeros when the corners are
// not the board's (a count that does not match, an id out of range, fewer than 4 corners or
// a degenerate homography for a partial view); zero tilt when the homography is degenerate.
ViewDescriptor DescribeView(const BoardSpec& board, const ImageSize& image_size, double focal_px,
                            const std::vector<Eigen::Vector2d>& corners_px,
                            const std::vector<int>& corner_ids = {});

// The side of the board turned away from the camera: name, the descriptor's axis (0 =
// tilt_x_deg, 1 = tilt_y_deg), its sign, and the operator's instruction.
struct TiltDirection {
  const char* name;
  int axis;
  double sign;
  const char* advice;
};
inline constexpr TiltDirection kTiltDirections[] = {
    {"left_away", 0, -1.0, "turn the board so its left side is farther from the camera"},
    {"right_away", 0, +1.0, "turn the board so its right side is farther from the camera"},
    {"top_away", 1, -1.0, "tip the board so its top is farther from the camera"},
    {"bottom_away", 1, +1.0, "tip the board so its bottom is farther from the camera"},
};
// The view's tilt towards `t`, deg (negative when turned the other way).
inline double TiltAlong(const ViewDescriptor& d, const TiltDirection& t) {
  return t.sign * (t.axis == 0 ? d.tilt_x_deg : d.tilt_y_deg);
}

}  // namespace calibd
