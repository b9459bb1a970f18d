#include "core/view_descriptor.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Geometry>
#include <opencv2/calib3d.hpp>

namespace calibd {

namespace {

// Every corner of `board` where the homography of the corners `ids` (board points) to
// `corners` (px) places it; empty when it cannot be fitted.
std::vector<Eigen::Vector2d> WholeBoardFrom(const BoardSpec& board,
                                            const std::vector<Eigen::Vector2d>& corners,
                                            const std::vector<int>& ids) {
  if (ids.size() != corners.size() || ids.size() < 4) return {};
  const auto p_in_board = board.CornersInBoard();
  std::vector<cv::Point2d> src, dst;
  for (size_t k = 0; k < ids.size(); ++k) {
    if (ids[k] < 0 || ids[k] >= board.NumCorners()) return {};
    src.emplace_back(p_in_board[ids[k]].x(), p_in_board[ids[k]].y());
    dst.emplace_back(corners[k].x(), corners[k].y());
  }
  const cv::Mat hm = cv::findHomography(src, dst, 0);
  if (hm.empty()) return {};
  Eigen::Matrix3d h;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) h(r, c) = hm.at<double>(r, c);
  std::vector<Eigen::Vector2d> whole;
  whole.reserve(p_in_board.size());
  for (const auto& p : p_in_board) {
    const Eigen::Vector3d q = h * Eigen::Vector3d(p.x(), p.y(), 1.0);
    if (!(std::abs(q.z()) > 1e-12)) return {};
    whole.emplace_back(q.x() / q.z(), q.y() / q.z());
  }
  return whole;
}

}  // namespace

ViewDescriptor DescribeView(const BoardSpec& board, const ImageSize& image_size, double focal_px,
                            const std::vector<Eigen::Vector2d>& corners_px,
                            const std::vector<int>& corner_ids) {
  ViewDescriptor d;
  if (!corner_ids.empty()) {
    const std::vector<Eigen::Vector2d> whole = WholeBoardFrom(board, corners_px, corner_ids);
    if (whole.empty()) return d;
    return DescribeView(board, image_size, focal_px, whole);
  }
  const std::vector<Eigen::Vector2d>& corners = corners_px;
  if (static_cast<int>(corners.size()) != board.NumCorners()) return d;
  const double w = image_size.width, h = image_size.height;
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  for (const auto& c : corners) centre += c;
  centre /= static_cast<double>(corners.size());
  d.center_u = std::clamp((centre.x() + 0.5) / w, 0.0, 1.0);
  d.center_v = std::clamp((centre.y() + 0.5) / h, 0.0, 1.0);
  // Area of the quadrilateral of the four outer corners (shoelace).
  const int cols = board.cols, rows = board.rows;
  const Eigen::Vector2d q[4] = {corners[0], corners[cols - 1], corners[rows * cols - 1],
                                corners[(rows - 1) * cols]};
  double area = 0;
  for (int i = 0; i < 4; ++i) {
    const auto& a = q[i];
    const auto& b = q[(i + 1) % 4];
    area += a.x() * b.y() - b.x() * a.y();
  }
  d.size = std::sqrt(std::abs(area) / 2.0 / (w * h));

  // Tilt: the homography from board (mm) to normalized image coordinates of a nominal
  // pinhole camera is s [r1 r2 t]; the board normal r1 x r2 gives the tilt.
  const double f = focal_px > 0 ? focal_px : w;
  const double cx = (w - 1) / 2.0, cy = (h - 1) / 2.0;
  std::vector<cv::Point2d> src, dst;
  const auto p_in_board = board.CornersInBoard();
  src.reserve(corners.size());
  dst.reserve(corners.size());
  for (size_t i = 0; i < corners.size(); ++i) {
    src.emplace_back(p_in_board[i].x(), p_in_board[i].y());
    dst.emplace_back((corners[i].x() - cx) / f, (corners[i].y() - cy) / f);
  }
  const cv::Mat hm = cv::findHomography(src, dst, 0);
  if (hm.empty()) return d;
  Eigen::Vector3d h1(hm.at<double>(0, 0), hm.at<double>(1, 0), hm.at<double>(2, 0));
  Eigen::Vector3d h2(hm.at<double>(0, 1), hm.at<double>(1, 1), hm.at<double>(2, 1));
  Eigen::Vector3d h3(hm.at<double>(0, 2), hm.at<double>(1, 2), hm.at<double>(2, 2));
  if (h3.z() < 0) {  // the board is in front of the camera
    h1 = -h1;
    h2 = -h2;
  }
  Eigen::Vector3d n = h1.normalized().cross(h2.normalized());
  if (n.norm() < 1e-12) return d;
  n.normalize();
  d.tilt_x_deg = std::atan2(-n.x(), n.z()) * 180.0 / M_PI;
  d.tilt_y_deg = std::atan2(-n.y(), n.z()) * 180.0 / M_PI;
  return d;
}

}  // namespace calibd
