#include "core/report.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <optional>

#include <opencv2/imgproc.hpp>

namespace calibd {
namespace {

// Everything but the data is grey, so a test (and an eye) can tell data from decoration by
// its saturation.
const cv::Scalar kBackground(28, 28, 28);
const cv::Scalar kFrameFill(45, 45, 45);
const cv::Scalar kFrameBorder(110, 110, 110);
const cv::Scalar kGridLine(85, 85, 85);
const cv::Scalar kText(225, 225, 225);
const cv::Scalar kDimText(160, 160, 160);
const cv::Scalar kCornerDot(125, 125, 125);
const cv::Scalar kStraightLine(100, 100, 100);
const cv::Scalar kImagedLine(90, 230, 90);

constexpr int kTitleBandPx = 44;
constexpr int kLegendBandPx = 64;
constexpr int kSideMarginPx = 20;
constexpr int kShift = 4;  // sub-pixel bits for cv drawing
constexpr double kShiftScale = 1 << kShift;

cv::Point Fixed(const cv::Point2d& p) {
  return {static_cast<int>(std::lround(p.x * kShiftScale)),
          static_cast<int>(std::lround(p.y * kShiftScale))};
}

void Text(cv::Mat& img, const std::string& text, cv::Point at, double size = 0.5,
          const cv::Scalar& color = kText, int thickness = 1) {
  cv::putText(img, text, at, cv::FONT_HERSHEY_SIMPLEX, size, color, thickness, cv::LINE_AA);
}

// Text readable over any colour: a dark outline under it.
void OutlinedText(cv::Mat& img, const std::string& text, cv::Point at, double size) {
  cv::putText(img, text, at, cv::FONT_HERSHEY_SIMPLEX, size, cv::Scalar(0, 0, 0), 3, cv::LINE_AA);
  cv::putText(img, text, at, cv::FONT_HERSHEY_SIMPLEX, size, cv::Scalar(255, 255, 255), 1,
              cv::LINE_AA);
}

std::string Format(const char* format, double value) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), format, value);
  return buf;
}

// The canvas of an image overlay: background, the frame filled and outlined, and the title.
cv::Mat OverlayCanvas(const PlotLayout& layout, const std::string& title) {
  cv::Mat canvas(layout.canvas, CV_8UC3, kBackground);
  cv::rectangle(canvas, layout.frame, kFrameFill, cv::FILLED);
  Text(canvas, title, {kSideMarginPx, 28}, 0.6);
  return canvas;
}

void FrameBorder(cv::Mat& canvas, const PlotLayout& layout) {
  cv::rectangle(canvas, layout.frame, kFrameBorder, 1);
}

// Centred message inside the frame.
void FrameMessage(cv::Mat& canvas, const PlotLayout& layout, const std::string& message) {
  int baseline = 0;
  const cv::Size size = cv::getTextSize(message, cv::FONT_HERSHEY_SIMPLEX, 0.55, 1, &baseline);
  Text(canvas, message,
       {layout.frame.x + std::max(4, (layout.frame.width - size.width) / 2),
        layout.frame.y + layout.frame.height / 2},
       0.55, kDimText);
}

// The largest of 1, 2, 5 x 10^k not above `limit`.
double NiceBelow(double limit) {
  if (!(limit > 0)) return 0.0;
  const double decade = std::pow(10.0, std::floor(std::log10(limit)));
  for (const double m : {5.0, 2.0, 1.0}) {
    if (m * decade <= limit) return m * decade;
  }
  return decade;
}

std::string Escape(const std::string& text) {
  std::string out;
  out.reserve(text.size());
  for (const char c : text) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&#39;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

}  // namespace

std::vector<std::string> ReportOptions::Validate() const {
  std::vector<std::string> e;
  auto range = [&](const char* name, int v, int lo, int hi) {
    if (v < lo || v > hi) {
      e.push_back(std::string("report.") + name + " = " + std::to_string(v) + ": must be in [" +
                  std::to_string(lo) + ", " + std::to_string(hi) + "]");
    }
  };
  range("max_width_px", max_width_px, 200, 8000);
  if (!(residual_scale >= 0) || !std::isfinite(residual_scale)) {
    e.push_back("report.residual_scale = " + Format("%g", residual_scale) +
                ": must be >= 0 (0: automatic)");
  }
  range("coverage_cols", coverage_cols, 1, 100);
  range("coverage_rows", coverage_rows, 1, 100);
  range("bar_row_px", bar_row_px, 8, 200);
  range("bar_chart_width_px", bar_chart_width_px, 200, 8000);
  return e;
}

cv::Point2d PlotLayout::ToCanvas(const Eigen::Vector2d& uv_px) const {
  return {origin.x + scale * (uv_px.x() + 0.5) - 0.5, origin.y + scale * (uv_px.y() + 0.5) - 0.5};
}

PlotLayout ImagePlotLayout(const ImageSize& image_size, const ReportOptions& options) {
  PlotLayout l;
  const int width = std::max(1, image_size.width), height = std::max(1, image_size.height);
  l.scale = std::min(1.0, (options.max_width_px - 2.0 * kSideMarginPx) / width);
  const int frame_w = std::max(1, static_cast<int>(std::lround(width * l.scale)));
  const int frame_h = std::max(1, static_cast<int>(std::lround(height * l.scale)));
  l.origin = {static_cast<double>(kSideMarginPx), static_cast<double>(kTitleBandPx)};
  l.frame = cv::Rect(kSideMarginPx, kTitleBandPx, frame_w, frame_h);
  l.canvas = cv::Size(frame_w + 2 * kSideMarginPx, kTitleBandPx + frame_h + kLegendBandPx);
  return l;
}

