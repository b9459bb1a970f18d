#include "core/model_selection.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <numeric>
#include <optional>
#include <set>

#include "core/calibration.h"

namespace calibd {
namespace {

std::string Format(const char* format, double value) {
  char text[64];
  std::snprintf(text, sizeof(text), format, value);
  return text;
}

// Simplicity order: fewer free parameters first, then the order of `candidates`.
std::vector<int> SimplestFirst(const std::vector<ModelCandidate>& candidates) {
  std::vector<int> order(candidates.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
    return candidates[a].num_free_parameters < candidates[b].num_free_parameters;
  });
  return order;
}

}  // namespace

std::vector<std::string> ModelSelectionOptions::Validate() const {
  std::vector<std::string> e;
  const std::string p = "model_selection.";
  if (candidates.empty()) e.push_back(p + "candidates: must name at least one model");
  std::set<LensModel> seen;
  for (const LensModel m : candidates) {
    if (!seen.insert(m).second) {
      e.push_back(p + "candidates: " + LensModelName(m) + " is named twice");
    }
  }
  if (!(significance_sigma > 0)) {
    e.push_back(p + "significance_sigma = " + Format("%g", significance_sigma) + ": must be > 0");
  }
  if (!(min_relative_excess >= 0 && min_relative_excess < 1)) {
    e.push_back(p + "min_relative_excess = " + Format("%g", min_relative_excess) +
                ": must be in [0, 1)");
  }
  if (!(max_split_half_ratio >= 1)) {
    e.push_back(p + "max_split_half_ratio = " + Format("%g", max_split_half_ratio) +
                ": must be >= 1");
  }
  if (!(split_half_tolerance >= 1)) {
    e.push_back(p + "split_half_tolerance = " + Format("%g", split_half_tolerance) +
                ": must be >= 1");
  }
  return e;
}

