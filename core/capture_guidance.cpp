// CaptureScheduler::Guidance() and the guidance's JSON (core/capture_guidance.h).
#include "core/capture_guidance.h"

#include <algorithm>
#include <cmath>

#include "core/capture_scheduler.h"
#include "core/internal/option_checks.h"

namespace calibd {
namespace {

using internal::FormatG;

}  // namespace

CaptureGuidance CaptureScheduler::Guidance() const {
  CaptureGuidance g;
  g.num_kept = static_cast<int>(kept_.size());
  g.min_views = options_.min_views;
  g.frames_seen = frames_seen_;
  for (const auto& [r, name] : kRejectReasonNames) {
    if (r != RejectReason::kNone) g.rejected[name] = rejected_.at(r);
  }

  const int cols = options_.coverage_cols, rows = options_.coverage_rows;
  const double cw = static_cast<double>(image_size_.width) / cols;
  const double ch = static_cast<double>(image_size_.height) / rows;
  int border = 0, border_covered = 0;
  std::vector<CaptureGuidance::Region> missing_corner_cells, missing_edge_cells, missing_inner;
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      const bool on_border = r == 0 || c == 0 || r == rows - 1 || c == cols - 1;
      const bool hit = cell_hits_[r * cols + c] > 0;
      border += on_border;
      border_covered += on_border && hit;
      if (hit) continue;
      CaptureGuidance::Region region;
      region.row = r;
      region.col = c;
      region.u0 = c * cw - 0.5;
      region.v0 = r * ch - 0.5;
      region.u1 = (c + 1) * cw - 0.5;
      region.v1 = (r + 1) * ch - 0.5;
      const char* vert = r == 0 ? "top" : (r == rows - 1 ? "bottom" : nullptr);
      const char* horiz = c == 0 ? "left" : (c == cols - 1 ? "right" : nullptr);
      std::string name;
      if (vert && horiz) {
        name = std::string(vert) + "-" + horiz + " corner";
        region.name = name;
        missing_corner_cells.push_back(region);
      } else if (vert || horiz) {
        name = std::string(vert ? vert : horiz) + " edge";
        region.name = name;
        missing_edge_cells.push_back(region);
      } else {
        region.name = "interior";
        missing_inner.push_back(region);
      }
    }
  }
  for (auto* list : {&missing_corner_cells, &missing_edge_cells, &missing_inner}) {
    for (auto& region : *list) g.missing_regions.push_back(region);
  }
  g.coverage = coverage();
  g.border_coverage = border > 0 ? static_cast<double>(border_covered) / border : 1.0;

  for (const auto& t : kTiltDirections) {
    bool reached = false;
    for (const auto& k : kept_)
      reached = reached || TiltAlong(k.descriptor, t) >= options_.min_tilt_deg;
    if (!reached) g.missing_tilts.push_back(t.name);
  }
  double lo = 0, hi = 0;
  if (!kept_.empty()) {
    lo = 1e9;
    for (const auto& k : kept_) {
      lo = std::min(lo, k.descriptor.size);
      hi = std::max(hi, k.descriptor.size);
    }
  }
  const bool size_ok = !kept_.empty() && hi >= options_.min_size_ratio * lo;
  if (!size_ok) g.missing_distances = {"closer", "farther"};

  // Readiness.
  const bool views_ok = g.num_kept >= options_.min_views;
  const bool coverage_ok = g.coverage >= options_.min_coverage;
  const bool border_ok = g.border_coverage >= options_.min_border_coverage;
  const bool tilt_ok = g.missing_tilts.empty();
  bool uncertainty_ok = true;
  std::string uncertainty_missing;
  if (options_.max_focal_std_fraction > 0 || options_.max_principal_std_px > 0) {
    if (focal_std_fraction_ < 0) {
      uncertainty_ok = false;
      uncertainty_missing = "an intermediate calibration's uncertainty (none reported yet)";
    } else {
      if (options_.max_focal_std_fraction > 0 &&
          focal_std_fraction_ > options_.max_focal_std_fraction) {
        uncertainty_ok = false;
        uncertainty_missing = "focal length std " + FormatG(focal_std_fraction_) + " > " +
                              FormatG(options_.max_focal_std_fraction);
      }
      if (options_.max_principal_std_px > 0 && principal_std_px_ > options_.max_principal_std_px) {
        uncertainty_ok = false;
        uncertainty_missing += (uncertainty_missing.empty() ? "" : "; ") +
                               std::string("principal point std ") + FormatG(principal_std_px_) +
                               " px > " + FormatG(options_.max_principal_std_px) + " px";
      }
    }
  }
  g.ready = views_ok && coverage_ok && border_ok && tilt_ok && size_ok && uncertainty_ok;

  if (!views_ok) {
    g.missing.push_back("views: " + std::to_string(g.num_kept) + " of " +
                        std::to_string(options_.min_views));
  }
  if (!coverage_ok || !border_ok) {
    for (const auto& region : g.missing_regions) {
      g.missing.push_back("region r" + std::to_string(region.row) + "c" +
                          std::to_string(region.col) + " (" + region.name + ")");
    }
  }
  for (const auto& t : g.missing_tilts) {
    g.missing.push_back("tilt " + t + " >= " + FormatG(options_.min_tilt_deg) + " deg");
  }
  if (!size_ok) {
    g.missing.push_back("distance range: sizes span " + FormatG(lo > 0 ? hi / lo : 0.0) +
                        "x, need " + FormatG(options_.min_size_ratio) +
                        "x (closer and farther views)");
  }
  if (!uncertainty_ok) g.missing.push_back("uncertainty: " + uncertainty_missing);

  // The next pose: the most valuable missing thing first (image corners, then edges, then
  // tilts, then distance, then the interior).
  // A chessboard must stay whole in view: it is moved towards a region. A coded target
  // (ChArUco) gives corners with ids from part of the board, so the image's corners and edges
  // are reached by pushing the board partly out of the image there.
  auto MoveTowards = [&](const CaptureGuidance::Region& r) {
    const std::string cell = " (cell r" + std::to_string(r.row) + "c" + std::to_string(r.col) + ")";
    if (charuco_ && r.name != "interior") {
      return "push the board past the " + r.name + " of the image" + cell;
    }
    return "move the board towards the " + r.name + cell;
  };
  auto& s = g.next_pose;
  double median_size = 0.35;
  if (!kept_.empty()) {
    std::vector<double> sizes;
    for (const auto& k : kept_) sizes.push_back(k.descriptor.size);
    std::nth_element(sizes.begin(), sizes.begin() + sizes.size() / 2, sizes.end());
    median_size = sizes[sizes.size() / 2];
  }
  s.size = median_size;
  std::vector<std::string> text;
  const CaptureGuidance::Region* target = nullptr;
  if (!coverage_ok || !border_ok || !missing_corner_cells.empty()) {
    if (!g.missing_regions.empty()) target = &g.missing_regions.front();
  }
  if (target) {
    s.center_u_px = (target->u0 + target->u1) / 2;
    s.center_v_px = (target->v0 + target->v1) / 2;
    text.push_back(MoveTowards(*target));
  } else {
    s.center_u_px = (image_size_.width - 1) / 2.0;
    s.center_v_px = (image_size_.height - 1) / 2.0;
  }
  if (!g.missing_tilts.empty()) {
    for (const auto& t : kTiltDirections) {
      if (t.name != g.missing_tilts.front()) continue;
      (t.axis == 0 ? s.tilt_x_deg : s.tilt_y_deg) = t.sign * options_.target_tilt_deg;
      text.push_back(std::string(t.advice) + " (~" + FormatG(options_.target_tilt_deg) + " deg)");
    }
  }
  if (!size_ok && !kept_.empty()) {
    s.size = hi * options_.min_size_ratio;
    if (s.size > 0.9) s.size = lo / options_.min_size_ratio;
    text.push_back(s.size > hi ? "bring it closer" : "move it farther away");
  }
  if (!target && g.missing_tilts.empty() && size_ok && !views_ok && !g.missing_regions.empty()) {
    const auto& r = g.missing_regions.front();
    s.center_u_px = (r.u0 + r.u1) / 2;
    s.center_v_px = (r.v0 + r.v1) / 2;
    text.push_back(MoveTowards(r));
  }
  if (!views_ok && text.empty()) text.push_back("hold the board still at a new pose");
  s.valid = !g.ready;
  for (size_t i = 0; i < text.size(); ++i) s.text += (i ? ", " : "") + text[i];
  if (g.ready) s.text = "ready";
  return g;
}