cv::Scalar ViewColor(int index, int num_views) {
  // Hues spread by the golden ratio, so neighbouring views differ whatever their number.
  const double hue = std::fmod(index * 0.6180339887498949, 1.0) * 180.0;
  cv::Mat hsv(1, 1, CV_8UC3, cv::Scalar(hue, 255, 255)), bgr;
  cv::cvtColor(hsv, bgr, cv::COLOR_HSV2BGR);
  const cv::Vec3b c = bgr.at<cv::Vec3b>(0, 0);
  return {static_cast<double>(c[0]), static_cast<double>(c[1]), static_cast<double>(c[2])};
}

bool SetObservedCorners(const BoardSpec& board, const CameraIntrinsics& intrinsics,
                        const std::vector<Eigen::Vector2d>& observed_px,
                        const std::vector<int>& corner_ids, ReportView* view, std::string* error) {
  const std::string where = "view '" + view->name + "': ";
  if (corner_ids.empty() && static_cast<int>(observed_px.size()) != board.NumCorners()) {
    *error = where + std::to_string(observed_px.size()) + " observed corners, the " +
             std::to_string(board.cols) + "x" + std::to_string(board.rows) + " board has " +
             std::to_string(board.NumCorners());
    return false;
  }
  if (!corner_ids.empty() && corner_ids.size() != observed_px.size()) {
    *error = where + std::to_string(observed_px.size()) + " observed corners but " +
             std::to_string(corner_ids.size()) + " corner ids";
    return false;
  }
  std::vector<bool> seen(board.NumCorners(), false);
  for (int id : corner_ids) {
    if (id < 0 || id >= board.NumCorners() || seen[id]) {
      *error = where + "corner id " + std::to_string(id) +
               (id >= 0 && id < board.NumCorners() ? " twice" : " not on the board");
      return false;
    }
    seen[id] = true;
  }
  if (!view->has_pose) {
    *error = where + "no pose to compute residuals against";
    return false;
  }
  const std::vector<Eigen::Vector3d> points = board.CornersInBoard();
  view->corners_px = observed_px;
  view->corner_ids = corner_ids;
  view->corners_observed = true;
  view->residuals_px.resize(observed_px.size());
  for (size_t i = 0; i < observed_px.size(); ++i) {
    const Eigen::Vector3d& p = points[corner_ids.empty() ? i : corner_ids[i]];
    view->residuals_px[i] = observed_px[i] - ProjectBoardPoint(intrinsics, view->pose, p);
  }
  return true;
}

bool ReportInputFromDocument(const CalibrationDocument& doc, ReportInput* out, std::string* error) {
  ReportInput in;
  in.image_size = doc.image_size;
  in.board = doc.board;
  in.intrinsics = doc.intrinsics;
  in.method = doc.method;
  in.termination = doc.termination;
  in.rms_px = doc.rms_px;
  in.num_corners = doc.num_corners;
  // Held-out RMS per view, by image name (validation's leave-one-view-out).
  std::map<std::string, double> held_out;
  for (const HeldOutView& h : doc.validation.views) held_out[h.name] = h.rms_px;
  const std::vector<Eigen::Vector3d> points = doc.board.CornersInBoard();
  for (size_t i = 0; i < doc.views.size(); ++i) {
    const ViewResult& dv = doc.views[i];
    if (!dv.used) continue;
    ReportView v;
    v.name = dv.name;
    v.num_corners = dv.num_points;
    v.rms_px = dv.rms_px;
    v.has_pose = true;
    v.pose = dv.pose;
    if (const auto it = held_out.find(v.name); it != held_out.end()) v.held_out_rms_px = it->second;
    if (!dv.corners_px.empty()) {
      std::string e;
      if (!SetObservedCorners(doc.board, doc.intrinsics, dv.corners_px, dv.corner_ids, &v, &e)) {
        *error = "views[" + std::to_string(i) + "].corners_px: " + e;
        return false;
      }
    } else {
      v.corners_px.reserve(points.size());
      for (const auto& p : points)
        v.corners_px.push_back(ProjectBoardPoint(doc.intrinsics, v.pose, p));
    }
    in.views.push_back(std::move(v));
  }

  const CalibrationUncertainty& u = doc.uncertainty;
  in.has_uncertainty = u.ok;
  in.uncertainty_error = u.error;
  if (u.ok) {
    in.estimated = u.names;
    for (size_t i = 0; i < u.names.size() && i < u.std.size(); ++i) {
      for (int k = 0; k < CameraIntrinsics::kNumParams; ++k) {
        if (u.names[i] == CameraIntrinsics::kParamNames[k]) in.std[k] = u.std[i];
      }
    }
    in.residual_sigma_px = u.residual_sigma_px;
    in.grid_cols = u.grid_cols;
    in.grid_rows = u.grid_rows;
    in.grid_std_px = u.projection_std_px;
    in.std_mean_px = u.projection_std_mean_px;
    in.std_max_px = u.projection_std_max_px;
    in.std_center_px = u.projection_std_center_px;
    if (in.grid_cols * in.grid_rows != static_cast<int>(in.grid_std_px.size()) ||
        (!in.grid_std_px.empty() && (in.grid_cols < 2 || in.grid_rows < 2))) {
      *error = "uncertainty.projection.grid_std_px: " + std::to_string(in.grid_std_px.size()) +
               " values for a " + std::to_string(in.grid_cols) + "x" +
               std::to_string(in.grid_rows) + " grid (each side >= 2)";
      return false;
    }
  }

  const ValidationResult& val = doc.validation;
  in.has_validation = val.ok;
  in.validation_error = val.error;
  in.training_rms_px = val.training_rms_px;
  in.held_out_rms_px = val.held_out_rms_px;
  in.split_half_run = val.split_half_run;
  in.split_half_difference_px = val.split_half_difference_px;
  in.split_half_predicted_px = val.split_half_predicted_px;
  in.split_half_ratio = val.split_half_ratio;

  // The verdict: an attached verification's, else the document's own.
  in.verdict = doc.verdict;
  const std::vector<VerdictReason>* reasons = &doc.verdict_reasons;
  if (doc.verification) {
    if (!doc.verification->verdict.empty()) in.verdict = doc.verification->verdict;
    if (!doc.verification->reasons.empty()) reasons = &doc.verification->reasons;
  }
  for (const VerdictReason& r : *reasons) in.verdict_reasons.push_back(r.Message());
  for (const GateCheck& c : doc.quality_gate.checks) in.checks.push_back({c.passed, c.message});
  *out = std::move(in);
  return true;
}