ModelSelection JudgeCandidates(std::vector<ModelCandidate> candidates,
                               const std::vector<std::vector<HeldOutView>>& held_out_views,
                               const ModelSelectionOptions& options) {
  ModelSelection s;
  const int n = static_cast<int>(candidates.size());
  const std::vector<int> simplest_first = SimplestFirst(candidates);
  int best = -1;
  for (int i = 0; i < n; ++i) {
    const ModelCandidate& c = candidates[i];
    if (!c.usable || !c.validated) continue;
    if (best < 0 || c.held_out_rms_px < candidates[best].held_out_rms_px) best = i;
  }
  if (best < 0) {
    // Nothing to compare: the first usable candidate in simplicity order, else the first.
    for (const int i : simplest_first) {
      candidates[i].assessment = candidates[i].usable ? "not validated: " + candidates[i].error
                                                      : "not usable: " + candidates[i].error;
    }
    int pick = -1;
    for (const int i : simplest_first) {
      if (candidates[i].usable) {
        pick = i;
        break;
      }
    }
    if (pick < 0 && n > 0) pick = 0;
    if (pick >= 0) {
      s.chosen = s.best_held_out = candidates[pick].model;
      s.reason = std::string(LensModelName(s.chosen)) +
                 (candidates[pick].usable
                      ? ": no candidate could be validated on held-out views; the simplest usable "
                        "fit is kept"
                      : ": no candidate gave a usable fit");
    }
    s.candidates = std::move(candidates);
    return s;
  }
  s.best_held_out = candidates[best].model;
  std::map<std::string, HeldOutView> best_views;
  for (const HeldOutView& v : held_out_views[best]) best_views[v.name] = v;
  // The halves are judged against the most self-consistent validated candidate's.
  double min_ratio = HUGE_VAL;
  for (const ModelCandidate& c : candidates) {
    if (c.usable && c.validated && c.split_half_run)
      min_ratio = std::min(min_ratio, c.split_half_ratio);
  }
  const double ratio_limit =
      std::isfinite(min_ratio)
          ? std::max(options.max_split_half_ratio, min_ratio * options.split_half_tolerance)
          : HUGE_VAL;

  for (int i = 0; i < n; ++i) {
    ModelCandidate& c = candidates[i];
    c.held_out_excess = c.excess_sigma = 0.0;
    c.num_views_compared = 0;
    c.adequate = false;
    if (!c.usable) {
      c.assessment = "not usable: " + c.error;
      continue;
    }
    if (!c.validated) {
      c.assessment = "not validated: " + c.error;
      continue;
    }
    // Per view: the held-out squared error this candidate adds (its size) and the log of its
    // held-out RMS over the best's (its significance: scale-free, so that a few hard views do
    // not drown a difference every view shows).
    std::vector<double> d, log_ratio;
    double base = 0.0;
    for (const HeldOutView& v : held_out_views[i]) {
      const auto it = best_views.find(v.name);
      if (it == best_views.end()) continue;
      const int points = std::min(v.num_points, it->second.num_points);
      if (points <= 0) continue;
      d.push_back(points * (v.rms_px * v.rms_px - it->second.rms_px * it->second.rms_px));
      base += points * it->second.rms_px * it->second.rms_px;
      if (v.rms_px > 0 && it->second.rms_px > 0) {
        log_ratio.push_back(std::log(v.rms_px / it->second.rms_px));
      }
    }
    c.num_views_compared = static_cast<int>(d.size());
    const double sum = std::accumulate(d.begin(), d.end(), 0.0);
    c.held_out_excess = base > 0 ? sum / base : 0.0;
    if (log_ratio.size() >= 2) {
      const double n_views = static_cast<double>(log_ratio.size());
      const double mean = std::accumulate(log_ratio.begin(), log_ratio.end(), 0.0) / n_views;
      double var = 0.0;
      for (const double x : log_ratio) var += (x - mean) * (x - mean);
      var /= (n_views - 1);
      const double se = std::sqrt(var / n_views);
      // Identical errors on every view: no difference at all, or a certain one.
      c.excess_sigma = se > 0 ? mean / se : (mean > 0 ? 1e9 : 0.0);
    }
    const bool held_out_ok = i == best || c.excess_sigma <= options.significance_sigma ||
                             c.held_out_excess < options.min_relative_excess;
    const bool halves_ok = !c.split_half_run || c.split_half_ratio <= ratio_limit;
    c.adequate = held_out_ok && halves_ok;
    std::string why;
    if (i == best) {
      why = "the lowest held-out RMS";
    } else if (!held_out_ok) {
      why = "held-out error " + Format("%+.1f%%", 100 * c.held_out_excess) + " above " +
            LensModelName(s.best_held_out) + "'s, " + Format("%.1f", c.excess_sigma) +
            " sigma over " + std::to_string(c.num_views_compared) + " views: significantly worse";
    } else {
      why = "held-out error " + Format("%+.1f%%", 100 * c.held_out_excess) + " of " +
            LensModelName(s.best_held_out) + "'s (" + Format("%.1f", c.excess_sigma) +
            " sigma): not significantly worse";
    }
    if (c.split_half_run) {
      why += std::string("; halves differ ") + Format("%.3f", c.split_half_difference_px) +
             " px, " + Format("%.2f", c.split_half_ratio) + " x their noise" +
             (halves_ok ? "" : " (more than " + Format("%.2f", ratio_limit) + ": inconsistent)");
    }
    c.assessment = why;
  }

  int chosen = -1;
  for (const int i : simplest_first) {
    if (candidates[i].adequate) {
      chosen = i;
      break;
    }
  }
  if (chosen < 0) {
    chosen = best;
    s.reason = std::string(LensModelName(candidates[best].model)) +
               ": no candidate is adequate (every one's halves disagree beyond their noise); the "
               "lowest held-out RMS is kept";
  } else {
    const ModelCandidate& c = candidates[chosen];
    std::string simpler;
    for (const int i : simplest_first) {
      if (i == chosen) break;
      if (!simpler.empty()) simpler += ", ";
      simpler += LensModelName(candidates[i].model);
    }
    s.reason = std::string(LensModelName(c.model)) + ": the simplest adequate model (" +
               std::to_string(c.num_free_parameters) + " parameters, held-out RMS " +
               Format("%.4f", c.held_out_rms_px) + " px" +
               (chosen == best ? ", the lowest"
                               : std::string(", not significantly worse than ") +
                                     LensModelName(s.best_held_out) + "'s " +
                                     Format("%.4f", candidates[best].held_out_rms_px) + " px") +
               ")" + (simpler.empty() ? "" : "; simpler and not adequate: " + simpler);
  }
  s.chosen = candidates[chosen].model;
  s.candidates = std::move(candidates);
  return s;
}

