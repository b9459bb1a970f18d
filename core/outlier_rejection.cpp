#include "core/outlier_rejection.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "core/internal/option_checks.h"
#include "core/validation.h"

namespace calibd {
namespace {

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + mid, v.end());
  double m = v[mid];
  if (v.size() % 2 == 0) m = 0.5 * (m + *std::max_element(v.begin(), v.begin() + mid));
  return m;
}

std::string Format(const char* format, double a, double b = 0, double c = 0) {
  char buf[200];
  std::snprintf(buf, sizeof(buf), format, a, b, c);
  return buf;
}

// The state of the rejection: which views and corners are in, and the fit to them.
struct State {
  std::vector<bool> view_used;
  std::vector<std::vector<bool>> corner_used;
};

std::vector<double> ResidualNorms(const CalibrationView& view, const CameraIntrinsics& intrinsics,
                                  const Pose& pose) {
  std::vector<double> norms(view.NumPoints());
  for (int k = 0; k < view.NumPoints(); ++k) {
    norms[k] =
        (ProjectBoardPoint(intrinsics, pose, view.p_in_board[k]) - view.corners_px[k]).norm();
  }
  return norms;
}

}  // namespace

std::vector<std::string> OutlierOptions::Validate() const {
  internal::OptionChecks c("outliers.");
  c.InRange("corner_k_sigma", corner_k_sigma, 2, 100, "must be in [2, 100]");
  c.InRange("corner_min_threshold_px", corner_min_threshold_px, 0, 1e300, "must be >= 0");
  c.InRange("view_k_mad", view_k_mad, 1e-300, 1e300, "must be > 0");
  c.InRange("view_min_excess_px", view_min_excess_px, 0, 1e300, "must be >= 0");
  c.InRange("view_min_ratio", view_min_ratio, 1, 1e300, "must be >= 1");
  c.InRange("view_max_rejected_corner_fraction", view_max_rejected_corner_fraction, 1e-300, 1,
            "must be in (0, 1]");
  c.InRange("max_rejected_view_fraction", max_rejected_view_fraction, 0, 1 - 1e-12,
            "must be in [0, 1)");
  c.InRange("max_rounds", max_rounds, 1, 100, "must be in [1, 100]");
  return c.Take();
}

double OutlierResult::CornerFraction() const {
  return num_corners_considered > 0 ? static_cast<double>(corners.size()) / num_corners_considered
                                    : 0.0;
}

int OutlierResult::NumCornersUsed() const {
  int n = 0;
  for (size_t v = 0; v < corner_used.size(); ++v) {
    if (!view_used[v]) continue;
    n += static_cast<int>(std::count(corner_used[v].begin(), corner_used[v].end(), true));
  }
  return n;
}

CalibrationData OutlierResult::Apply(const CalibrationData& data,
                                     std::vector<int>* used_views) const {
  CalibrationData out;
  out.image_size = data.image_size;
  out.board = data.board;
  out.charuco = data.charuco;
  used_views->clear();
  for (size_t v = 0; v < data.views.size(); ++v) {
    if (v < view_used.size() && !view_used[v]) continue;
    const CalibrationView& in = data.views[v];
    CalibrationView view;
    view.name = in.name;
    for (int k = 0; k < in.NumPoints(); ++k) {
      if (v < corner_used.size() && !corner_used[v][k]) continue;
      view.p_in_board.push_back(in.p_in_board[k]);
      view.corners_px.push_back(in.corners_px[k]);
      if (!in.corner_ids.empty()) view.corner_ids.push_back(in.corner_ids[k]);
    }
    out.views.push_back(std::move(view));
    used_views->push_back(static_cast<int>(v));
  }
  return out;
}

void to_json(nlohmann::json& j, const OutlierResult& r) {
  nlohmann::json corners = nlohmann::json::array();
  for (const auto& c : r.corners) {
    corners.push_back({{"image", c.image},
                       {"view", c.view},
                       {"corner", c.corner},
                       {"corner_id", c.corner_id},
                       {"residual_px", c.residual_px},
                       {"reason", c.reason}});
  }
  nlohmann::json views = nlohmann::json::array();
  for (const auto& v : r.views) {
    views.push_back({{"image", v.image},
                     {"view", v.view},
                     {"held_out_rms_px", v.held_out_rms_px},
                     {"median_held_out_rms_px", v.median_held_out_rms_px},
                     {"rejected_corner_fraction", v.rejected_corner_fraction},
                     {"reason", v.reason}});
  }
  j = nlohmann::json{{"run", r.run},
                     {"rounds", r.rounds},
                     {"sigma_px", r.sigma_px},
                     {"threshold_px", r.threshold_px},
                     {"rms_before_px", r.rms_before_px},
                     {"rms_after_px", r.rms_after_px},
                     {"num_corners_total", r.num_corners_total},
                     {"num_corners_considered", r.num_corners_considered},
                     {"num_corners_rejected", r.corners.size()},
                     {"corner_fraction", r.CornerFraction()},
                     {"num_views_rejected", r.views.size()},
                     {"corners", corners},
                     {"views", views},
                     {"warnings", r.warnings}};
  if (!r.error.empty()) j["error"] = r.error;
}