cv::Mat DrawCoverage(const ReportInput& input, const ReportOptions& options) {
  const PlotLayout layout = ImagePlotLayout(input.image_size, options);
  const int cols = options.coverage_cols, rows = options.coverage_rows;
  std::vector<int> count(cols * rows, 0);
  int num_corners = 0;
  for (const auto& v : input.views) {
    for (const auto& c : v.corners_px) {
      const int cc = static_cast<int>(std::floor((c.x() + 0.5) / input.image_size.width * cols));
      const int rr = static_cast<int>(std::floor((c.y() + 0.5) / input.image_size.height * rows));
      ++num_corners;
      if (cc >= 0 && cc < cols && rr >= 0 && rr < rows) ++count[rr * cols + cc];
    }
  }
  const int max_count = std::max(1, *std::max_element(count.begin(), count.end()));
  const int covered =
      static_cast<int>(std::count_if(count.begin(), count.end(), [](int n) { return n > 0; }));
  char title[256];
  std::snprintf(title, sizeof(title),
                "Coverage: %zu views, %d corners; %d of %d grid cells covered", input.views.size(),
                num_corners, covered, cols * rows);
  cv::Mat canvas = OverlayCanvas(layout, title);
  const cv::Rect& f = layout.frame;
  auto cell_x = [&](int c) {
    return f.x + static_cast<int>(std::lround(static_cast<double>(c) * f.width / cols));
  };
  auto cell_y = [&](int r) {
    return f.y + static_cast<int>(std::lround(static_cast<double>(r) * f.height / rows));
  };
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      const int n = count[r * cols + c];
      const double g = kFrameFill[0] + (n > 0 ? 25.0 + 60.0 * n / max_count : 0.0);
      const cv::Rect cell(cell_x(c), cell_y(r), cell_x(c + 1) - cell_x(c),
                          cell_y(r + 1) - cell_y(r));
      cv::rectangle(canvas, cell, cv::Scalar(g, g, g), cv::FILLED);
      cv::rectangle(canvas, cell, kGridLine, 1);
      if (cell.width >= 40 && cell.height >= 24) {
        Text(canvas, std::to_string(n), {cell.x + 4, cell.y + 16}, 0.45, kDimText);
      }
    }
  }
  FrameBorder(canvas, layout);
  const int radius = std::max(2, static_cast<int>(std::lround(3 * std::sqrt(layout.scale))));
  const int n = static_cast<int>(input.views.size());
  for (int i = 0; i < n; ++i) {
    const cv::Scalar color = ViewColor(i, n);
    for (const auto& c : input.views[i].corners_px) {
      cv::circle(canvas, Fixed(layout.ToCanvas(c)), static_cast<int>(radius * kShiftScale), color,
                 cv::FILLED, cv::LINE_AA, kShift);
    }
  }
  const int legend_y = f.y + f.height + 24;
  Text(canvas,
       "dots: each view's corners (one colour per view); cells: corners per cell (brighter = more)",
       {kSideMarginPx, legend_y}, 0.45, kDimText);
  const bool observed = std::all_of(input.views.begin(), input.views.end(),
                                    [](const ReportView& v) { return v.corners_observed; });
  Text(canvas, observed ? "corners as observed" : "corners as projected through each view's pose",
       {kSideMarginPx, legend_y + 22}, 0.45, kDimText);
  return canvas;
}

