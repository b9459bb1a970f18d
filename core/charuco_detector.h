// ChArUco detection (core/charuco_board.h): the markers, their ids, and the chessboard corners
// between them, each with its id, from a view that may show only part of the board or a board
// partly covered (a hand, a clamp).
//
// Pipeline of DetectCharuco:
//  1. Input: CV_8UC1, or CV_16UC1 scaled so that the frame's maximum maps to 255; anything
//     else, an invalid board or options give kInvalidInput.
//  2. Markers: cv::aruco::detectMarkers (OpenCV 4.6) on the frame reduced by 2^marker_level
//     (cv::INTER_AREA; small frames are searched finer, see min_search_width_px), marker
//     corners refined with cv::cornerSubPix at that level, then mapped to full resolution
//     (u_full = (u + 0.5) 2^level - 0.5, so (0, 0) stays the centre of the top-left pixel).
//  3. Checks, each failing the whole view with a reason, because a detection that cannot be
//     trusted must not reach a calibration:
//     - a marker id the board does not have (kForeignMarker): another board, or a marker
//       of another dictionary decoded by chance;
//     - one id seen twice (kDuplicateMarker);
//     - fewer than min_markers markers (kTooFewMarkers);
//     - markers that disagree with their neighbours (kInconsistentMarkers): each marker's
//       homography (board -> image, from its own 4 corners) predicts where the markers within
//       two squares of it on the board should be; a pair of detected neighbours disagrees when
//       neither predicts the other within max_marker_disagreement squares (board units). A
//       marker that disagrees with more of its detected neighbours than it agrees with fails
//       the view (a board of another size or layout, whose ids sit elsewhere). A marker with
//       no detected neighbour cannot be checked and gives no corners (num_isolated_markers).
//  4. Corners: inner corner `id` lies between the two markers of the squares it touches
//     (CharucoBoardSpec::MarkersAtCorner). Each checked marker there predicts the corner by
//     its homography; two predictions further apart than max_corner_disagreement of the local
//     square size fail the view (kInconsistentCorners). A corner closer than
//     border_margin_px to the image border is left out.
//  5. Refinement at full resolution: cv::cornerSubPix from the prediction, then calibd's
//     X-junction fit (core/corner_refiner.h) with the edge directions of the local
//     homography; both windows are kept inside the white rim between the corner and the
//     markers ((square_mm - marker_mm) / 2 on the board), so the markers' own edges do not
//     pull the fit. A corner whose fit fails (covered, out of focus, cut by the image border)
//     is left out and counted (num_fit_failed). The positions are the fit's, never the
//     prediction's.
//  6. Fewer than min_corners corners left: kTooFewCorners.
//
// Core has no threads: DetectCharuco runs on the calling thread and keeps no state.
#pragma once

#include <array>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/board_detector.h"
#include "core/charuco_board.h"
#include "core/corner_refiner.h"
#include "core/internal/enum_names.h"

namespace calibd {

struct CharucoDetectorOptions {
  // Pyramid level of the marker search: the frame is reduced by 2^marker_level, in [0, 3].
  // 1 (half resolution) costs a quarter of a full-resolution search; with the Manta G-201 it
  // finds all 54 of the 12x9 board's 22 mm markers to 1 m, 48 at 1.3 m (markers of 32 px), 41
  // at 1.5 m (78 of 88 corners); level 0 finds all 54 at 1.5 m.
  int marker_level = 1;
  // The level is lowered (finer) until the reduced frame is at least this wide, px, >= 0.
  int min_search_width_px = 600;
  // The adaptive threshold's window of cv::aruco's marker search, px at the search level, odd,
  // in [3, 99]. OpenCV's default tries 3, 13 and 23 px, three times the cost (about 30 ms
  // against 11 ms of one core at half resolution); 13 px finds the same markers on the
  // rendered Manta views from 450 to 900 mm.
  int threshold_window_px = 13;
  // Fewest markers for a view, >= 1.
  int min_markers = 3;
  // Fewest corners for a view, >= 1 (Zhang's start needs 4 non-collinear ones).
  int min_corners = 6;
  // Marker neighbour check (step 3), in squares, in (0, 1]. A misplaced marker is at least
  // sqrt(2) squares from its place; a correct one's prediction from one marker's corners, two
  // squares away, is off by up to about 0.3 square at half resolution.
  double max_marker_disagreement = 0.5;
  // Corner prediction check (step 4), fraction of the local square size in px, in (0, 1]. Two
  // markers of a misplaced pair predict a corner a square or more apart; each single marker's
  // prediction carries its corner noise (up to about 0.2 square for 32 px markers found at
  // half resolution).
  double max_corner_disagreement = 0.35;
  // Corners closer than this to the image border are left out, px, >= 0.
  double border_margin_px = 8.0;
  // Largest half-window of cv::cornerSubPix, px, in [2, 20].
  int subpix_half_window_px = 5;
  // The X-junction fit; its half window is further limited by the white rim (step 5).
  CornerRefinerOptions refiner;

