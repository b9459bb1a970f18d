// Pictures and a one-page HTML report of a calibration, for an operator to read rather than
// numbers. Pure: pictures are drawn with OpenCV into cv::Mat (BGR, 8 bit), the page is a
// string; the daemon encodes and writes them (commands/report_command.cpp).
//
// The pictures (file names in kReport*File):
//  - coverage: every view's corners as dots over the image frame, one saturated colour per
//    view, on a coverage grid whose cells are shaded (grey) by how many corners fell in them
//    and labelled with that count. Only the dots are coloured: frame, grid and text are grey.
//  - residuals: each corner's residual (observed - projected, px) drawn as a line from the
//    corner, scaled up by ReportOptions::residual_scale (automatic by default), with a scale bar
//    below the frame. Needs per-corner observations (ReportView::residuals_px); without them the
//    frame says so. Only the residual lines and the scale bar are coloured.
//  - error bars: one horizontal bar per view, length = its RMS (px); a thinner bar under it
//    for its held-out RMS when validation ran; a grey line at the overall RMS.
//  - uncertainty: the projection-uncertainty grid (core/uncertainty.h, 1-sigma px) as a heat
//    map over the image (bilinear between grid points, viridis from 0 to the grid maximum),
//    with the value at each grid point and a colour bar.
//  - undistorted: a sample image undistorted with the calibration (same size, same camera
//    matrix, distortion removed), or without an image a straight grid (grey) against where
//    the lens images those straight lines (coloured), to show the distortion.
// Image overlays share one layout (PlotLayout): the image frame scaled to fit
// ReportOptions::max_width_px, under a title band and over a legend band.
#pragma once

#include <array>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/board.h"
#include "core/calibration_document.h"
#include "core/camera_model.h"

namespace calibd {

inline constexpr const char* kReportCoverageFile = "coverage.png";
inline constexpr const char* kReportResidualsFile = "residuals.png";
inline constexpr const char* kReportErrorBarsFile = "view_errors.png";
inline constexpr const char* kReportUncertaintyFile = "uncertainty.png";
inline constexpr const char* kReportUndistortedFile = "undistorted.png";
inline constexpr const char* kReportHtmlFile = "report.html";

struct ReportView {
  std::string name;  // the image file name
  int num_corners = 0;
  double rms_px = 0.0;
  std::optional<double> held_out_rms_px;  // leave-one-view-out, when validation ran
  bool has_pose = false;
  Pose pose;  // cam_from_board
  // Corners, px: observed when known (the view's corners, in the order of corner_ids, or every
  // corner in canonical board order when corner_ids is empty), otherwise the calibration's
  // projection of every board corner through the view's pose (within the RMS of where they
  // were seen).
  std::vector<Eigen::Vector2d> corners_px;
  std::vector<int> corner_ids;  // the board corner of each, empty: canonical order
  bool corners_observed = false;
  // observed - projected per corner, same order as corners_px; empty when not observed.
  std::vector<Eigen::Vector2d> residuals_px;
};

struct ReportInput {
  ImageSize image_size;
  BoardSpec board;
  CameraIntrinsics intrinsics;
  std::string method, termination;
  double rms_px = 0.0;
  int num_corners = 0;
  std::vector<ReportView> views;  // the views used by the calibration, in document order

  // Uncertainty (core/uncertainty.h), when the document holds it.
  bool has_uncertainty = false;
  std::string uncertainty_error;
  std::vector<std::string> estimated;  // names of the estimated parameters, packed order
  std::array<double, CameraIntrinsics::kNumParams> std{};  // 0 when not estimated
  double residual_sigma_px = 0.0;
  int grid_cols = 0, grid_rows = 0;
  std::vector<double> grid_std_px;  // row-major, grid point (r, c) at pixel
                                    // (c (W-1)/(cols-1), r (H-1)/(rows-1))
  double std_mean_px = 0.0, std_max_px = 0.0, std_center_px = 0.0;

  // Held-out validation (core/validation.h), when the document holds it.
  bool has_validation = false;
  std::string validation_error;
  double training_rms_px = 0.0, held_out_rms_px = 0.0;
  bool split_half_run = false;
  double split_half_difference_px = 0.0, split_half_predicted_px = 0.0, split_half_ratio = 0.0;

