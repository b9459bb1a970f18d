#include "core/quality_gate.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "core/internal/option_checks.h"

namespace calibd {
namespace {

std::string Format(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.4g", v);
  return buf;
}

GateCheck Compare(const std::string& figure, double value, double limit, bool at_most) {
  GateCheck c;
  c.figure = figure;
  c.value = value;
  c.limit = limit;
  c.rule = at_most ? "<=" : ">=";
  c.passed = at_most ? value <= limit : value >= limit;
  c.message = figure + " = " + Format(value) + (c.passed ? ": within " : ": must be ") + c.rule +
              " " + Format(limit);
  return c;
}

// A check whose figure was not computed: it fails, saying why.
GateCheck NotComputed(const std::string& figure, double limit, bool at_most,
                      const std::string& why) {
  GateCheck c;
  c.figure = figure;
  c.limit = limit;
  c.rule = at_most ? "<=" : ">=";
  c.passed = false;
  c.message = figure + ": not computed (" + (why.empty() ? "no reason given" : why) + ")";
  return c;
}

}  // namespace

std::vector<std::string> QualityGateOptions::Validate() const {
  internal::OptionChecks c("gate.");
  c.InRange("min_views", min_views, 0, 1e9, "must be >= 0");
  c.InRange("min_coverage", min_coverage, 0, 1, "must be in [0, 1]");
  c.InRange("coverage_cols", coverage_cols, 1, 64, "must be in [1, 64]");
  c.InRange("coverage_rows", coverage_rows, 1, 64, "must be in [1, 64]");
  c.InRange("max_held_out_rms_px", max_held_out_rms_px, 1e-300, 1e300, "must be > 0");
  c.InRange("max_held_out_over_training", max_held_out_over_training, 1, 1e300, "must be >= 1");
  c.InRange("max_corner_projection_std_px", max_corner_projection_std_px, 1e-300, 1e300,
            "must be > 0");
  c.InRange("max_outlier_corner_fraction", max_outlier_corner_fraction, 0, 1, "must be in [0, 1]");
  c.InRange("max_rejected_view_fraction", max_rejected_view_fraction, 0, 1, "must be in [0, 1]");
  return c.Take();
}

std::vector<GateCheck> QualityVerdict::Reasons() const {
  std::vector<GateCheck> out;
  for (const auto& c : checks) {
    if (!c.passed) out.push_back(c);
  }
  return out;
}

std::optional<std::string> VerdictReasonMessage(const nlohmann::json& reason) {
  if (reason.is_string()) return reason.get<std::string>();
  if (reason.is_object()) {
    const auto it = reason.find("message");
    if (it != reason.end() && it->is_string()) return it->get<std::string>();
  }
  return std::nullopt;
}

std::string VerdictReasonText(const nlohmann::json& reason) {
  if (auto message = VerdictReasonMessage(reason)) return *message;
  // dump() escapes control characters and (with replace) invalid UTF-8, so the text is safe
  // to print; the cut keeps a huge entry from flooding a log.
  constexpr size_t kMaxBytes = 200;
  std::string text = reason.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  if (text.size() > kMaxBytes) text = text.substr(0, kMaxBytes) + "...";
  return text;
}

double ImageCoverage(const CalibrationData& data, int cols, int rows) {
  const int w = data.image_size.width, h = data.image_size.height;
  if (w <= 0 || h <= 0 || cols < 1 || rows < 1) return 0.0;
  std::vector<bool> hit(static_cast<size_t>(cols) * rows, false);
  for (const auto& view : data.views) {
    for (const auto& c : view.corners_px) {
      // Pixel centres span [0, w-1]; a pixel's area reaches 0.5 further either side.
      const double u = (c.x() + 0.5) / w, v = (c.y() + 0.5) / h;
      if (!(u >= 0 && u < 1 && v >= 0 && v < 1)) continue;
      hit[static_cast<size_t>(std::floor(v * rows)) * cols +
          static_cast<size_t>(std::floor(u * cols))] = true;
    }
  }
  return static_cast<double>(std::count(hit.begin(), hit.end(), true)) / hit.size();
}

QualityVerdict EvaluateQualityGate(const QualityFigures& f, const QualityGateOptions& o) {
  QualityVerdict v;
  v.evaluated = true;
  if (!f.usable) {
    GateCheck c;
    c.figure = "usable";
    c.rule = "==";
    c.limit = 1;
    c.message = "usable = false: the calibration produced no usable result";
    v.checks.push_back(c);
    v.pass = false;
    return v;
  }
  v.checks.push_back(Compare("views", f.num_views, o.min_views, false));
  v.checks.push_back(Compare("coverage", f.coverage, o.min_coverage, false));
  if (f.held_out_ok) {
    v.checks.push_back(Compare("held_out_rms_px", f.held_out_rms_px, o.max_held_out_rms_px, true));
    v.checks.push_back(Compare("held_out_over_training",
                               f.training_rms_px > 0 ? f.held_out_rms_px / f.training_rms_px : 0.0,
                               o.max_held_out_over_training, true));
  } else {
    v.checks.push_back(
        NotComputed("held_out_rms_px", o.max_held_out_rms_px, true, f.held_out_error));
    v.checks.push_back(NotComputed("held_out_over_training", o.max_held_out_over_training, true,
                                   f.held_out_error));
  }
  if (f.uncertainty_ok) {
    v.checks.push_back(Compare("corner_projection_std_px", f.corner_projection_std_px,
                               o.max_corner_projection_std_px, true));
  } else {
    v.checks.push_back(NotComputed("corner_projection_std_px", o.max_corner_projection_std_px, true,
                                   f.uncertainty_error));
  }
  v.checks.push_back(
      Compare("outlier_corner_fraction",
              f.num_corners_considered > 0
                  ? static_cast<double>(f.num_corners_rejected) / f.num_corners_considered
                  : 0.0,
              o.max_outlier_corner_fraction, true));
  v.checks.push_back(Compare(
      "rejected_view_fraction",
      f.num_views_total > 0 ? static_cast<double>(f.num_views_rejected) / f.num_views_total : 0.0,
      o.max_rejected_view_fraction, true));
  if (f.model_checked) {
    // The model's mapping must hold out to the image's farthest corner: valid radius >= image
    // radius (px from the principal point).
    GateCheck c =
        Compare("model_valid_radius_px", f.model_valid_radius_px, f.image_radius_px, false);
    c.passed = f.model_valid;
    if (!f.model_valid) c.message = f.model_problem;
    v.checks.push_back(c);
  }
  v.pass =
      std::all_of(v.checks.begin(), v.checks.end(), [](const GateCheck& c) { return c.passed; });
  return v;
}

}  // namespace calibd
