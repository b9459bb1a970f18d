#include "core/calibration_data.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>

#include <Eigen/Eigenvalues>

namespace calibd {

std::string CalibrationView::DegenerateReason() const {
  if (NumPoints() < 4) {
    return std::to_string(NumPoints()) + " corners: at least 4 are needed for a pose";
  }
  // The board points' spread across the line that fits them best (the smaller singular value
  // of the centred points): exactly 0 for one row, column or diagonal of a board.
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (const auto& p : p_in_board) mean += p.head<2>();
  mean /= NumPoints();
  Eigen::Matrix2d scatter = Eigen::Matrix2d::Zero();
  for (const auto& p : p_in_board) {
    const Eigen::Vector2d d = p.head<2>() - mean;
    scatter += d * d.transpose();
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(scatter);
  const double largest = eig.eigenvalues()(1), smallest = eig.eigenvalues()(0);
  if (!(smallest > 1e-12 * largest)) {
    return "its " + std::to_string(NumPoints()) + " corners lie on one line of the board: no pose";
  }
  return "";
}

int CalibrationData::NumPoints() const {
  int n = 0;
  for (const auto& v : views) n += v.NumPoints();
  return n;
}

std::vector<std::string> CalibrationData::Validate() const {
  // A ChArUco board's corners are checked as its own rules say (a 3 x N board has 2 columns of
  // corners, below a chessboard's 3).
  std::vector<std::string> errors = charuco ? std::vector<std::string>() : board.Validate();
  if (image_size.width <= 0 || image_size.height <= 0) {
    errors.push_back("image_size = " + std::to_string(image_size.width) + "x" +
                     std::to_string(image_size.height) + ": must be positive");
  }
  if (charuco) {
    for (const auto& e : charuco->Validate()) errors.push_back(e);
    const BoardSpec equivalent = charuco->ChessboardEquivalent();
    if (equivalent.cols != board.cols || equivalent.rows != board.rows ||
        equivalent.square_mm != board.square_mm) {
      errors.push_back("board = " + std::to_string(board.cols) + "x" + std::to_string(board.rows) +
                       " corners of " + std::to_string(board.square_mm) +
                       " mm: must be the ChArUco board's corners (" + charuco->Describe() + ")");
    }
  }
  if (views.empty()) errors.push_back("views: no views to calibrate from");
  const int num_corners = board.NumCorners();
  const std::vector<Eigen::Vector3d> corners = board.CornersInBoard();
  for (size_t i = 0; i < views.size(); ++i) {
    const auto& v = views[i];
    const std::string where = "views[" + std::to_string(i) + "] ('" + v.name + "')";
    if (v.p_in_board.size() != v.corners_px.size()) {
      errors.push_back(where + ": " + std::to_string(v.p_in_board.size()) + " board points but " +
                       std::to_string(v.corners_px.size()) + " corners");
      continue;
    }
    if (const std::string reason = v.DegenerateReason(); !reason.empty()) {
      errors.push_back(where + ": " + reason);
    }
    for (const auto& c : v.corners_px) {
      if (!c.allFinite()) {
        errors.push_back(where + ": a corner is not finite");
        break;
      }
    }
    if (v.corner_ids.empty()) {
      if (v.NumPoints() > num_corners) {
        errors.push_back(where + ": " + std::to_string(v.NumPoints()) +
                         " points without corner_ids: the board has " +
                         std::to_string(num_corners) + " corners");
      }
      continue;
    }
    if (v.corner_ids.size() != v.p_in_board.size()) {
      errors.push_back(where + ".corner_ids: " + std::to_string(v.corner_ids.size()) + " ids for " +
                       std::to_string(v.p_in_board.size()) + " points");
      continue;
    }
    std::vector<bool> seen(num_corners > 0 ? num_corners : 0, false);
    for (size_t k = 0; k < v.corner_ids.size(); ++k) {
      const int id = v.corner_ids[k];
      const std::string field =
          where + ".corner_ids[" + std::to_string(k) + "] = " + std::to_string(id);
      if (id < 0 || id >= num_corners) {
        errors.push_back(field + ": must be in [0, " + std::to_string(num_corners) + ")");
        break;
      }
      if (seen[id]) {
        errors.push_back(field + ": a duplicate (every corner at most once per view)");
        break;
      }
      seen[id] = true;
      if (!((v.p_in_board[k] - corners[id]).norm() <= 1e-6 * (1.0 + board.square_mm))) {
        errors.push_back(field + ": p_in_board[" + std::to_string(k) +
                         "] is not that corner's position on the board");
        break;
      }
    }
  }
  return errors;
}

CalibrationData CalibrationData::Subset(const std::vector<int>& indices) const {
  CalibrationData out;
  out.image_size = image_size;
  out.board = board;
  out.charuco = charuco;
  out.views = SelectViews(views, indices);
  return out;
}

CalibrationView CalibrationData::FullBoardView(const BoardSpec& board, std::string name,
                                               std::vector<Eigen::Vector2d> corners_px) {
  CalibrationView v;
  v.name = std::move(name);
  v.p_in_board = board.CornersInBoard();
  v.corners_px = std::move(corners_px);
  return v;
}

CalibrationView CalibrationData::PartialView(const BoardSpec& board, std::string name,
                                             std::vector<int> corner_ids,
                                             std::vector<Eigen::Vector2d> corners_px) {
  if (corner_ids.size() != corners_px.size()) {
    std::fprintf(stderr, "%s:%d: PartialView: %zu ids for %zu corners\n", __FILE__, __LINE__,
                 corner_ids.size(), corners_px.size());
    std::abort();
  }
  const std::vector<Eigen::Vector3d> corners = board.CornersInBoard();
  CalibrationView v;
  v.name = std::move(name);
  for (int id : corner_ids) {
    if (id < 0 || id >= board.NumCorners()) {
      std::fprintf(stderr, "%s:%d: PartialView: corner id %d not on the board\n", __FILE__,
                   __LINE__, id);
      std::abort();
    }
    v.p_in_board.push_back(corners[id]);
  }
  v.corner_ids = std::move(corner_ids);
  v.corners_px = std::move(corners_px);
  return v;
}

}  // namespace calibd