cv::Mat DrawResiduals(const ReportInput& input, const ReportOptions& options) {
  const PlotLayout layout = ImagePlotLayout(input.image_size, options);
  double sse = 0;
  int n = 0;
  for (const auto& v : input.views) {
    for (const auto& r : v.residuals_px) {
      sse += r.squaredNorm();
      ++n;
    }
  }
  const double rms = n > 0 ? std::sqrt(sse / n) : 0.0;
  // Automatic: the round factor that draws the RMS residual about 20 canvas px long.
  const double factor = options.residual_scale > 0 ? options.residual_scale
                        : rms > 0 ? std::max(1.0, NiceBelow(20.0 / (rms * layout.scale)))
                                  : 200.0;
  char title[256];
  if (n > 0) {
    std::snprintf(title, sizeof(title), "Residuals x%g: RMS %.4f px over %d observed corners",
                  factor, rms, n);
  } else {
    std::snprintf(title, sizeof(title), "Residuals: no per-corner observations");
  }
  cv::Mat canvas = OverlayCanvas(layout, title);
  FrameBorder(canvas, layout);
  for (const auto& v : input.views) {
    for (const auto& c : v.corners_px) {
      cv::circle(canvas, Fixed(layout.ToCanvas(c)), static_cast<int>(1.5 * kShiftScale), kCornerDot,
                 cv::FILLED, cv::LINE_AA, kShift);
    }
  }
  const double k = layout.scale * factor;  // canvas px per residual px
  for (const auto& v : input.views) {
    for (size_t i = 0; i < v.residuals_px.size() && i < v.corners_px.size(); ++i) {
      const cv::Point2d from = layout.ToCanvas(v.corners_px[i]);
      const cv::Point2d to =
          from + cv::Point2d(k * v.residuals_px[i].x(), k * v.residuals_px[i].y());
      if (cv::norm(to - from) < 0.5) continue;  // a dot would read as a corner, not a residual
      cv::line(canvas, Fixed(from), Fixed(to), kReportResidualColor, 1, cv::LINE_AA, kShift);
    }
  }
  const int legend_y = layout.frame.y + layout.frame.height + 26;
  if (n == 0) {
    FrameMessage(canvas, layout,
                 "the calibration holds no per-corner observations: pass --images DIR");
  } else {
    // Scale bar: the largest round residual whose line fits in 240 canvas px.
    const double value = NiceBelow(240.0 / k);
    const int length = static_cast<int>(std::lround(value * k));
    const cv::Point a(kSideMarginPx, legend_y), b(kSideMarginPx + length, legend_y);
    cv::line(canvas, a, b, kReportResidualColor, 2);
    cv::line(canvas, a + cv::Point(0, -5), a + cv::Point(0, 5), kReportResidualColor, 2);
    cv::line(canvas, b + cv::Point(0, -5), b + cv::Point(0, 5), kReportResidualColor, 2);
    Text(canvas, Format("%g px residual", value) + Format(" (lines are x%g)", factor),
         {kSideMarginPx + length + 12, legend_y + 5}, 0.45, kDimText);
  }
  Text(canvas, "line: from where the calibration projects a corner towards where it was seen",
       {kSideMarginPx, legend_y + 26}, 0.45, kDimText);
  return canvas;
}

cv::Mat DrawViewErrors(const ReportInput& input, const ReportOptions& options) {
  const int n = static_cast<int>(input.views.size());
  const int row = options.bar_row_px;
  const int width = options.bar_chart_width_px;
  const int label_w = std::min(220, width / 3);
  const int top = kTitleBandPx, axis_h = 56;
  const int bar_x0 = label_w, bar_x1 = width - 130;  // room for the figures after a bar
  cv::Mat canvas(top + std::max(1, n) * row + axis_h, width, CV_8UC3, kBackground);
  bool any_held_out = false;
  double max_value = input.rms_px;
  for (const auto& v : input.views) {
    max_value = std::max(max_value, v.rms_px);
    if (v.held_out_rms_px) {
      any_held_out = true;
      max_value = std::max(max_value, *v.held_out_rms_px);
    }
  }
  if (!(max_value > 0)) max_value = 1.0;
  max_value *= 1.05;
  const double px_per_unit = (bar_x1 - bar_x0) / max_value;
  char title[256];
  std::snprintf(title, sizeof(title), "Per-view RMS error (px): %d views, overall RMS %.4f px", n,
                input.rms_px);
  Text(canvas, title, {kSideMarginPx, 28}, 0.6);
  const int font_rows = row >= 14;
  const int axis_y = top + std::max(1, n) * row + 2;
  // The overall RMS under the bars, so it never cuts one in two.
  if (input.rms_px > 0) {
    const int x = bar_x0 + static_cast<int>(std::lround(input.rms_px * px_per_unit));
    cv::line(canvas, {x, top - 4}, {x, axis_y}, kDimText, 1);
  }
  for (int i = 0; i < n; ++i) {
    const ReportView& v = input.views[i];
    const int y = top + i * row;
    const int train_h = v.held_out_rms_px ? std::max(2, row * 55 / 100) : std::max(2, row - 4);
    const int len = static_cast<int>(std::lround(v.rms_px * px_per_unit));
    // Bars without anti-aliasing: exactly their colour, so they can be measured.
    if (len > 0)
      cv::rectangle(canvas, cv::Rect(bar_x0, y + 2, len, train_h), kReportTrainingBarColor,
                    cv::FILLED, cv::LINE_8);
    int end = bar_x0 + len;
    if (v.held_out_rms_px) {
      const int hlen = static_cast<int>(std::lround(*v.held_out_rms_px * px_per_unit));
      const int hy = y + 2 + train_h + 1;
      const int hh = std::max(1, row - train_h - 5);
      if (hlen > 0)
        cv::rectangle(canvas, cv::Rect(bar_x0, hy, hlen, hh), kReportHeldOutBarColor, cv::FILLED,
                      cv::LINE_8);
      end = std::max(end, bar_x0 + hlen);
    }
    if (font_rows) {
      std::string name = v.name.size() > 28 ? v.name.substr(0, 25) + "..." : v.name;
      Text(canvas, name, {8, y + row - 4}, 0.4, kDimText);
      std::string value = Format("%.4f", v.rms_px);
      if (v.held_out_rms_px) value += Format(" / %.4f", *v.held_out_rms_px);
      Text(canvas, value, {end + 6, y + row - 4}, 0.38, kDimText);
    }
  }
  cv::line(canvas, {bar_x0, top}, {bar_x0, axis_y}, kFrameBorder, 1);
  cv::line(canvas, {bar_x0, axis_y}, {bar_x1, axis_y}, kFrameBorder, 1);
  const double step = NiceBelow(max_value / 4);
  for (double t = 0; step > 0 && t <= max_value + 1e-12; t += step) {
    const int x = bar_x0 + static_cast<int>(std::lround(t * px_per_unit));
    cv::line(canvas, {x, axis_y}, {x, axis_y + 5}, kFrameBorder, 1);
    Text(canvas, Format("%g", t), {x - 8, axis_y + 20}, 0.4, kDimText);
  }
  Text(canvas,
       any_held_out ? "blue: RMS in the fit; orange: held out (view left out of the fit); grey "
                      "line: overall RMS"
                    : "blue: RMS in the fit; grey line: overall RMS",
       {kSideMarginPx, axis_y + 44}, 0.42, kDimText);
  return canvas;
}

