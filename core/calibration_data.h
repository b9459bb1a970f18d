// What a calibration is fitted to: the board's corners seen in a set of views.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/board.h"
#include "core/camera_model.h"
#include "core/charuco_board.h"

namespace calibd {

// One view of the board: the board points observed and where they were seen. A view may hold
// any subset of the board's corners in any order (a ChArUco view running out of the image, or
// partly covered); every method works on the points it has.
struct CalibrationView {
  std::string name;                         // e.g. the image file name
  std::vector<Eigen::Vector3d> p_in_board;  // mm, z = 0
  std::vector<Eigen::Vector2d> corners_px;  // observed, same order as p_in_board
  // The board corner each point is, same order: id = row * board.cols + col (for a ChArUco
  // board, OpenCV's corner id row * (squares_x - 1) + col; the same number). Empty: the
  // chessboard's canonical order, point k is corner k (a whole-board view).
  std::vector<int> corner_ids;
  int NumPoints() const { return static_cast<int>(p_in_board.size()); }
  // The board corner id of point k.
  int CornerId(int k) const { return corner_ids.empty() ? k : corner_ids[k]; }
  // Why the view cannot give a pose, empty when it can: fewer than 4 points ("3 corners: at
  // least 4 are needed for a pose"), or every board point on one line ("its 11 corners lie on
  // one line of the board: no pose"; a partial view of one row or column of a board).
  std::string DegenerateReason() const;
  // Holds every corner of a board of `num_corners` corners.
  bool IsWholeBoard(int num_corners) const { return NumPoints() == num_corners; }
};

struct CalibrationData {
  ImageSize image_size;
  // The board's corners. For a ChArUco target, charuco->ChessboardEquivalent().
  BoardSpec board;
  // The whole target definition when it is a ChArUco board (its views then carry corner_ids);
  // empty for a chessboard.
  std::optional<CharucoBoardSpec> charuco;
  std::vector<CalibrationView> views;

  int NumPoints() const;
  // Every problem with the data, one line each, naming the view and the field; empty when
  // usable. Checks the board (and the ChArUco spec, which must match it), the image size, and
  // per view: as many points as corners (and corner_ids, when given), a pose
  // (CalibrationView::DegenerateReason), finite corners, ids in [0, board.NumCorners()) without
  // duplicates, each point at its id's position on the board.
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
  // A view holding every corner of `board`, in canonical order (corner_ids empty).
  static CalibrationView FullBoardView(const BoardSpec& board, std::string name,
                                       std::vector<Eigen::Vector2d> corners_px);
  // A view of the corners `corner_ids` of `board` (each in [0, board.NumCorners()): a
  // programmer error otherwise) seen at `corners_px` (same length), ids kept.
  static CalibrationView PartialView(const BoardSpec& board, std::string name,
                                     std::vector<int> corner_ids,
                                     std::vector<Eigen::Vector2d> corners_px);
};

}  // namespace calibd
