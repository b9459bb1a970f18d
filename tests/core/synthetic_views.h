// Test support: corner observations projected from a known camera (no image rendering), for
// tests of the estimation code that must run in milliseconds.
#pragma once

#include <algorithm>
#include <random>
#include <vector>

#include "core/calibration_data.h"
#include "core/camera_model.h"
#include "tools/render/board_renderer.h"

namespace calibd::testing {

// The seed paper's final Table 1 camera (Wang & Hu 2018), AVT Manta G-201, 1624x1234.
inline CameraIntrinsics SeedCamera() { return MantaG201Camera(); }
inline ImageSize MantaSize() { return MantaG201ImageSize(); }

// `num_views` poses of an 11x8, 30 mm board: tilted up to ~40 deg in varied directions, at
// 650-1100 mm, spread over the image; every corner inside the image with a 20 px margin.
inline std::vector<Pose> SyntheticPoses(const CameraIntrinsics& camera, ImageSize size,
                                        const BoardSpec& board, int num_views, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<Pose> poses;
  const auto corners = board.CornersInBoard();
  const Eigen::Vector3d centre((board.cols - 1) * board.square_mm / 2,
                               (board.rows - 1) * board.square_mm / 2, 0);
  int attempts = 0;
  while (static_cast<int>(poses.size()) < num_views && attempts++ < 100000) {
    const double tilt = 0.7 * std::abs(u(rng));  // up to 40 deg
    const double dir = 3.14159265 * u(rng);
    const Eigen::Vector3d axis(std::cos(dir), std::sin(dir), 0);
    const Eigen::Matrix3d r = RotationFromAngleAxis(axis * tilt) *
                              RotationFromAngleAxis(Eigen::Vector3d(0, 0, 0.3 * u(rng)));
    const double z = 875 + 225 * u(rng);
    const Eigen::Vector3d target(0.45 * u(rng) * z * size.width / camera.fx_px,
                                 0.45 * u(rng) * z * size.height / camera.fy_px, z);
    Pose p;
    p.rvec = AngleAxisFromRotation(r);
    p.tvec_mm = target - r * centre;
    bool inside = true;
    for (const auto& c : corners) {
      const Eigen::Vector2d uv = ProjectBoardPoint(camera, p, c);
      if (uv.x() < 20 || uv.y() < 20 || uv.x() > size.width - 21 || uv.y() > size.height - 21) {
        inside = false;
        break;
      }
    }
    if (inside) poses.push_back(p);
  }
  return poses;
}

// Observations of `poses` through `camera` with Gaussian corner noise (px, per coordinate).
inline CalibrationData SyntheticData(const CameraIntrinsics& camera, ImageSize size,
                                     const BoardSpec& board, const std::vector<Pose>& poses,
                                     double noise_px, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0.0, noise_px);
  CalibrationData data;
  data.image_size = size;
  data.board = board;
  for (size_t i = 0; i < poses.size(); ++i) {
    std::vector<Eigen::Vector2d> corners;
    for (const auto& c : board.CornersInBoard()) {
      corners.push_back(ProjectBoardPoint(camera, poses[i], c) + Eigen::Vector2d(n(rng), n(rng)));
    }
    data.views.push_back(
        CalibrationData::FullBoardView(board, "view" + std::to_string(i), std::move(corners)));
  }
  return data;
}

// `data` (views of charuco.ChessboardEquivalent() holding every corner) as ChArUco views that
// each hold only part of the board, in a shuffled order, with their corner ids: view i loses
// the corners within 2 + i % 4 squares of one of the board's corners (in turn), and every
// fifth view also its right half, as views running out of the image do.
inline CalibrationData AsPartialCharucoViews(CalibrationData data, const CharucoBoardSpec& charuco,
                                             unsigned seed) {
  std::mt19937 rng(seed);
  const BoardSpec board = charuco.ChessboardEquivalent();
  data.board = board;
  data.charuco = charuco;
  for (size_t i = 0; i < data.views.size(); ++i) {
    const CalibrationView whole = data.views[i];
    const int q = static_cast<int>(i % 4), cut = 2 + static_cast<int>(i % 4);
    std::vector<int> ids;
    for (int id = 0; id < board.NumCorners(); ++id) {
      const int r = id / board.cols, c = id % board.cols;
      const int dr = (q / 2 == 0) ? r : board.rows - 1 - r;
      const int dc = (q % 2 == 0) ? c : board.cols - 1 - c;
      if (dr + dc < cut) continue;
      if (i % 5 == 0 && c >= board.cols / 2) continue;
      ids.push_back(id);
    }
    std::shuffle(ids.begin(), ids.end(), rng);
    std::vector<Eigen::Vector2d> corners;
    for (int id : ids) corners.push_back(whole.corners_px[id]);
    data.views[i] =
        CalibrationData::PartialView(board, whole.name, std::move(ids), std::move(corners));
  }
  return data;
}

}  // namespace calibd::testing