cv::Mat DrawUncertaintyMap(const ReportInput& input, const ReportOptions& options) {
  const PlotLayout layout = ImagePlotLayout(input.image_size, options);
  const bool have = input.has_uncertainty && input.grid_cols >= 2 && input.grid_rows >= 2 &&
                    static_cast<int>(input.grid_std_px.size()) == input.grid_cols * input.grid_rows;
  if (!have) {
    cv::Mat canvas = OverlayCanvas(layout, "Projection uncertainty: not available");
    FrameBorder(canvas, layout);
    FrameMessage(canvas, layout,
                 input.uncertainty_error.empty() ? "the calibration holds no projection uncertainty"
                                                 : "not estimated: " + input.uncertainty_error);
    return canvas;
  }
  char title[256];
  std::snprintf(title, sizeof(title),
                "Projection uncertainty (1 sigma, px): mean %.4f, max %.4f, centre %.4f",
                input.std_mean_px, input.std_max_px, input.std_center_px);
  cv::Mat canvas = OverlayCanvas(layout, title);
  const int gc = input.grid_cols, gr = input.grid_rows;
  const double vmax_raw = *std::max_element(input.grid_std_px.begin(), input.grid_std_px.end());
  const double vmax = vmax_raw > 0 ? vmax_raw : 1.0;
  const cv::Rect& f = layout.frame;
  const double w1 = std::max(1, input.image_size.width - 1),
               h1 = std::max(1, input.image_size.height - 1);
  cv::Mat index(f.size(), CV_8UC1);
  for (int y = 0; y < f.height; ++y) {
    // Canvas pixel centre back to image pixel coordinates, then to grid coordinates.
    const double v = (f.y + y + 0.5 - layout.origin.y) / layout.scale - 0.5;
    const double gy = std::clamp(v / h1 * (gr - 1), 0.0, gr - 1.0);
    const int r0 = std::min(static_cast<int>(gy), gr - 2);
    const double ty = gy - r0;
    for (int x = 0; x < f.width; ++x) {
      const double u = (f.x + x + 0.5 - layout.origin.x) / layout.scale - 0.5;
      const double gx = std::clamp(u / w1 * (gc - 1), 0.0, gc - 1.0);
      const int c0 = std::min(static_cast<int>(gx), gc - 2);
      const double tx = gx - c0;
      auto g = [&](int r, int c) { return input.grid_std_px[r * gc + c]; };
      const double value = (1 - ty) * ((1 - tx) * g(r0, c0) + tx * g(r0, c0 + 1)) +
                           ty * ((1 - tx) * g(r0 + 1, c0) + tx * g(r0 + 1, c0 + 1));
      index.at<uint8_t>(y, x) =
          cv::saturate_cast<uint8_t>(std::lround(std::clamp(value / vmax, 0.0, 1.0) * 255.0));
    }
  }
  cv::Mat heat;
  cv::applyColorMap(index, heat, cv::COLORMAP_VIRIDIS);
  heat.copyTo(canvas(f));
  FrameBorder(canvas, layout);
  // The figures: each grid point's value, kept inside the frame.
  for (int r = 0; r < gr; ++r) {
    for (int c = 0; c < gc; ++c) {
      const cv::Point2d p = layout.ToCanvas({c * w1 / (gc - 1), r * h1 / (gr - 1)});
      const std::string text = Format("%.3f", input.grid_std_px[r * gc + c]);
      int baseline = 0;
      const cv::Size ts = cv::getTextSize(text, cv::FONT_HERSHEY_SIMPLEX, 0.4, 1, &baseline);
      const int x =
          std::clamp(static_cast<int>(p.x) - ts.width / 2, f.x + 3, f.x + f.width - ts.width - 3);
      const int y = std::clamp(static_cast<int>(p.y) + ts.height / 2, f.y + ts.height + 3,
                               f.y + f.height - 4);
      OutlinedText(canvas, text, {x, y}, 0.4);
    }
  }
  // Colour bar, 0 .. max.
  const int bar_w = std::min(360, f.width - 140), bar_h = 14;
  const int bx = kSideMarginPx, by = f.y + f.height + 14;
  cv::Mat ramp(bar_h, bar_w, CV_8UC1);
  for (int x = 0; x < bar_w; ++x)
    ramp.col(x).setTo(cv::Scalar(std::lround(255.0 * x / std::max(1, bar_w - 1))));
  cv::Mat ramp_bgr;
  cv::applyColorMap(ramp, ramp_bgr, cv::COLORMAP_VIRIDIS);
  ramp_bgr.copyTo(canvas(cv::Rect(bx, by, bar_w, bar_h)));
  for (int i = 0; i <= 4; ++i) {
    const int x = bx + (bar_w - 1) * i / 4;
    cv::line(canvas, {x, by + bar_h}, {x, by + bar_h + 4}, kFrameBorder, 1);
    Text(canvas, Format("%.3f", vmax_raw * i / 4), {x - 14, by + bar_h + 20}, 0.4, kDimText);
  }
  Text(canvas, "px (1 sigma)", {bx + bar_w + 16, by + 12}, 0.45, kDimText);
  return canvas;
}

