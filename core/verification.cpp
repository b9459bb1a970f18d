#include "core/verification.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>

#include <Eigen/Cholesky>

#include "core/internal/option_checks.h"
#include "core/model_comparison.h"
#include "core/uncertainty.h"

namespace calibd {
namespace {

std::string Num(double v) { return internal::FormatG(v); }

std::string Fixed(const char* format, double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), format, v);
  return buf;
}

// log Q(a, x), Q the upper regularized incomplete gamma function: series below a + 1,
// Lentz's continued fraction above (Numerical Recipes' gser/gcf), kept in log space so that
// tails far below the smallest double are still ordered.
double LogUpperGamma(double a, double x) {
  if (x <= 0) return 0.0;
  const double log_prefix = -x + a * std::log(x) - std::lgamma(a);
  if (x < a + 1) {
    double term = 1.0 / a, sum = term;
    for (int n = 1; n < 100000; ++n) {
      term *= x / (a + n);
      sum += term;
      if (term < sum * 1e-17) break;
    }
    return std::log1p(-std::min(1.0, std::exp(log_prefix) * sum));
  }
  constexpr double kTiny = 1e-300;
  double b = x + 1 - a, c = 1 / kTiny, d = 1 / b, h = d;
  for (int i = 1; i < 100000; ++i) {
    const double an = -i * (i - a);
    b += 2;
    d = an * d + b;
    if (std::abs(d) < kTiny) d = kTiny;
    c = b + an / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1 / d;
    const double delta = d * c;
    h *= delta;
    if (std::abs(delta - 1) < 1e-16) break;
  }
  return log_prefix + std::log(h);
}

// log P(|N(0,1)| >= z) = log erfc(z / sqrt(2)); the asymptotic series where erfc underflows.
double LogTwoSidedNormalTail(double z) {
  const double t = z / std::sqrt(2.0);
  if (t < 20) return std::log(std::erfc(t));
  const double t2 = t * t;
  return -t2 - std::log(t * std::sqrt(M_PI)) +
         std::log1p(-1 / (2 * t2) + 3 / (4 * t2 * t2) - 15 / (8 * t2 * t2 * t2));
}

double Trace(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  return (a.array() * b.transpose().array()).sum();
}

}  // namespace

const char* VerdictName(Verdict verdict) { return internal::NameOf(kVerdictNames, verdict); }

std::vector<std::string> VerificationOptions::Validate() const {
  internal::OptionChecks c("verification.");
  const auto fail = [&](const std::string& field, double value, const std::string& rule) {
    c.Require(false, field, value, rule);
  };
  if (!(residual_ratio_degraded > 1) || !std::isfinite(residual_ratio_degraded)) {
    fail("residual_ratio_degraded", residual_ratio_degraded, "must be a finite number > 1");
  }
  if (!(residual_ratio_drifted > residual_ratio_degraded) ||
      !std::isfinite(residual_ratio_drifted)) {
    fail("residual_ratio_drifted", residual_ratio_drifted,
         "must be finite and > verification.residual_ratio_degraded = " +
             Num(residual_ratio_degraded));
  }
  if (!(degraded_sigma > 0) || !std::isfinite(degraded_sigma)) {
    fail("degraded_sigma", degraded_sigma, "must be a finite number > 0");
  }
  if (!(drifted_sigma >= degraded_sigma) || !std::isfinite(drifted_sigma)) {
    fail("drifted_sigma", drifted_sigma,
         "must be finite and >= verification.degraded_sigma = " + Num(degraded_sigma));
  }
  if (!(degraded_projection_px >= 0) || !std::isfinite(degraded_projection_px)) {
    fail("degraded_projection_px", degraded_projection_px, "must be a finite number >= 0");
  }
  if (!(drifted_projection_px >= degraded_projection_px) || !std::isfinite(drifted_projection_px)) {
    fail("drifted_projection_px", drifted_projection_px,
         "must be finite and >= verification.degraded_projection_px = " +
             Num(degraded_projection_px));
  }
  if (min_views_for_refit < 3) {
    fail("min_views_for_refit", min_views_for_refit, "must be >= 3");
  }
  c.Nest("verification.lm.", lm.Validate());
  return c.Take();
}

