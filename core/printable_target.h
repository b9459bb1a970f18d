// A printable calibration target at exact scale: the board (a chessboard, or a ChArUco board
// in OpenCV 4.6's layout, core/charuco_board.h) on a page, its full definition printed in the
// margin below it and a 100 mm scale bar to check the printer. `calibd target` writes it as
// SVG, PDF or PNG; this header makes the page and its three forms (as bytes or an image; core
// writes no files).
//
// Page coordinates: mm, origin at the page's top-left corner, x to the right, y down. The
// board's outer top-left corner sits at board_origin_mm; square (i, j) spans
// [origin + (i, j) s, origin + (i + 1, j + 1) s]; square (0, 0) is black for both kinds (the
// chessboard's inner corner 0 is then the bottom-right corner of square (0, 0), as calibd's
// detector numbers it; a ChArUco board's corner id 0 too).
// Layout: the board centred horizontally, kEdgeMarginMm from the top; below it the scale bar
// (100 mm x 2.5 mm, ticks every 10 mm) and four lines of text (the definition, the calibd
// options that name the board, the layout, how to print); kEdgeMarginMm under them. A board
// that does not fit is refused, with the largest square size that would.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "core/board.h"
#include "core/charuco_board.h"

namespace calibd {

struct TargetRect {
  double x_mm, y_mm, width_mm, height_mm;  // black, page coordinates
};
struct TargetText {
  double x_mm, baseline_mm;  // left end of the baseline
  double size_mm;            // font size (em), mm
  std::string text;          // printable ASCII
};

struct TargetPage {
  double width_mm = 0.0, height_mm = 0.0;
  std::string paper;                // as asked: "A4 landscape", "300x200 mm", ...
  Eigen::Vector2d board_origin_mm;  // the board's outer top-left corner
  double square_mm = 0.0;
  double scale_bar_x_mm = 0.0, scale_bar_y_mm = 0.0;  // the 100 mm bar's top-left corner
  std::vector<TargetRect> rects;  // disjoint; the board's black squares, marker cells, bar
  std::vector<TargetText> texts;
  std::string description;  // the board's definition, the first printed line
};

inline constexpr double kEdgeMarginMm = 10.0;
inline constexpr double kScaleBarMm = 100.0;

// Paper sizes by name (portrait, mm): "A4" 210 x 297, "A3" 297 x 420, "letter" 215.9 x 279.4.
// Also "WxH" in mm (e.g. "300x200", decimals allowed, each in [50, 5000]). A named paper is
// turned to landscape when the board fits only that way (or fits better: wider than tall); a
// size in mm is used as given. Returns false and sets *error on an unknown name or bad size.
bool ParsePaper(const std::string& text, double* width_mm, double* height_mm, bool* named,
                std::string* error);

// The page for a chessboard (BoardSpec's cols x rows inner corners: (cols + 1) x (rows + 1)
// squares) or a ChArUco board. Returns false and sets *error (naming the board's size, the
// room it needs and the paper's) when the board does not fit; the board must be valid.
bool MakeChessboardPage(const BoardSpec& board, const std::string& paper, TargetPage* page,
                        std::string* error);
bool MakeCharucoPage(const CharucoBoardSpec& board, const std::string& paper, TargetPage* page,
                     std::string* error);

// The page as an SVG document (width and height in mm, viewBox in mm: exact scale).
std::string TargetPageSvg(const TargetPage& page);
// The page as a PDF 1.4 document (one page, MediaBox in points = mm * 72 / 25.4, the squares as
// filled rectangles, the text in Helvetica; uncompressed).
std::string TargetPagePdf(const TargetPage& page);
// The page rasterized at `dpi` (CV_8UC1, 255 = white): each pixel's value is exactly the white
// fraction of its area (pixel (u, v) covers page [u, u + 1) x [v, v + 1) / (dpi / 25.4) mm, so
// its centre, ARCHITECTURE.md's (u, v), is page ((u + 0.5), (v + 0.5)) / (dpi / 25.4) mm); the
// text drawn with OpenCV's Hershey font. dpi in [50, 1200].
cv::Mat TargetPageRaster(const TargetPage& page, double dpi);

}  // namespace calibd
