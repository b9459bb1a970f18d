#include "core/charuco_board.h"

#include <charconv>
#include <cmath>
#include <cstdio>

#include <opencv2/aruco/dictionary.hpp>

namespace calibd {
namespace {

std::string Num(double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%g", v);
  return buf;
}

}  // namespace

const std::vector<ArucoDictionaryInfo>& ArucoDictionaries() {
  // OpenCV 4.6's PREDEFINED_DICTIONARY_NAME, in order (tests/core/charuco_board_test.cpp
  // checks the sizes against cv::aruco's own tables).
  static const std::vector<ArucoDictionaryInfo> kDictionaries = {
      {"DICT_4X4_50", 0, 4, 50},
      {"DICT_4X4_100", 1, 4, 100},
      {"DICT_4X4_250", 2, 4, 250},
      {"DICT_4X4_1000", 3, 4, 1000},
      {"DICT_5X5_50", 4, 5, 50},
      {"DICT_5X5_100", 5, 5, 100},
      {"DICT_5X5_250", 6, 5, 250},
      {"DICT_5X5_1000", 7, 5, 1000},
      {"DICT_6X6_50", 8, 6, 50},
      {"DICT_6X6_100", 9, 6, 100},
      {"DICT_6X6_250", 10, 6, 250},
      {"DICT_6X6_1000", 11, 6, 1000},
      {"DICT_7X7_50", 12, 7, 50},
      {"DICT_7X7_100", 13, 7, 100},
      {"DICT_7X7_250", 14, 7, 250},
      {"DICT_7X7_1000", 15, 7, 1000},
      {"DICT_ARUCO_ORIGINAL", 16, 5, 1024},
      {"DICT_APRILTAG_16h5", 17, 4, 30},
      {"DICT_APRILTAG_25h9", 18, 5, 35},
      {"DICT_APRILTAG_36h10", 19, 6, 2320},
      {"DICT_APRILTAG_36h11", 20, 6, 587},
  };
  return kDictionaries;
}

const ArucoDictionaryInfo* FindArucoDictionary(const std::string& name) {
  for (const ArucoDictionaryInfo& d : ArucoDictionaries()) {
    if (name == d.name) return &d;
  }
  return nullptr;
}

std::vector<std::string> CharucoBoardSpec::Validate() const {
  std::vector<std::string> e;
  if (squares_x < 3 || squares_x > 100) {
    e.push_back("board.squares_x = " + std::to_string(squares_x) + ": must be in [3, 100]");
  }
  if (squares_y < 3 || squares_y > 100) {
    e.push_back("board.squares_y = " + std::to_string(squares_y) + ": must be in [3, 100]");
  }
  const bool square_ok = square_mm > 0.0 && std::isfinite(square_mm);
  if (!square_ok) e.push_back("board.square_mm = " + Num(square_mm) + ": must be > 0");
  if (!(marker_mm > 0.0) || !std::isfinite(marker_mm)) {
    e.push_back("board.marker_mm = " + Num(marker_mm) + ": must be > 0");
  } else if (square_ok && !(marker_mm < square_mm)) {
    e.push_back("board.marker_mm = " + Num(marker_mm) + ": must be < board.square_mm = " +
                Num(square_mm) + " (a marker sits inside a white square)");
  }
  const ArucoDictionaryInfo* dict = FindArucoDictionary(dictionary);
  if (dict == nullptr) {
    std::string names;
    for (const ArucoDictionaryInfo& d : ArucoDictionaries()) {
      names += names.empty() ? "" : ", ";
      names += d.name;
    }
    e.push_back("board.dictionary = \"" + dictionary + "\": unknown; one of " + names);
  } else if (squares_x >= 3 && squares_y >= 3 && NumMarkers() > dict->num_markers) {
    e.push_back("board.dictionary = " + dictionary + " has " + std::to_string(dict->num_markers) +
                " markers: a " + std::to_string(squares_x) + "x" + std::to_string(squares_y) +
                " board needs " + std::to_string(NumMarkers()) +
                "; use a larger dictionary or fewer squares");
  }
  if (layout != "opencv_4.6" && layout != "legacy") {
    e.push_back("board.layout = \"" + layout + "\": must be \"opencv_4.6\" or \"legacy\"");
  } else if (layout == "legacy" && squares_y % 2 == 0) {
    e.push_back("board.layout = legacy with board.squares_y = " + std::to_string(squares_y) +
                " (even): OpenCV 4.6 does not read the pre-4.6 layout of a board with an even "
                "number of rows (white top-left square holding marker 0, as OpenCV <= 4.5 and "
                "calib.io print it); print the board with `calibd target` (OpenCV 4.6 layout) or "
                "use an odd number of rows, where both layouts are the same");
  }
  return e;
}

BoardSpec CharucoBoardSpec::ChessboardEquivalent() const {
  BoardSpec b;
  b.cols = squares_x - 1;
  b.rows = squares_y - 1;
  b.square_mm = square_mm;
  return b;
}

std::vector<Eigen::Vector3d> CharucoBoardSpec::CornersInBoard() const {
  return ChessboardEquivalent().CornersInBoard();
}

Eigen::Vector2i CharucoBoardSpec::MarkerSquare(int id) const {
  // Row j holds the white squares i with (i + j) odd: squares_x / 2 of them, or one more when
  // squares_x is odd and the row starts with a white square (j odd).
  int first = 0;
  for (int j = 0; j < squares_y; ++j) {
    const int in_row = (squares_x + (j % 2)) / 2;
    if (id < first + in_row) {
      const int k = id - first;
      return {2 * k + (j % 2 == 0 ? 1 : 0), j};
    }
    first += in_row;
  }
  return {-1, -1};
}

int CharucoBoardSpec::MarkerAt(int i, int j) const {
  if (i < 0 || j < 0 || i >= squares_x || j >= squares_y || (i + j) % 2 == 0) return -1;
  int first = 0;
  for (int r = 0; r < j; ++r) first += (squares_x + (r % 2)) / 2;
  return first + i / 2;
}

std::array<Eigen::Vector2d, 4> CharucoBoardSpec::MarkerCornersInBoard(int id) const {
  const Eigen::Vector2i sq = MarkerSquare(id);
  const double inset = (square_mm - marker_mm) / 2.0;
  const double x0 = (sq.x() - 1) * square_mm + inset, y0 = (sq.y() - 1) * square_mm + inset;
  return {Eigen::Vector2d(x0, y0), Eigen::Vector2d(x0 + marker_mm, y0),
          Eigen::Vector2d(x0 + marker_mm, y0 + marker_mm), Eigen::Vector2d(x0, y0 + marker_mm)};
}

std::array<int, 2> CharucoBoardSpec::MarkersAtCorner(int corner_id) const {
  const int cols = CornerCols();
  const int col = corner_id % cols, row = corner_id / cols;
  // The corner touches squares (col .. col + 1, row .. row + 1); two of them are white.
  std::array<int, 2> out = {-1, -1};
  int n = 0;
  for (int dj = 0; dj <= 1; ++dj) {
    for (int di = 0; di <= 1; ++di) {
      const int m = MarkerAt(col + di, row + dj);
      if (m >= 0 && n < 2) out[n++] = m;
    }
  }
  return out;
}

int CharucoBoardSpec::MarkerBits() const {
  const ArucoDictionaryInfo* d = FindArucoDictionary(dictionary);
  return d ? d->marker_bits : 0;
}

std::vector<unsigned char> CharucoBoardSpec::MarkerCells(int id) const {
  const ArucoDictionaryInfo* d = FindArucoDictionary(dictionary);
  if (d == nullptr || id < 0 || id >= d->num_markers) return {};
  const cv::Ptr<cv::aruco::Dictionary> dict = cv::aruco::getPredefinedDictionary(d->opencv_id);
  const int n = d->marker_bits + 2;
  cv::Mat cells;
  dict->drawMarker(id, n, cells, 1);  // one pixel per cell: 0 = black, 255 = white
  std::vector<unsigned char> out(static_cast<size_t>(n) * n);
  for (int r = 0; r < n; ++r) {
    for (int c = 0; c < n; ++c) out[static_cast<size_t>(r) * n + c] = cells.at<uchar>(r, c) < 128;
  }
  return out;
}

bool CharucoBoardSpec::ParseSquares(const std::string& text, int* squares_x, int* squares_y,
                                    std::string* error) {
  const auto x = text.find('x');
  auto parse = [](const std::string& s, int* out) {
    if (s.empty()) return false;
    const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), *out);
    return ec == std::errc() && ptr == s.data() + s.size();
  };
  if (x == std::string::npos || !parse(text.substr(0, x), squares_x) ||
      !parse(text.substr(x + 1), squares_y) || *squares_x < 3 || *squares_y < 3 ||
      *squares_x > 100 || *squares_y > 100) {
    *error =
        "squares '" + text + "' is malformed: expected XxY squares, each in [3, 100], e.g. 12x9";
    return false;
  }
  return true;
}

std::string CharucoBoardSpec::Describe() const {
  return "charuco " + std::to_string(squares_x) + "x" + std::to_string(squares_y) + " squares of " +
         Num(square_mm) + " mm, markers " + Num(marker_mm) + " mm, " + dictionary + " (" +
         (layout == "legacy" ? "legacy" : "OpenCV 4.6") + " layout)";
}

}  // namespace calibd
