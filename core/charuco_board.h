// The ChArUco target: a chessboard whose white squares carry ArUco markers, so every corner
// has an id and a view that shows only part of the board (or a partly covered one) still says
// which corners it sees.
//
// Layout (OpenCV 4.6's, the only one read; see the README's ChArUco section):
//  - squares_x x squares_y squares of side square_mm; square (i, j) is column i from the left
//    and row j from the top, as printed. Square (0, 0), top-left, is BLACK, whatever the
//    parity of squares_y, and colours alternate: (i + j) even is black.
//  - Every white square holds one marker of side marker_mm, centred in it; markers are numbered
//    0, 1, 2, ... in row-major order over the white squares (marker 0 in square (1, 0)), and
//    marker k is the dictionary's marker k. A marker is (bits + 2)^2 cells: the dictionary's
//    bits inside a one-cell black border.
//  - OpenCV before 4.6 (and 4.7+ with setLegacyPattern(true), and calib.io's stock boards)
//    draw boards with an EVEN squares_y differently: their top-left square is white and holds
//    marker 0. OpenCV 4.6 cannot read those, so neither does calibd: layout = "legacy" is
//    refused for an even squares_y (for an odd squares_y both layouts are the same board).
//
// Board coordinate system (ARCHITECTURE.md): origin at inner corner 0, the inner corner at the
// bottom-right of square (0, 0); x along a row (to the right as printed), y down a column,
// z = 0 on the board, mm. So square (i, j) spans x in [(i - 1) s, i s], y in [(j - 1) s, j s].
// Inner corners: (squares_x - 1) x (squares_y - 1), id = row * (squares_x - 1) + column
// (OpenCV's ChArUco corner numbering), corner id at (column * s, row * s). With the markers
// left out, the board is calibd's chessboard BoardSpec{squares_x - 1, squares_y - 1, s}
// (ChessboardEquivalent()): the same corners, the same square colours.
#pragma once

#include <array>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/board.h"
#include "core/internal/fields.h"

namespace calibd {

// One of OpenCV 4.6's predefined ArUco dictionaries.
struct ArucoDictionaryInfo {
  const char* name;  // OpenCV's enum name, e.g. "DICT_5X5_1000"
  int opencv_id;     // cv::aruco::PREDEFINED_DICTIONARY_NAME
  int marker_bits;   // bits per marker side (4 for DICT_4X4_*, 6 for APRILTAG_36h11)
  int num_markers;   // markers in the dictionary
};
// Every dictionary OpenCV 4.6 predefines, in its enum's order.
const std::vector<ArucoDictionaryInfo>& ArucoDictionaries();
// The dictionary called `name` (exact, case-sensitive), or nullptr.
const ArucoDictionaryInfo* FindArucoDictionary(const std::string& name);

struct CharucoBoardSpec {
  // Squares along a row / down a column, each >= 3 (so that there are at least 2 x 2 inner
  // corners), <= 100.
  int squares_x = 12;
  int squares_y = 9;
  double square_mm = 30.0;  // side of a square, mm, > 0
  // Side of a marker, mm, in (0, square_mm); the white rim around a marker, (square_mm -
  // marker_mm) / 2, keeps the corner refiner's window clear of the marker, so leave a few mm.
  double marker_mm = 22.0;
  std::string dictionary = "DICT_5X5_1000";  // an ArucoDictionaries() name
  // "opencv_4.6" (default) or "legacy" (pre-4.6); "legacy" is accepted only for an odd
  // squares_y, where it is the same board (see the header comment).
  std::string layout = "opencv_4.6";

  int NumCorners() const { return (squares_x - 1) * (squares_y - 1); }
  int CornerCols() const { return squares_x - 1; }
  int CornerRows() const { return squares_y - 1; }
  // Markers on the board: the white squares, floor(squares_x * squares_y / 2).
  int NumMarkers() const { return squares_x * squares_y / 2; }
  // Every violated rule, one line each, naming the field, the value and the rule
  // ("board.marker_mm = 30: must be < board.square_mm = 30"); empty when valid.
  std::vector<std::string> Validate() const;

  // The chessboard of the same inner corners (cols = squares_x - 1, rows = squares_y - 1).
  BoardSpec ChessboardEquivalent() const;
  // Inner corner positions in board coordinates, index = corner id.
  std::vector<Eigen::Vector3d> CornersInBoard() const;
  // Square (i, j) of marker `id` (0 <= id < NumMarkers()).
  Eigen::Vector2i MarkerSquare(int id) const;
  // The marker id in square (i, j), or -1 for a black square (or one off the board).
  int MarkerAt(int i, int j) const;
  // Marker `id`'s corners in board coordinates (z = 0), OpenCV's order: top-left, top-right,
  // bottom-right, bottom-left as printed (clockwise as seen from the printed side).
  std::array<Eigen::Vector2d, 4> MarkerCornersInBoard(int id) const;
  // The two markers whose squares touch inner corner `corner_id` (diagonally opposite).
  std::array<int, 2> MarkersAtCorner(int corner_id) const;
  // Marker `id`'s cells, row-major from its top-left, (bits + 2)^2 of them, 1 = black: the
  // one-cell black border and the dictionary's bits. Empty when the dictionary is unknown.
  std::vector<unsigned char> MarkerCells(int id) const;
  int MarkerBits() const;  // bits per side of the dictionary, 0 when unknown

  // Parses "XxY" squares, e.g. "12x9". Returns false and sets *error on malformed text.
  static bool ParseSquares(const std::string& text, int* squares_x, int* squares_y,
                           std::string* error);
  // e.g. "charuco 12x9 squares of 30 mm, markers 22 mm, DICT_5X5_1000 (OpenCV 4.6 layout)".
  std::string Describe() const;
};
CALIBD_FIELDS(CharucoBoardSpec, squares_x, squares_y, square_mm, marker_mm, dictionary, layout)

}  // namespace calibd