  // The verdict and its reasons, when the document holds one: its "verdict" (the quality
  // gate's "pass" / "fail", or a verification's "ok", "degraded", "drifted") with
  // "verdict_reasons", or those of an attached "verification".
  std::string verdict;
  std::vector<std::string> verdict_reasons;
  // The quality gate's checks ("quality_gate": {"checks": [{passed, message}]}), if present.
  std::vector<std::pair<bool, std::string>> checks;
};

// From a result document (core/calibration_document.h, whose reader has checked every
// field's type and shape). Views with "used": false are skipped. A view's corners are its
// observed "corners_px" when the document has them (with their "corner_ids", or every board
// corner in canonical order), with residuals against its pose; otherwise they are projected through
// its pose. Held-out RMS per view comes from the validation's leave-one-view-out; the verdict and
// its reasons from an attached "verification" when it has them, else the document's own. False with
// *error naming the field when a view's observed corners do not match the board, or the
// uncertainty grid is not a grid.
bool ReportInputFromDocument(const CalibrationDocument& document, ReportInput* input,
                             std::string* error);

// Sets a view's observed corners and its residuals against the projection through its pose:
// `observed_px` are the corners `corner_ids` (same length, each in [0, board.NumCorners()),
// none twice), or, with corner_ids empty, every board corner in canonical order. False with
// *error when the count or an id does not match the board, or the view has no pose.
bool SetObservedCorners(const BoardSpec& board, const CameraIntrinsics& intrinsics,
                        const std::vector<Eigen::Vector2d>& observed_px,
                        const std::vector<int>& corner_ids, ReportView* view, std::string* error);

struct ReportOptions {
  // Image overlays are scaled so their canvas is at most this wide, px, in [200, 8000].
  int max_width_px = 1200;
  // Residual lines are this many times the residual, >= 0; 0 (default): automatic, the round
  // factor (1, 2 or 5 x 10^k) that draws the RMS residual about 20 canvas px long (x2000 for
  // the rendered Manta set's 0.01 px, x200 for 0.1 px).
  double residual_scale = 0.0;
  // Coverage grid cells across and down the image, each in [1, 100].
  int coverage_cols = 8;
  int coverage_rows = 6;
  // Error bars: height of one view's row, px, in [8, 200]; width of the chart, px, in
  // [200, 8000].
  int bar_row_px = 18;
  int bar_chart_width_px = 900;
  // Every violated rule, one line each ("report.residual_scale = 0: must be > 0").
  std::vector<std::string> Validate() const;
};

// Where an image overlay puts the image: canvas = origin + scale * (uv + 0.5) - 0.5 (both
// with (0, 0) at the centre of the top-left pixel), the frame spanning `frame`.
struct PlotLayout {
  double scale = 1.0;
  cv::Point2d origin;
  cv::Rect frame;   // canvas pixels covered by the image
  cv::Size canvas;  // whole picture, with title and legend bands
  cv::Point2d ToCanvas(const Eigen::Vector2d& uv_px) const;
};
PlotLayout ImagePlotLayout(const ImageSize& image_size, const ReportOptions& options);

// The distinct saturated colour of view `index` of `num_views` (BGR).
cv::Scalar ViewColor(int index, int num_views);
inline const cv::Scalar kReportResidualColor(40, 40, 255);      // BGR red
inline const cv::Scalar kReportTrainingBarColor(230, 140, 30);  // BGR blue
inline const cv::Scalar kReportHeldOutBarColor(30, 150, 250);   // BGR orange

cv::Mat DrawCoverage(const ReportInput& input, const ReportOptions& options);
cv::Mat DrawResiduals(const ReportInput& input, const ReportOptions& options);
cv::Mat DrawViewErrors(const ReportInput& input, const ReportOptions& options);
// Without uncertainty in the input, a frame that says why.
cv::Mat DrawUncertaintyMap(const ReportInput& input, const ReportOptions& options);
// `sample` (8 or 16 bit, 1 or 3 channels, the calibration's image size) undistorted, or the
// distortion grid when `sample` is empty. The undistorted image keeps K: pixel (u, v) shows
// what the lens imaged at Project(K^-1 (u, v, 1)).
cv::Mat DrawUndistorted(const ReportInput& input, const cv::Mat& sample,
                        const std::string& sample_name, const ReportOptions& options);

// The whole report: the pictures above and the page that shows them.
struct ReportPicture {
  std::string file_name;  // kReport*File
  std::string title;
  std::string caption;
  cv::Mat image;
};
struct Report {
  std::vector<ReportPicture> pictures;
  std::string html;  // references the pictures by file name, relative to itself
};
// False with *error when options are invalid or `sample` has the wrong size or type.
bool BuildReport(const ReportInput& input, const cv::Mat& sample, const std::string& sample_name,
                 const ReportOptions& options, Report* report, std::string* error);

// The page alone: self-contained (inline CSS, no script, no external resource), pictures
// by relative file name, numbers (intrinsics with std, RMS, validation, uncertainty, verdict
// and reasons when present, per-view table). Text from the document is HTML-escaped.
std::string ReportHtml(const ReportInput& input, const std::vector<ReportPicture>& pictures);

}  // namespace calibd