double RobustSigmaPx(std::vector<double> norms, int num_parameters) {
  if (norms.empty()) return 0.0;
  const double n2 = 2.0 * norms.size();
  const double dof_factor = n2 > num_parameters ? std::sqrt(n2 / (n2 - num_parameters)) : 1.0;
  return Median(std::move(norms)) / std::sqrt(2.0 * std::log(2.0)) * dof_factor;
}

OutlierResult RejectOutliers(const CalibrationData& data, const IntrinsicsMask& mask,
                             const OutlierOptions& options, const LmOptions& lm,
                             CameraIntrinsics* intrinsics, std::vector<Pose>* poses,
                             std::stop_token stop) {
  OutlierResult r;
  if (const auto e = options.Validate(); !e.empty()) {
    r.error = e.front();
    return r;
  }
  const int n = static_cast<int>(data.views.size());
  if (static_cast<int>(poses->size()) != n) {
    r.error =
        "poses: " + std::to_string(poses->size()) + " given for " + std::to_string(n) + " views";
    return r;
  }
  r.run = true;
  r.num_corners_total = data.NumPoints();
  r.rms_before_px =
      std::sqrt(TotalSse(data, *intrinsics, *poses) / std::max(1, r.num_corners_total));
  r.view_used.assign(n, true);
  r.corner_used.resize(n);
  for (int v = 0; v < n; ++v) r.corner_used[v].assign(data.views[v].NumPoints(), true);
  const int num_free = mask.NumFree();

  // Refits the used corners, warm-started from the current fit.
  auto refit = [&]() {
    std::vector<int> used;
    const CalibrationData clean = r.Apply(data, &used);
    std::vector<Pose> used_poses = CalibrationData::SelectViews(*poses, used);
    CameraIntrinsics trial = *intrinsics;
    const LmSummary s = RefineLm(clean, mask, lm, &trial, &used_poses, stop);
    ++r.rounds;
    if (!s.usable) {
      r.error = "refit after rejecting outliers failed: " + s.BriefReport();
      return false;
    }
    *intrinsics = trial;
    for (size_t i = 0; i < used.size(); ++i) (*poses)[used[i]] = used_poses[i];
    return true;
  };
  // Re-judges every corner of the used views under the current fit; true if anything changed.
  auto judge_corners = [&]() {
    std::vector<std::vector<double>> norms(n);
    std::vector<double> used_norms;
    int num_views = 0;
    for (int v = 0; v < n; ++v) {
      if (!r.view_used[v]) continue;
      ++num_views;
      norms[v] = ResidualNorms(data.views[v], *intrinsics, (*poses)[v]);
      for (size_t k = 0; k < norms[v].size(); ++k) {
        if (r.corner_used[v][k]) used_norms.push_back(norms[v][k]);
      }
    }
    r.sigma_px = RobustSigmaPx(used_norms, num_free + 6 * num_views);
    r.threshold_px = std::max(options.corner_k_sigma * r.sigma_px, options.corner_min_threshold_px);
    bool changed = false;
    for (int v = 0; v < n; ++v) {
      if (!r.view_used[v]) continue;
      for (size_t k = 0; k < norms[v].size(); ++k) {
        const bool in = !options.reject_corners || norms[v][k] <= r.threshold_px;
        changed = changed || in != r.corner_used[v][k];
        r.corner_used[v][k] = in;
      }
    }
    return changed;
  };

  const int max_views_rejected =
      static_cast<int>(std::floor(options.max_rejected_view_fraction * n + 1e-9));
  bool done = false;
  while (!done && !stop.stop_requested()) {
    // Corners, to a fixed point.
    while (judge_corners()) {
      if (r.rounds >= options.max_rounds) {
        r.warnings.push_back("outlier rejection stopped after " + std::to_string(r.rounds) +
                             " refits (outliers.max_rounds) before the rejected set settled");
        done = true;
        break;
      }
      if (!refit()) return r;
    }
    if (done || !options.reject_views) break;
    // Views.
    std::vector<int> used;
    const CalibrationData clean = r.Apply(data, &used);
    if (static_cast<int>(used.size()) < 4 || static_cast<int>(r.views.size()) >= max_views_rejected)
      break;
    ValidationOptions vo;
    vo.lm = lm;
    vo.split_half = false;
    const ValidationResult held = ValidateCalibration(
        clean, mask, *intrinsics, CalibrationData::SelectViews(*poses, used), vo);
    if (!held.ok) {
      r.warnings.push_back("view test skipped: " + held.error);
      break;
    }
    std::vector<double> rms;
    for (const auto& h : held.views) rms.push_back(h.rms_px);
    const double median = Median(rms);
    std::vector<double> dev;
    for (double x : rms) dev.push_back(std::abs(x - median));
    const double robust_std = 1.4826 * Median(dev);
    const double limit =
        median + std::max(options.view_k_mad * robust_std, options.view_min_excess_px);
    // The worst offender: a view that lost too many corners first (its held-out RMS over the
    // few corners left says little), then the highest held-out RMS beyond the limit.
    int worst = -1;
    std::string reason;
    double worst_lost = options.view_max_rejected_corner_fraction;
    for (size_t i = 0; i < used.size(); ++i) {
      const int total = data.views[used[i]].NumPoints();
      const double lost =
          1.0 - static_cast<double>(clean.views[i].NumPoints()) / std::max(1, total);
      if (lost > worst_lost) {
        worst = static_cast<int>(i);
        worst_lost = lost;
        reason = Format("%.0f%% of its corners are beyond the corner threshold (limit %.0f%%)",
                        100 * lost, 100 * options.view_max_rejected_corner_fraction);
      }
    }
    if (worst < 0 && median > 0) {
      double worst_ratio = options.view_min_ratio;
      for (size_t i = 0; i < used.size(); ++i) {
        const double ratio = rms[i] / median;
        if (rms[i] > limit && ratio > worst_ratio) {
          worst = static_cast<int>(i);
          worst_ratio = ratio;
          reason = Format("held-out RMS %.4g px is %.3g times the views' median %.4g px", rms[i],
                          ratio, median) +
                   Format(" (limit: above %.4g px and %.3g times)", limit, options.view_min_ratio);
        }
      }
    }
    if (worst < 0) break;
    const int v = used[worst];
    const int total = data.views[v].NumPoints();
    r.views.push_back(
        {v, data.views[v].name, rms[worst], median,
         1.0 - static_cast<double>(clean.views[worst].NumPoints()) / std::max(1, total), reason});
    r.view_used[v] = false;
    r.corner_used[v].assign(total, true);  // the view is rejected, not its corners one by one
    if (r.rounds >= options.max_rounds) {
      r.warnings.push_back("outlier rejection stopped after " + std::to_string(r.rounds) +
                           " refits (outliers.max_rounds)");
      if (!refit()) return r;
      break;
    }
    if (!refit()) return r;
  }

  // The report: rejected corners of the used views, under the final fit.
  for (int v = 0; v < n; ++v) {
    if (!r.view_used[v]) {
      const CalibrationData one = data.Subset({v});
      std::vector<Pose> pose = {(*poses)[v]};
      RefinePoses(one, *intrinsics, lm, &pose);
      (*poses)[v] = pose[0];
      continue;
    }
    r.num_corners_considered += data.views[v].NumPoints();
    const std::vector<double> norms = ResidualNorms(data.views[v], *intrinsics, (*poses)[v]);
    for (size_t k = 0; k < norms.size(); ++k) {
      if (r.corner_used[v][k]) continue;
      r.corners.push_back(
          {v, data.views[v].name, static_cast<int>(k), data.views[v].CornerId(static_cast<int>(k)),
           norms[k], Format("residual %.3g px > threshold %.3g px", norms[k], r.threshold_px)});
    }
  }
  std::vector<int> used;
  const CalibrationData clean = r.Apply(data, &used);
  r.rms_after_px =
      std::sqrt(TotalSse(clean, *intrinsics, CalibrationData::SelectViews(*poses, used)) /
                std::max(1, clean.NumPoints()));
  if (stop.stop_requested()) r.warnings.push_back("outlier rejection cancelled");
  r.ok = true;
  return r;
}

}  // namespace calibd