cv::Mat DrawUndistorted(const ReportInput& input, const cv::Mat& sample,
                        const std::string& sample_name, const ReportOptions& options) {
  const PlotLayout layout = ImagePlotLayout(input.image_size, options);
  const auto params = input.intrinsics.ToArray();
  const CameraIntrinsics& k = input.intrinsics;
  // Normalized coordinates of an undistorted image pixel: K^-1 (u, v, 1).
  auto normalized = [&](double u, double v) {
    const double y = (v - k.cy_px) / k.fy_px;
    return Eigen::Vector2d((u - k.cx_px - k.skew_px * y) / k.fx_px, y);
  };
  const cv::Rect& f = layout.frame;
  if (!sample.empty()) {
    cv::Mat bgr;
    cv::Mat eight = sample;
    if (sample.depth() == CV_16U) sample.convertTo(eight, CV_8U, 1.0 / 256.0);
    if (eight.channels() == 1) {
      cv::cvtColor(eight, bgr, cv::COLOR_GRAY2BGR);
    } else {
      bgr = eight;
    }
    // Shrink first (area averaging, no aliasing), then remap in the shrunk image's pixels.
    cv::Mat small;
    cv::resize(bgr, small, f.size(), 0, 0, cv::INTER_AREA);
    const double sx = static_cast<double>(f.width) / input.image_size.width;
    const double sy = static_cast<double>(f.height) / input.image_size.height;
    cv::Mat map_x(f.size(), CV_32FC1), map_y(f.size(), CV_32FC1);
    for (int y = 0; y < f.height; ++y) {
      for (int x = 0; x < f.width; ++x) {
        const Eigen::Vector2d xy = normalized((x + 0.5) / sx - 0.5, (y + 0.5) / sy - 0.5);
        double uv[2];
        DistortAndApplyCameraMatrix(k.model, params.data(), xy.x(), xy.y(), uv);
        map_x.at<float>(y, x) = static_cast<float>(sx * (uv[0] + 0.5) - 0.5);
        map_y.at<float>(y, x) = static_cast<float>(sy * (uv[1] + 0.5) - 0.5);
      }
    }
    cv::Mat undistorted;
    // Outside the source: the frame's grey, not the background's (the border stays one colour).
    cv::remap(small, undistorted, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT, kFrameFill);
    cv::Mat canvas = OverlayCanvas(layout, "Undistorted: " + sample_name);
    undistorted.copyTo(canvas(f));
    FrameBorder(canvas, layout);
    Text(canvas,
         "the image with the calibration's distortion removed (same camera matrix); straight edges "
         "should look straight",
         {kSideMarginPx, f.y + f.height + 26}, 0.45, kDimText);
    return canvas;
  }
  cv::Mat canvas =
      OverlayCanvas(layout, "Distortion: straight lines (grey) as this lens images them (green)");
  cv::Mat frame = canvas(f);
  const int lines = 12;
  const int samples = 200;
  const double w = input.image_size.width, h = input.image_size.height;
  auto to_frame = [&](const Eigen::Vector2d& uv) {
    const cv::Point2d p = layout.ToCanvas(uv);
    return Fixed({p.x - f.x, p.y - f.y});
  };
  for (int pass = 0; pass < 2; ++pass) {
    for (int dir = 0; dir < 2; ++dir) {
      const int count =
          dir == 0 ? lines : std::max(2, static_cast<int>(std::lround(lines * h / w)));
      for (int i = 0; i <= count; ++i) {
        std::vector<cv::Point> polyline;
        for (int s = 0; s <= samples; ++s) {
          const double t = static_cast<double>(s) / samples;
          const double a = static_cast<double>(i) / count;
          const Eigen::Vector2d ideal = dir == 0 ? Eigen::Vector2d(a * (w - 1), t * (h - 1))
                                                 : Eigen::Vector2d(t * (w - 1), a * (h - 1));
          if (pass == 0) {
            polyline.push_back(to_frame(ideal));
          } else {
            const Eigen::Vector2d xy = normalized(ideal.x(), ideal.y());
            polyline.push_back(to_frame(Project(k, Eigen::Vector3d(xy.x(), xy.y(), 1.0))));
          }
        }
        cv::polylines(frame, polyline, false, pass == 0 ? kStraightLine : kImagedLine, 1,
                      cv::LINE_AA, kShift);
      }
    }
  }
  FrameBorder(canvas, layout);
  Text(canvas,
       "no sample image given (--images DIR): a straight grid against its image through the lens",
       {kSideMarginPx, f.y + f.height + 26}, 0.45, kDimText);
  return canvas;
}

