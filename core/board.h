// The calibration target: a chessboard described by its inner corners.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/internal/fields.h"

namespace calibd {

// A chessboard with `cols` x `rows` inner corners (the seed paper's board is 11 x 8, 30 mm).
// Board coordinate system: origin at corner 0, x along a row (increasing column index),
// y along a column (increasing row index), z = 0 on the board plane, all in mm.
// Canonical corner order: row-major, index = row * cols + col, so corner i sits at
// (col * square_mm, row * square_mm, 0).
struct BoardSpec {
  int cols = 11;            // inner corners per row, >= 3
  int rows = 8;             // inner corners per column, >= 3
  double square_mm = 30.0;  // side of one square, mm, > 0

  int NumCorners() const { return cols * rows; }
  // Every violated rule, one line each ("board.cols = 2: must be >= 3"); empty when valid.
  std::vector<std::string> Validate() const;
  std::vector<Eigen::Vector3d> CornersInBoard() const;
  // Parses "COLSxROWS", e.g. "11x8". Returns false and sets *error on malformed text.
  static bool ParseSize(const std::string& text, int* cols, int* rows, std::string* error);
};
CALIBD_FIELDS(BoardSpec, cols, rows, square_mm)

}  // namespace calibd
