// Chessboard detection on full-resolution frames: coarse search on a reduced image, corner
// refinement at full resolution, canonical corner order, border rejection and a sharpness
// figure.
//
// Pipeline of DetectBoard:
//  1. Input: CV_8UC1, or CV_16UC1 scaled so that the frame's maximum maps to 255 (so 10-, 12-
//     and 16-bit data all work); any other type is rejected with kInvalidInput.
//  2. Coarse search: cv::findChessboardCorners (adaptive threshold, normalization and
//     CALIB_CB_FAST_CHECK) on the frame reduced by 2^level (cv::INTER_AREA, halving exactly
//     each time: an odd last row or column is dropped first), for level =
//     first_level .. last_level in turn until the board is found (small frames start finer,
//     see DetectorOptions::min_search_width_px). Full-resolution
//     findChessboardCorners takes seconds on an empty 1624 x 1234 frame; at half resolution
//     it takes a few ms.
//  3. Border check on the coarse corners (kTouchesBorder), then cv::cornerSubPix at full
//     resolution with a window adapted to the corner spacing, then the X-junction model fit
//     of core/corner_refiner.h. A corner whose fit fails keeps its cornerSubPix position; if
//     fewer than min_model_fraction of the corners fit, the view fails with
//     kRefinementFailed. The final corners are border-checked again.
//  4. Canonical order (BoardSpec: row-major, index = row * cols + col, corner 0 at the board
//     origin). OpenCV may return the grid starting at any corner. Three rules decide:
//     a) handedness: the board is seen from its printed side, so board x -> y turns the same
//        way as image u -> v (clockwise on screen). This removes the mirrored orders.
//     b) square colour: the square diagonally next to corner 0 inside the grid (between
//        corners 0, 1, cols and cols + 1) is BLACK (darker), as tools/render draws it. When
//        cols + rows is odd (e.g. 11 x 8) this fixes corner 0 uniquely.
//     c) image rule, for what colour cannot decide (cols + rows even, e.g. 9 x 7, where a
//        180-degree turn maps the colours onto themselves; and square boards): among the
//        orders left, take the one whose board x axis (corner 0 -> corner cols - 1) points
//        most to the right in the image (largest u component of its unit vector).
//     BoardDetection::orientation says which rule decided.
//  5. Sharpness (see BoardDetection::sharpness_per_px).
//
// Core has no threads: DetectBoard runs on the calling thread; detect several frames in
// parallel by calling it from several threads (it keeps no state).
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/board.h"
#include "core/corner_refiner.h"
#include "core/internal/enum_names.h"

namespace calibd {

struct DetectorOptions {
  // Pyramid levels searched, in order: the frame is reduced by 2^level (0 = full resolution,
  // 1 = half, 2 = quarter). 0 <= first_level <= last_level <= 4. The default searches half
  // resolution, then quarter (for boards so close that their squares are large).
  int first_level = 1;
  int last_level = 2;
  // Small frames are searched at a finer level: the search starts at the coarsest level
  // <= first_level whose reduced width is still >= min_search_width_px (so a 640 x 480 frame is
  // searched at full resolution, a 1624 x 1234 one at half), and coarser fallback levels
  // stop at 160 px wide. px, >= 0.
  int min_search_width_px = 600;
  // A detection with any corner closer than this to the image border is rejected
  // (kTouchesBorder), px at full resolution, >= 0. The margin keeps the outer squares and the
  // refiner's windows inside the image.
  double border_margin_px = 10.0;
  // Largest half-window of cv::cornerSubPix at full resolution, px, in [2, 20] (the window is
  // also limited to 30% of the local corner spacing).
  int subpix_half_window_px = 5;
  // The X-junction fit (core/corner_refiner.h).
  CornerRefinerOptions refiner;
  // Fraction of corners whose model fit must succeed, in [0, 1]; otherwise
  // kRefinementFailed.
  double min_model_fraction = 0.9;