std::string ReportHtml(const ReportInput& in, const std::vector<ReportPicture>& pictures) {
  std::string h;
  auto row = [&](const std::string& name, const std::string& value) {
    h += "<tr><th>" + Escape(name) + "</th><td>" + value + "</td></tr>\n";
  };
  auto num = [](const char* format, double v) { return Escape(Format(format, v)); };
  h += "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n";
  h +=
      "<title>calibd calibration report</title>\n<style>\n"
      "body{font-family:sans-serif;margin:1.5em auto;max-width:1240px;color:#222;background:#fff}\n"
      "h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ccc}\n"
      "table{border-collapse:collapse;margin:.5em 0}th,td{padding:2px 10px;text-align:left;"
      "border-bottom:1px solid #eee;font-variant-numeric:tabular-nums}\n"
      "td.n{text-align:right}figure{margin:1em 0}img{max-width:100%;height:auto;display:block}\n"
      "figcaption{color:#555;font-size:.9em;margin-top:.3em}\n"
      ".verdict{padding:.6em 1em;border-radius:4px;font-weight:bold;margin:1em 0}\n"
      ".ok{background:#d8f0d8}.degraded{background:#fbecc4}.drifted{background:#f6d0d0}"
      ".unknown{background:#e4e4e4}\n"
      "</style>\n</head>\n<body>\n";
  h += "<h1>Calibration report</h1>\n";
  char summary[512];
  std::snprintf(summary, sizeof(summary), "%dx%d px image, %zu views, %d corners, RMS %.4f px",
                in.image_size.width, in.image_size.height, in.views.size(), in.num_corners,
                in.rms_px);
  h += "<p>" + Escape(summary) + (in.method.empty() ? "" : ", method " + Escape(in.method)) +
       (in.termination.empty() ? "" : ", " + Escape(in.termination)) + ".</p>\n";
  if (!in.verdict.empty()) {
    // Green for a calibration that holds, amber for a warning, red for a failure.
    const std::string cls = in.verdict == "ok" || in.verdict == "pass"        ? "ok"
                            : in.verdict == "degraded"                        ? "degraded"
                            : in.verdict == "drifted" || in.verdict == "fail" ? "drifted"
                                                                              : "unknown";
    h += "<div class=\"verdict " + cls + "\">Verdict: " + Escape(in.verdict) + "</div>\n";
    if (!in.verdict_reasons.empty()) {
      h += "<ul>\n";
      for (const auto& r : in.verdict_reasons) h += "<li>" + Escape(r) + "</li>\n";
      h += "</ul>\n";
    }
  }

  if (!in.checks.empty()) {
    h += "<h2>Quality gate</h2>\n<table>\n";
    for (const auto& [passed, message] : in.checks) {
      h += std::string("<tr><td>") + (passed ? "pass" : "<b>FAIL</b>") + "</td><td>" +
           Escape(message) + "</td></tr>\n";
    }
    h += "</table>\n";
  }

  h += "<h2>Intrinsics</h2>\n<table>\n<tr><th>parameter</th><th>value</th><th>std (1 "
       "sigma)</th></tr>\n";
  const auto values = in.intrinsics.ToArray();
  if (in.intrinsics.model != LensModel::kOpenCv5) {
    h += std::string("<tr><th>model</th><td class=\"n\">") + LensModelName(in.intrinsics.model) +
         "</td><td></td></tr>\n";
  }
  for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
    if (!ModelHasParam(in.intrinsics.model, i)) continue;
    const std::string name = CameraIntrinsics::kParamNames[i];
    const bool estimated =
        std::find(in.estimated.begin(), in.estimated.end(), name) != in.estimated.end();
    const bool is_px = i <= CameraIntrinsics::kCy;
    std::string std_text = !in.has_uncertainty ? "unknown"
                           : estimated         ? Format("%.3g", in.std[i])
                                               : "fixed";
    h += "<tr><th>" + Escape(name + (is_px ? " (px)" : "")) + "</th><td class=\"n\">" +
         num(is_px ? "%.4f" : "%.6g", values[i]) + "</td><td class=\"n\">" + Escape(std_text) +
         "</td></tr>\n";
  }
  h += "</table>\n";

  h += "<h2>Fit, validation, uncertainty</h2>\n<table>\n";
  row("RMS reprojection error",
      num("%.4f px", in.rms_px) + " over " + std::to_string(in.num_corners) + " corners");
  if (in.has_validation) {
    row("training RMS", num("%.4f px", in.training_rms_px));
    row("held-out RMS (leave one view out)",
        num("%.4f px", in.held_out_rms_px) +
            (in.training_rms_px > 0
                 ? num(" (%.2f x training)", in.held_out_rms_px / in.training_rms_px)
                 : ""));
    if (in.split_half_run) {
      row("split-half difference", num("%.4f px", in.split_half_difference_px) + ", predicted " +
                                       num("%.4f px", in.split_half_predicted_px) + ", ratio " +
                                       num("%.2f", in.split_half_ratio));
    }
  } else {
    row("held-out validation",
        in.validation_error.empty() ? "not run" : "not run: " + Escape(in.validation_error));
  }
  if (in.has_uncertainty) {
    row("corner noise (sigma per coordinate)", num("%.4f px", in.residual_sigma_px));
    row("projection std: mean / max / centre", num("%.4f", in.std_mean_px) + " / " +
                                                   num("%.4f", in.std_max_px) + " / " +
                                                   num("%.4f px", in.std_center_px));
  } else {
    row("uncertainty", in.uncertainty_error.empty()
                           ? "not estimated"
                           : "not estimated: " + Escape(in.uncertainty_error));
  }
  h += "</table>\n";

  h += "<h2>Pictures</h2>\n";
  for (const auto& p : pictures) {
    h += "<figure>\n<img src=\"" + Escape(p.file_name) + "\" width=\"" +
         std::to_string(p.image.cols) + "\" height=\"" + std::to_string(p.image.rows) +
         "\" alt=\"" + Escape(p.title) + "\">\n";
    h += "<figcaption>" + Escape(p.title) + ": " + Escape(p.caption) + "</figcaption>\n</figure>\n";
  }

  h += "<h2>Views</h2>\n<table>\n<tr><th>#</th><th>image</th><th>corners</th><th>RMS (px)</th>"
       "<th>held-out RMS (px)</th></tr>\n";
  for (size_t i = 0; i < in.views.size(); ++i) {
    const auto& v = in.views[i];
    h += "<tr><td class=\"n\">" + std::to_string(i) + "</td><td>" + Escape(v.name) +
         "</td><td class=\"n\">" + std::to_string(v.num_corners) + "</td><td class=\"n\">" +
         num("%.4f", v.rms_px) + "</td><td class=\"n\">" +
         (v.held_out_rms_px ? num("%.4f", *v.held_out_rms_px) : "") + "</td></tr>\n";
  }
  h += "</table>\n<p><small>Written by calibd report.</small></p>\n</body>\n</html>\n";
  return h;
}