void to_json(nlohmann::json& j, const CaptureGuidance& g) {
  nlohmann::json regions = nlohmann::json::array();
  for (const auto& r : g.missing_regions) {
    regions.push_back({{"row", r.row},
                       {"col", r.col},
                       {"name", r.name},
                       {"u0_px", r.u0},
                       {"v0_px", r.v0},
                       {"u1_px", r.u1},
                       {"v1_px", r.v1}});
  }
  j = {{"ready", g.ready},
       {"frames_seen", g.frames_seen},
       {"kept", g.num_kept},
       {"min_views", g.min_views},
       {"rejected", g.rejected},
       {"coverage", g.coverage},
       {"border_coverage", g.border_coverage},
       {"missing", g.missing},
       {"missing_regions", regions},
       {"missing_tilts", g.missing_tilts},
       {"missing_distances", g.missing_distances},
       {"next_pose",
        {{"valid", g.next_pose.valid},
         {"center_u_px", g.next_pose.center_u_px},
         {"center_v_px", g.next_pose.center_v_px},
         {"size", g.next_pose.size},
         {"tilt_x_deg", g.next_pose.tilt_x_deg},
         {"tilt_y_deg", g.next_pose.tilt_y_deg},
         {"text", g.next_pose.text}}}};
}

}  // namespace calibd