  // Every violated rule, one line each, naming the field, its value and the rule
  // ("detector.first_level = 3: must be <= detector.last_level = 2").
  std::vector<std::string> Validate() const;
};

// JSON: every field by name; fields missing from the input keep their defaults.
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE_WITH_DEFAULT(DetectorOptions, first_level, last_level,
                                                min_search_width_px, border_margin_px,
                                                subpix_half_window_px, refiner, min_model_fraction)

enum class DetectionFailure {
  kNone,              // found: corners_px are the refined corners in canonical order
  kInvalidInput,      // bad image type, empty image, bad board or options: see `message`
  kNoBoard,           // no board at any pyramid level
  kTouchesBorder,     // a corner lies within border_margin_px of the border (corners_px set)
  kRefinementFailed,  // too few corners passed the model fit, or cornerSubPix ran away
};
inline constexpr internal::EnumName<DetectionFailure> kDetectionFailureNames[] = {
    {DetectionFailure::kNone, "none"},
    {DetectionFailure::kInvalidInput, "invalid_input"},
    {DetectionFailure::kNoBoard, "no_board"},
    {DetectionFailure::kTouchesBorder, "touches_border"},
    {DetectionFailure::kRefinementFailed, "refinement_failed"}};
CALIBD_ENUM_JSON(DetectionFailure, kDetectionFailureNames)

// Which rule of the canonical-order procedure (header comment, step 4) fixed corner 0.
enum class OrientationRule { kNotRun, kSquareColour, kImageRule };
inline constexpr internal::EnumName<OrientationRule> kOrientationRuleNames[] = {
    {OrientationRule::kNotRun, "not_run"},
    {OrientationRule::kSquareColour, "square_colour"},
    {OrientationRule::kImageRule, "image_rule"}};
CALIBD_ENUM_JSON(OrientationRule, kOrientationRuleNames)

struct BoardDetection {
  bool found = false;
  DetectionFailure failure = DetectionFailure::kNoBoard;
  std::string message;  // what was wrong, for kInvalidInput; a short reason otherwise
  // Corners in canonical order at full resolution, px ((0, 0) = centre of the top-left
  // pixel). Set when found, and for kTouchesBorder (unrefined, coarse positions) so that a
  // caller can guide the user; empty otherwise.
  std::vector<Eigen::Vector2d> corners_px;
  // The board corner each of corners_px is, same order: id = row * cols + col of the
  // BoardSpec (for a ChArUco board OpenCV's corner id, row * (squares_x - 1) + col: the same
  // number, see BoardDetectionFromCharuco in core/charuco_detector.h). Empty: every corner of
  // the board in canonical order, as DetectBoard and LocateBoard return them.
  std::vector<int> corner_ids;
  // The board corner id of corners_px[k].
  int CornerId(int k) const { return corner_ids.empty() ? k : corner_ids[k]; }
  // Sharpness, 1/px: the peak slope of the board's edges normalized by their contrast, i.e.
  // the largest fraction of the black-to-white step crossed per pixel, 1 / (sqrt(2 pi) *
  // edge_sigma_px). Independent of exposure and board size. About 0.47 for the rendered
  // Manta set (optical blur 0.8 px), about 1.3 for a perfectly focused edge (pixel area
  // only), 0.2 at 2 px blur, 0.13 at 3 px. Higher is sharper; 0 when not found.
  double sharpness_per_px = 0.0;
  // Median fitted Gaussian edge sigma over the model-fitted corners (optics, motion and pixel
  // area together), px; 0 when not found.
  double edge_sigma_px = 0.0;
  // Median fitted black-to-white step, grey levels (8-bit scale); 0 when not found.
  double contrast = 0.0;
  int pyramid_level = -1;       // level where the board was found, -1 = none
  int num_model_fitted = 0;     // corners refined by the model fit
  int num_subpix_fallback = 0;  // corners left at their cornerSubPix position
  OrientationRule orientation = OrientationRule::kNotRun;
  double search_ms = 0.0;  // time of the coarse search (all levels tried), ms
  double refine_ms = 0.0;  // time of cornerSubPix + model fit + ordering, ms
  // A found detection of LocateBoard (below): corners_px at cornerSubPix precision, no
  // X-junction fit, no sharpness. Always false for DetectBoard's.
  bool located_only = false;

  // e.g. "found at level 1, 88 corners (88 fitted), sharpness 0.47/px" or
  // "no board at levels 1..2".
  std::string BriefReport() const;
};
void to_json(nlohmann::json& j, const BoardDetection& d);

// Detects `board` in `image` (see the header comment for the procedure). Never throws;
// invalid input comes back as failure kInvalidInput with a message naming what was wrong.
BoardDetection DetectBoard(const cv::Mat& image, const BoardSpec& board,
                           const DetectorOptions& options = DetectorOptions());

// DetectBoard in two stages, for a caller that decides in between whether the fitted corners
// and the sharpness are needed at all (the capture path: a frame the scheduler cannot keep,
// CaptureScheduler::NeedsRefinement, skips the fit, which is about 60% of a detection).
// LocateBoard: steps 1-4 and cornerSubPix, with DetectBoard's failures up to there
// (kInvalidInput, kNoBoard, kTouchesBorder). Found: `detection.found` and `located_only`,
// corners in canonical order at cornerSubPix precision (about 0.04 px RMS on the rendered
// Manta set, against 0.01 px fitted) and no sharpness (0).
// RefineLocatedBoard: the model fit, the checks after it and the sharpness, on what
// LocateBoard returned; anything else than a found, located-only detection comes back as it is.
// DetectBoard(image) is RefineLocatedBoard(LocateBoard(image)), byte for byte.
struct LocatedBoard {
  BoardDetection detection;
  cv::Mat gray;                 // the 8-bit image searched (the input's own data when 8-bit)
  std::vector<bool> subpix_ok;  // per corner: cornerSubPix moved it by at most max_move_px
  double max_move_px = 0.0;     // beyond this a cornerSubPix move is not trusted, px
};
LocatedBoard LocateBoard(const cv::Mat& image, const BoardSpec& board,
                         const DetectorOptions& options = DetectorOptions());
BoardDetection RefineLocatedBoard(LocatedBoard located, const BoardSpec& board,
                                  const DetectorOptions& options = DetectorOptions());

}  // namespace calibd