bool BuildReport(const ReportInput& input, const cv::Mat& sample, const std::string& sample_name,
                 const ReportOptions& options, Report* report, std::string* error) {
  if (const auto e = options.Validate(); !e.empty()) {
    *error = e.front();
    for (size_t i = 1; i < e.size(); ++i) *error += "; " + e[i];
    return false;
  }
  if (input.image_size.width <= 0 || input.image_size.height <= 0) {
    *error = "image size " + std::to_string(input.image_size.width) + "x" +
             std::to_string(input.image_size.height) + ": must be positive";
    return false;
  }
  if (!sample.empty()) {
    if (sample.cols != input.image_size.width || sample.rows != input.image_size.height) {
      *error = "sample image '" + sample_name + "' is " + std::to_string(sample.cols) + "x" +
               std::to_string(sample.rows) + ", the calibration's images are " +
               std::to_string(input.image_size.width) + "x" +
               std::to_string(input.image_size.height);
      return false;
    }
    if ((sample.depth() != CV_8U && sample.depth() != CV_16U) ||
        (sample.channels() != 1 && sample.channels() != 3)) {
      *error = "sample image '" + sample_name + "': must be 8 or 16 bit, 1 or 3 channels";
      return false;
    }
  }
  Report r;
  const bool observed = std::any_of(input.views.begin(), input.views.end(),
                                    [](const ReportView& v) { return !v.residuals_px.empty(); });
  r.pictures.push_back({kReportCoverageFile, "Coverage",
                        "every view's corners over the image frame, and how many corners fell in "
                        "each cell of a " +
                            std::to_string(options.coverage_cols) + "x" +
                            std::to_string(options.coverage_rows) +
                            " grid; empty cells are where the calibration extrapolates",
                        DrawCoverage(input, options)});
  r.pictures.push_back({kReportResidualsFile, "Residuals",
                        observed ? "each corner's reprojection residual, scaled up (see the scale "
                                   "bar); a pattern (swirls, all pointing one way) means the "
                                   "model misses something, noise means it does not"
                                 : "no per-corner observations in the calibration; run calibd "
                                   "report with --images DIR to draw them",
                        DrawResiduals(input, options)});
  r.pictures.push_back({kReportErrorBarsFile, "Per-view error",
                        "RMS reprojection error of each view in the fit, and held out of it when "
                        "validation ran; a view far above the others is suspect",
                        DrawViewErrors(input, options)});
  r.pictures.push_back({kReportUncertaintyFile, "Projection uncertainty",
                        "1-sigma uncertainty of where a distant point projects, across the "
                        "image, from the calibration's covariance",
                        DrawUncertaintyMap(input, options)});
  r.pictures.push_back({kReportUndistortedFile, sample.empty() ? "Distortion" : "Undistorted view",
                        sample.empty() ? "straight lines and how this lens images them (no "
                                         "sample image was given)"
                                       : "'" + sample_name + "' with the distortion removed",
                        DrawUndistorted(input, sample, sample_name, options)});
  r.html = ReportHtml(input, r.pictures);
  *report = std::move(r);
  return true;
}

}  // namespace calibd