double ChiSquareSignificanceSigma(double chi2, int dof) {
  if (!(chi2 > 0) || dof < 1) return 0.0;
  if (!std::isfinite(chi2)) return std::numeric_limits<double>::infinity();
  const double log_p = LogUpperGamma(0.5 * dof, 0.5 * chi2);
  if (log_p >= 0) return 0.0;
  // log tail is decreasing in z: bracket, then bisect to double precision.
  double lo = 0.0, hi = 1.0;
  while (LogTwoSidedNormalTail(hi) > log_p) hi *= 2;
  for (int i = 0; i < 200 && hi - lo > 1e-12 * hi; ++i) {
    const double mid = 0.5 * (lo + hi);
    (LogTwoSidedNormalTail(mid) > log_p ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

Verdict DecideVerdict(const ResidualCheck& a, const RefitCheck& b, const VerificationOptions& o,
                      std::vector<std::string>* reasons) {
  Verdict verdict = Verdict::kOk;
  const size_t first = reasons->size();
  const auto raise = [&](Verdict level, const std::string& why) {
    verdict = std::max(verdict, level);
    reasons->push_back(std::string(VerdictName(level)) + ": " + why);
  };
  const std::string residuals = "residuals " + Fixed("%.3g", a.residual_ratio) +
                                "x the predicted variance (RMS " + Fixed("%.4f", a.rms_px) +
                                " px, predicted " + Fixed("%.4f", a.predicted_rms_px) + " px)";
  const std::string intrinsics = "intrinsics differ at " + Fixed("%.3g", b.significance_sigma) +
                                 " sigma, projection " + Fixed("%.3g", b.projection_rms_px) +
                                 " px RMS over the image";
  if (b.run) {
    if (b.significance_sigma >= o.drifted_sigma && b.projection_rms_px >= o.drifted_projection_px) {
      raise(Verdict::kDrifted, intrinsics + " (>= " + Num(o.drifted_sigma) +
                                   " sigma and >= " + Num(o.drifted_projection_px) + " px)");
    } else if (b.significance_sigma >= o.degraded_sigma &&
               b.projection_rms_px >= o.degraded_projection_px) {
      raise(Verdict::kDegraded, intrinsics + " (>= " + Num(o.degraded_sigma) +
                                    " sigma and >= " + Num(o.degraded_projection_px) + " px)");
    }
    if (a.residual_ratio >= o.residual_ratio_degraded) {
      raise(Verdict::kDegraded, residuals + " (>= " + Num(o.residual_ratio_degraded) + ")");
    }
  } else {
    if (a.residual_ratio >= o.residual_ratio_drifted) {
      raise(Verdict::kDrifted, residuals + " (>= " + Num(o.residual_ratio_drifted) +
                                   ", no intrinsics refit: " + b.not_run_reason + ")");
    } else if (a.residual_ratio >= o.residual_ratio_degraded) {
      raise(Verdict::kDegraded, residuals + " (>= " + Num(o.residual_ratio_degraded) + ")");
    }
  }
  if (reasons->size() == first) {
    reasons->push_back("ok: " + residuals +
                       (b.run ? "; " + intrinsics : "; no intrinsics refit: " + b.not_run_reason));
  }
  return verdict;
}

VerificationResult VerifyCalibration(const CalibrationDocument& active,
                                     const CalibrationData& fresh,
                                     const VerificationOptions& options) {
  const auto start = std::chrono::steady_clock::now();
  VerificationResult r;
  r.options = options;
  r.calibration_id = active.id;
  const auto finish = [&](VerificationTermination termination, std::string error) {
    r.termination = termination;
    r.error = std::move(error);
    r.usable = termination == VerificationTermination::kDone;
    r.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    return r;
  };

  std::vector<std::string> errors = options.Validate();
  for (auto& e : fresh.Validate()) errors.push_back("fresh views: " + e);
  if (!(fresh.image_size == active.image_size)) {
    errors.push_back("fresh views are " + std::to_string(fresh.image_size.width) + "x" +
                     std::to_string(fresh.image_size.height) + ", the calibration is " +
                     std::to_string(active.image_size.width) + "x" +
                     std::to_string(active.image_size.height));
  }
  const bool has_uncertainty = active.uncertainty.ok;
  if (!has_uncertainty) {
    if (!(active.rms_px > 0) || !std::isfinite(active.rms_px)) {
      errors.push_back("the calibration has no uncertainty and its rms_px = " + Num(active.rms_px) +
                       ": one of them must give the corner noise (rms_px must be > 0)");
    }
  } else if (!(active.uncertainty.residual_sigma_px > 0)) {
    errors.push_back("the calibration's uncertainty.residual_sigma_px = " +
                     Num(active.uncertainty.residual_sigma_px) +
                     ": must be > 0 (a noise-free calibration predicts no residual)");
  }
  const int num_views = static_cast<int>(fresh.views.size());
  const int dof = 2 * fresh.NumPoints() - 6 * num_views;
  if (errors.empty() && dof <= 0) {
    errors.push_back("fresh views: " + std::to_string(fresh.NumPoints()) + " corners in " +
                     std::to_string(num_views) + " views leave no degrees of freedom");
  }
  if (!errors.empty()) {
    std::string text;
    for (const auto& e : errors) text += (text.empty() ? "" : "; ") + e;
    return finish(VerificationTermination::kInvalidInput, text);
  }

  const CameraIntrinsics& k = active.intrinsics;
  const IntrinsicsMask mask = active.FreeMask();
  // Without the calibration's uncertainty its own error is taken as 0 (see the header).
  const Eigen::MatrixXd c_active = has_uncertainty
                                       ? active.CovarianceOrDiagonal()
                                       : Eigen::MatrixXd::Zero(mask.NumFree(), mask.NumFree());

  // (a) Poses only, intrinsics fixed.
  std::vector<Pose> poses;
  if (!InitialPoses(fresh, k, &poses)) {
    return finish(VerificationTermination::kFailed,
                  "a fresh view has no pose under the calibration's intrinsics (PnP failed)");
  }
  const LmSummary pose_fit = RefinePoses(fresh, k, options.lm, &poses);
  if (!pose_fit.usable) {
    return finish(VerificationTermination::kFailed,
                  "solving the fresh views' poses failed: " + pose_fit.BriefReport());
  }
  ResidualCheck& a = r.residuals;
  a.num_views = num_views;
  a.num_points = fresh.NumPoints();
  a.degrees_of_freedom = dof;
  for (int v = 0; v < num_views; ++v) {
    const double sse = ViewSse(fresh.views[v], k, poses[v]);
    a.sse_px2 += sse;
    a.views.push_back({fresh.views[v].name, fresh.views[v].NumPoints(),
                       std::sqrt(sse / fresh.views[v].NumPoints()), poses[v]});
  }
  a.rms_px = std::sqrt(a.sse_px2 / a.num_points);
  Eigen::MatrixXd h;
  Eigen::VectorXd g;
  double sse_check = 0.0;
  if (!ReducedNormalEquations(fresh, mask, k, poses, &h, &g, &sse_check)) {
    return finish(VerificationTermination::kFailed,
                  "the fresh views' normal equations are singular or not finite");
  }
  // The per-coordinate noise: the uncertainty's estimate, else the RMS per corner (two
  // coordinates) without the correction for the fitted parameters, a few percent low.
  a.calibration_sigma_px =
      has_uncertainty ? active.uncertainty.residual_sigma_px : active.rms_px / std::sqrt(2.0);
  a.predicted_noise_sse_px2 = a.calibration_sigma_px * a.calibration_sigma_px * dof;
  a.predicted_calibration_sse_px2 = Trace(h, c_active);
  a.predicted_sse_px2 = a.predicted_noise_sse_px2 + a.predicted_calibration_sse_px2;
  a.predicted_rms_px = std::sqrt(a.predicted_sse_px2 / a.num_points);
  a.residual_ratio = a.sse_px2 / a.predicted_sse_px2;

  // (b) Refit the same free parameters on the fresh views.
  RefitCheck& b = r.refit;
  b.covariance_source = !has_uncertainty ? "none" : active.HasCovariance() ? "full" : "diagonal";
  b.dof = mask.NumFree();
  if (!options.refit_intrinsics) {
    b.not_run_reason = "disabled";
  } else if (num_views < options.min_views_for_refit) {
    b.not_run_reason = std::to_string(num_views) + " view(s), the refit needs " +
                       std::to_string(options.min_views_for_refit);
  } else {
    CameraIntrinsics refit = k;
    std::vector<Pose> refit_poses = poses;
    const LmSummary lm = RefineLm(fresh, mask, options.lm, &refit, &refit_poses);
    b.lm_report = lm.BriefReport();
    const CalibrationUncertainty u =
        lm.usable ? EstimateUncertainty(fresh, mask, refit, refit_poses) : CalibrationUncertainty{};
    if (!lm.usable) {
      b.not_run_reason = "the refit failed: " + lm.BriefReport();
    } else if (!u.ok) {
      b.not_run_reason = "the fresh views do not determine the intrinsics: " + u.error;
    } else {
      const Eigen::MatrixXd combined = c_active + u.covariance;
      const auto fresh_params = refit.ToArray(), active_params = k.ToArray();
      const std::vector<int> free = mask.FreeIndices();
      Eigen::VectorXd d(free.size());
      for (size_t i = 0; i < free.size(); ++i) {
        d(i) = fresh_params[free[i]] - active_params[free[i]];
        const double s = std::sqrt(combined(i, i));
        b.parameters.push_back({CameraIntrinsics::kParamNames[free[i]], active_params[free[i]],
                                fresh_params[free[i]], d(i), s, s > 0 ? d(i) / s : 0.0});
      }
      const Eigen::LDLT<Eigen::MatrixXd> ldlt(combined);
      if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().array() > 0).all()) {
        b.not_run_reason = "the combined covariance is singular";
        b.parameters.clear();
      } else {
        b.run = true;
        b.intrinsics = refit;
        b.rms_px = lm.FinalRmsPx();
        b.fresh_sigma_px = u.residual_sigma_px;
        b.chi2 = d.dot(ldlt.solve(d));
        b.mahalanobis = std::sqrt(std::max(0.0, b.chi2));
        b.significance_sigma = ChiSquareSignificanceSigma(b.chi2, b.dof);
        const ProjectionDifference diff = CompareProjections(k, refit, active.image_size);
        b.projection_rms_px = diff.rms_px;
        b.projection_max_px = diff.max_px;
      }
    }
  }

  r.verdict = DecideVerdict(a, b, options, &r.reasons);
  if (!has_uncertainty) {
    r.reasons.push_back(
        "note: the calibration has no uncertainty (the paper method computes none): the noise "
        "is its RMS per coordinate (" +
        Fixed("%.4f", a.calibration_sigma_px) +
        " px) and its own error is left out of both predictions, so this verdict errs "
        "toward degraded and drifted");
  }
  return finish(VerificationTermination::kDone, "");
}

std::string VerificationResult::BriefReport() const {
  if (termination != VerificationTermination::kDone) {
    return std::string("verification ") + nlohmann::json(termination).get<std::string>() + ": " +
           error;
  }
  char buf[512];
  std::snprintf(buf, sizeof(buf),
                "%s: %d views, residuals %.3gx predicted (RMS %.4f px vs %.4f px)",
                VerdictName(verdict), residuals.num_views, residuals.residual_ratio,
                residuals.rms_px, residuals.predicted_rms_px);
  std::string out = buf;
  if (refit.run) {
    std::snprintf(buf, sizeof(buf), "; intrinsics differ at %.3g sigma, projection %.3g px RMS",
                  refit.significance_sigma, refit.projection_rms_px);
  } else {
    std::snprintf(buf, sizeof(buf), "; no intrinsics refit (%s)", refit.not_run_reason.c_str());
  }
  return out + buf;
}

void to_json(nlohmann::json& j, const VerificationResult& r) {
  const auto pose_json = [](const Pose& p) {
    return nlohmann::json{{"rvec", {p.rvec.x(), p.rvec.y(), p.rvec.z()}},
                          {"tvec_mm", {p.tvec_mm.x(), p.tvec_mm.y(), p.tvec_mm.z()}}};
  };
  const ResidualCheck& a = r.residuals;
  nlohmann::json views = nlohmann::json::array();
  for (const auto& v : a.views) {
    nlohmann::json e = pose_json(v.pose);
    e["image"] = v.name;
    e["num_corners"] = v.num_points;
    e["rms_px"] = v.rms_px;
    views.push_back(std::move(e));
  }
  const RefitCheck& b = r.refit;
  nlohmann::json parameters = nlohmann::json::array();
  for (const auto& p : b.parameters) {
    parameters.push_back({{"name", p.name},
                          {"active", p.active},
                          {"fresh", p.fresh},
                          {"difference", p.difference},
                          {"combined_std", p.combined_std},
                          {"z", p.z}});
  }
  nlohmann::json refit = {
      {"run", b.run}, {"dof", b.dof}, {"covariance_source", b.covariance_source}};
  if (b.run) {
    refit["intrinsics"] = b.intrinsics;
    refit["rms_px"] = b.rms_px;
    refit["fresh_sigma_px"] = b.fresh_sigma_px;
    refit["parameters"] = parameters;
    refit["chi2"] = b.chi2;
    refit["mahalanobis"] = b.mahalanobis;
    refit["significance_sigma"] = b.significance_sigma;
    refit["projection_rms_px"] = b.projection_rms_px;
    refit["projection_max_px"] = b.projection_max_px;
  } else {
    refit["not_run_reason"] = b.not_run_reason;
  }
  if (!b.lm_report.empty()) refit["lm_report"] = b.lm_report;
  j = nlohmann::json{{"schema", "calibd.verification/1"},
                     {"termination", r.termination},
                     {"usable", r.usable},
                     {"verdict", r.usable ? nlohmann::json(r.verdict) : nlohmann::json(nullptr)},
                     {"reasons", r.reasons},
                     {"calibration_id", r.calibration_id},
                     {"residuals",
                      {{"num_views", a.num_views},
                       {"num_corners", a.num_points},
                       {"degrees_of_freedom", a.degrees_of_freedom},
                       {"sse_px2", a.sse_px2},
                       {"rms_px", a.rms_px},
                       {"calibration_sigma_px", a.calibration_sigma_px},
                       {"predicted_noise_sse_px2", a.predicted_noise_sse_px2},
                       {"predicted_calibration_sse_px2", a.predicted_calibration_sse_px2},
                       {"predicted_sse_px2", a.predicted_sse_px2},
                       {"predicted_rms_px", a.predicted_rms_px},
                       {"residual_ratio", a.residual_ratio},
                       {"views", views}}},
                     {"refit", refit},
                     {"thresholds", r.options},
                     {"wall_s", r.wall_s}};
  if (!r.error.empty()) j["error"] = r.error;
}

}  // namespace calibd