std::string ModelSelectionTable(const ModelSelection& s) {
  std::string out =
      "model       params  train RMS  held-out   excess   sigma  halves px  ratio  adequate\n";
  for (const ModelCandidate& c : s.candidates) {
    char line[256];
    if (!c.usable || !c.validated) {
      std::snprintf(line, sizeof(line), "%-11s %6d  %s\n", LensModelName(c.model),
                    c.num_free_parameters, c.assessment.c_str());
    } else {
      std::snprintf(line, sizeof(line), "%-11s %6d  %9.4f  %8.4f  %+6.1f%%  %6.1f  %9s  %5s  %s\n",
                    LensModelName(c.model), c.num_free_parameters, c.training_rms_px,
                    c.held_out_rms_px, 100 * c.held_out_excess, c.excess_sigma,
                    c.split_half_run ? Format("%.4f", c.split_half_difference_px).c_str() : "-",
                    c.split_half_run ? Format("%.2f", c.split_half_ratio).c_str() : "-",
                    c.adequate ? (c.model == s.chosen ? "yes, chosen" : "yes") : "no");
    }
    out += line;
  }
  out += "chosen: " + s.reason + "\n";
  return out;
}

void to_json(nlohmann::json& j, const ModelCandidate& c) {
  j = {{"model", c.model},
       {"usable", c.usable},
       {"num_free_parameters", c.num_free_parameters},
       {"verdict", c.verdict},
       {"training_rms_px", c.training_rms_px},
       {"validated", c.validated},
       {"held_out_rms_px", c.held_out_rms_px},
       {"split_half_run", c.split_half_run},
       {"split_half_difference_px", c.split_half_difference_px},
       {"split_half_predicted_px", c.split_half_predicted_px},
       {"split_half_ratio", c.split_half_ratio},
       {"held_out_excess", c.held_out_excess},
       {"excess_sigma", c.excess_sigma},
       {"num_views_compared", c.num_views_compared},
       {"adequate", c.adequate},
       {"assessment", c.assessment}};
  if (!c.error.empty()) j["error"] = c.error;
}

// A model name, strictly (LensModel's from_json maps an unknown name to opencv5).
LensModel ReadModel(const nlohmann::json& j, const char* key) {
  const nlohmann::json& v = j.at(key);
  const std::optional<LensModel> m =
      v.is_string() ? ParseLensModel(v.get<std::string>()) : std::nullopt;
  if (!m) {
    throw nlohmann::json::other_error::create(
        501, std::string(key) + ": " + v.dump() + " is not a lens model", &v);
  }
  return *m;
}