  // Every violated rule, one line each ("charuco.min_markers = 0: must be >= 1").
  std::vector<std::string> Validate() const;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE_WITH_DEFAULT(CharucoDetectorOptions, marker_level,
                                                min_search_width_px, threshold_window_px,
                                                min_markers, min_corners, max_marker_disagreement,
                                                max_corner_disagreement, border_margin_px,
                                                subpix_half_window_px, refiner)

enum class CharucoFailure {
  kNone,                 // found: corners are refined, with their ids
  kInvalidInput,         // bad image type, empty image, bad board or options: see `reason`
  kTooFewMarkers,        // fewer than min_markers markers of the board's dictionary
  kForeignMarker,        // a marker id the board does not have
  kDuplicateMarker,      // one marker id seen twice
  kInconsistentMarkers,  // markers disagree with their neighbours' places
  kInconsistentCorners,  // the two markers of a corner predict it at different places
  kTooFewCorners,        // fewer than min_corners corners refined
};
inline constexpr internal::EnumName<CharucoFailure> kCharucoFailureNames[] = {
    {CharucoFailure::kNone, "none"},
    {CharucoFailure::kInvalidInput, "invalid_input"},
    {CharucoFailure::kTooFewMarkers, "too_few_markers"},
    {CharucoFailure::kForeignMarker, "foreign_marker"},
    {CharucoFailure::kDuplicateMarker, "duplicate_marker"},
    {CharucoFailure::kInconsistentMarkers, "inconsistent_markers"},
    {CharucoFailure::kInconsistentCorners, "inconsistent_corners"},
    {CharucoFailure::kTooFewCorners, "too_few_corners"}};
CALIBD_ENUM_JSON(CharucoFailure, kCharucoFailureNames)

struct CharucoCorner {
  int id = -1;                                   // row * (squares_x - 1) + column
  Eigen::Vector2d px = Eigen::Vector2d::Zero();  // full resolution, ARCHITECTURE.md
};

struct CharucoMarker {
  int id = -1;  // the dictionary's marker id
  // Corners at full resolution in OpenCV's order (top-left, top-right, bottom-right,
  // bottom-left of the printed marker), px.
  std::array<Eigen::Vector2d, 4> corners_px;
};

struct CharucoDetection {
  bool found = false;
  CharucoFailure failure = CharucoFailure::kTooFewMarkers;
  // Why the view was rejected (naming the marker or corner), empty when found.
  std::string reason;
  // Refined corners in increasing id order; set only when found.
  std::vector<CharucoCorner> corners;
  // Every marker detectMarkers returned (those of a rejected view too, for guidance).
  std::vector<CharucoMarker> markers;
  int marker_level = -1;          // level the markers were searched at
  int num_isolated_markers = 0;   // markers without a detected neighbour (unchecked, unused)
  int num_predicted_corners = 0;  // corners predicted by the markers, inside the border margin
  int num_fit_failed = 0;         // predicted corners whose refinement failed (left out)
  // Median fitted Gaussian edge sigma over the refined corners, px, and the sharpness figure
  // the chessboard detector gives (BoardDetection::sharpness_per_px: 1 / (sqrt(2 pi)
  // edge_sigma_px), from the same X-junction fit), so one blur gate serves both targets; and
  // the median black-to-white step, grey levels. 0 when not found.
  double edge_sigma_px = 0.0;
  double sharpness_per_px = 0.0;
  double contrast = 0.0;
  double markers_ms = 0.0;  // marker search, ms
  double corners_ms = 0.0;  // prediction, checks and refinement, ms

  // e.g. "found 84 corners from 42 markers (2 fits failed)" or
  // "rejected (foreign_marker): marker id 700 does not belong to the board (ids 0..53)".
  std::string BriefReport() const;
};
void to_json(nlohmann::json& j, const CharucoDetection& d);

// Detects `board` in `image` (see the header comment). Never throws; invalid input comes back
// as kInvalidInput with a reason naming what was wrong.
CharucoDetection DetectCharuco(const cv::Mat& image, const CharucoBoardSpec& board,
                               const CharucoDetectorOptions& options = CharucoDetectorOptions());

// A ChArUco detection as the capture scheduler takes it (core/capture_scheduler.h): the
// corners with their ids (corner_ids; ChArUco's inner corner grid is the chessboard's of
// CharucoBoardSpec::ChessboardEquivalent(), id = row * (squares_x - 1) + col being the
// chessboard's canonical index row * cols + col), the sharpness, edge sigma and contrast, and
// num_model_fitted (every corner kept was fitted). Failures: kInvalidInput stays
// kInvalidInput, kTooFewMarkers (no board of the dictionary in view) becomes kNoBoard, every
// other refusal kRefinementFailed; `message` is the detection's reason. Timings: markers_ms
// as search_ms, corners_ms as refine_ms; pyramid_level is the marker level.
BoardDetection BoardDetectionFromCharuco(const CharucoDetection& detection);

}  // namespace calibd
