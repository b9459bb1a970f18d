// What a calibration is fitted to: the board's corners seen in a set of views.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/board.h"
#include "core/camera_model.h"

namespace calibd {

// One view of the board: the board points observed and where they were seen.
struct CalibrationView {
  std::string name;                         // e.g. the image file name
  std::vector<Eigen::Vector3d> p_in_board;  // mm, z = 0
  std::vector<Eigen::Vector2d> corners_px;  // observed, same order as p_in_board
  int NumPoints() const { return static_cast<int>(p_in_board.size()); }
};

struct CalibrationData {
  ImageSize image_size;
  BoardSpec board;
  std::vector<CalibrationView> views;

  int NumPoints() const;
  // Every problem with the data, one line each; empty when usable.
  std::vector<std::string> Validate() const;
  // The same data with only the views at `indices` (each must be a valid index), in that
  // order; SelectViews does the same for a parallel per-view vector such as the poses.
  CalibrationData Subset(const std::vector<int>& indices) const;
  template <typename T>
  static std::vector<T> SelectViews(const std::vector<T>& per_view,
                                    const std::vector<int>& indices) {
    std::vector<T> out;
    out.reserve(indices.size());
    for (int i : indices) out.push_back(per_view[i]);
    return out;
  }
  // A view holding every corner of `board`, in canonical order.
  static CalibrationView FullBoardView(const BoardSpec& board, std::string name,
                                       std::vector<Eigen::Vector2d> corners_px);
};

}  // namespace calibd