void from_json(const nlohmann::json& j, ModelCandidate& c) {
  c.model = ReadModel(j, "model");
  j.at("usable").get_to(c.usable);
  j.at("num_free_parameters").get_to(c.num_free_parameters);
  j.at("verdict").get_to(c.verdict);
  j.at("training_rms_px").get_to(c.training_rms_px);
  j.at("validated").get_to(c.validated);
  j.at("held_out_rms_px").get_to(c.held_out_rms_px);
  j.at("split_half_run").get_to(c.split_half_run);
  j.at("split_half_difference_px").get_to(c.split_half_difference_px);
  j.at("split_half_predicted_px").get_to(c.split_half_predicted_px);
  j.at("split_half_ratio").get_to(c.split_half_ratio);
  j.at("held_out_excess").get_to(c.held_out_excess);
  j.at("excess_sigma").get_to(c.excess_sigma);
  j.at("num_views_compared").get_to(c.num_views_compared);
  j.at("adequate").get_to(c.adequate);
  j.at("assessment").get_to(c.assessment);
  c.error = j.value("error", std::string());
}

void to_json(nlohmann::json& j, const ModelSelection& s) {
  j = {{"chosen", s.chosen},
       {"best_held_out", s.best_held_out},
       {"reason", s.reason},
       {"candidates", s.candidates}};
}

void from_json(const nlohmann::json& j, ModelSelection& s) {
  s.chosen = ReadModel(j, "chosen");
  s.best_held_out = ReadModel(j, "best_held_out");
  j.at("reason").get_to(s.reason);
  j.at("candidates").get_to(s.candidates);
}

CalibrationResult CalibrateSelectingModel(const CalibrationData& data,
                                          const CalibrationOptions& options,
                                          const ModelSelectionOptions& selection,
                                          Executor* executor, const CalibrationCallback& callback,
                                          std::stop_token stop) {
  std::vector<std::string> errors = selection.Validate();
  if (options.method == CalibrationMethod::kPaper) {
    errors.push_back(
        "calibration.model = auto: the paper method fits the seed's opencv5 only; choose "
        "lm, qpso or hybrid to select a model");
  }
  if (!errors.empty()) {
    CalibrationResult r;
    r.termination = CalibrationTermination::kInvalidInput;
    r.method = options.method;
    for (const std::string& e : errors) r.error += (r.error.empty() ? "" : "; ") + e;
    return r;
  }
  std::vector<CalibrationResult> fits;
  std::vector<ModelCandidate> candidates;
  std::vector<std::vector<HeldOutView>> held_out;
  for (const LensModel model : selection.candidates) {
    CalibrationOptions o = options;
    o.model = model;
    o.validate = true;
    o.estimate_uncertainty = true;
    o.initial_intrinsics.reset();
    const std::string prefix = std::string(LensModelName(model)) + ": ";
    CalibrationCallback cb;
    if (callback) {
      cb = [&](const CalibrationProgress& p) {
        CalibrationProgress q = p;
        q.phase = prefix + p.phase;
        callback(q);
      };
    }
    CalibrationResult r = Calibrate(data, o, executor, cb, stop);
    if (r.termination == CalibrationTermination::kInvalidInput) return r;  // the data's fault
    if (r.termination == CalibrationTermination::kCancelled) return r;
    ModelCandidate c;
    c.model = model;
    c.usable = r.usable;
    c.error = r.usable ? r.validation.error : r.error;
    c.num_free_parameters = static_cast<int>(r.free_parameters.size());
    c.verdict = r.verdict.Name();
    c.training_rms_px = r.rms_px;
    c.validated = r.usable && r.validation.ok;
    c.held_out_rms_px = r.validation.held_out_rms_px;
    c.split_half_run = r.validation.split_half_run;
    c.split_half_difference_px = r.validation.split_half_difference_px;
    c.split_half_predicted_px = r.validation.split_half_predicted_px;
    c.split_half_ratio = r.validation.split_half_ratio;
    candidates.push_back(std::move(c));
    held_out.push_back(r.validation.views);
    fits.push_back(std::move(r));
  }
  ModelSelection s = JudgeCandidates(std::move(candidates), held_out, selection);
  size_t k = 0;
  while (k + 1 < fits.size() && selection.candidates[k] != s.chosen) ++k;
  CalibrationResult out = std::move(fits[k]);
  out.model_selection = std::move(s);
  return out;
}

}  // namespace calibd
