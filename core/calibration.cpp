#include "core/calibration.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iterator>

#include <Eigen/Cholesky>
#include <Eigen/LU>

#include "core/internal/option_checks.h"
#include "core/qpso.h"
#include "core/reprojection_evaluator.h"
#include "core/zhang.h"

namespace calibd {
namespace {

using Clock = std::chrono::steady_clock;
using Params = std::array<double, CameraIntrinsics::kNumParams>;

double SecondsSince(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

std::string Join(const std::vector<std::string>& lines) {
  std::string out;
  for (const auto& l : lines) out += (out.empty() ? "" : "\n") + l;
  return out;
}

void FillViews(const CalibrationData& data, const CameraIntrinsics& intrinsics,
               const std::vector<Pose>& poses, CalibrationResult* result) {
  result->views.clear();
  for (size_t i = 0; i < data.views.size(); ++i) {
    ViewResult v;
    v.name = data.views[i].name;
    v.num_points = data.views[i].NumPoints();
    v.pose = poses[i];
    v.rms_px = std::sqrt(ViewSse(data.views[i], intrinsics, poses[i]) / std::max(1, v.num_points));
    const CalibrationView& view = data.views[i];
    if (!view.corner_ids.empty() || view.IsWholeBoard(data.board.NumCorners())) {
      v.corners_px = view.corners_px;
      v.corner_ids = view.corner_ids;
    }
    result->views.push_back(v);
  }
}

// The same after outlier rejection: a used view's figures are over its used corners.
void FillViews(const CalibrationData& data, const OutlierResult& outliers,
               const CameraIntrinsics& intrinsics, const std::vector<Pose>& poses,
               CalibrationResult* result) {
  FillViews(data, intrinsics, poses, result);
  std::vector<int> used;
  const CalibrationData clean = outliers.Apply(data, &used);
  for (size_t i = 0; i < used.size(); ++i) {
    ViewResult& v = result->views[used[i]];
    v.num_corners_rejected = v.num_points - clean.views[i].NumPoints();
    v.num_points = clean.views[i].NumPoints();
    v.rms_px = std::sqrt(ViewSse(clean.views[i], intrinsics, v.pose) / std::max(1, v.num_points));
  }
  for (const auto& r : outliers.views) {
    result->views[r.view].used = false;
    result->views[r.view].reason = "rejected as an outlier view: " + r.reason;
  }
}

// The QPSO phase's bookkeeping: history snapshots and progress reports.
class QpsoReporter {
 public:
  QpsoReporter(const CalibrationOptions& options, const CalibrationCallback& callback,
               CalibrationResult* result)
      : options_(options), callback_(callback), result_(result) {}

  void Report(const QpsoIteration& it, const Params& params) {
    if (it.iteration % options_.history_every == 0 ||
        it.iteration == options_.qpso.max_iterations) {
      result_->history.push_back({"qpso", it.iteration, it.best_cost, params, it.num_evaluations});
    }
    if (callback_) {
      callback_({"qpso", it.iteration, options_.qpso.max_iterations, it.best_cost, params,
                 it.num_evaluations});
    }
  }

 private:
  const CalibrationOptions& options_;
  const CalibrationCallback& callback_;
  CalibrationResult* result_;
};

CalibrationTermination FromQpso(QpsoTermination t) {
  switch (t) {
    case QpsoTermination::kFunctionTolerance:
      return CalibrationTermination::kConverged;
    case QpsoTermination::kMaxIterations:
      return CalibrationTermination::kMaxIterations;
    case QpsoTermination::kCancelled:
    case QpsoTermination::kStoppedByCallback:
      return CalibrationTermination::kCancelled;
    default:
      return CalibrationTermination::kFailed;
  }
}

CalibrationTermination FromLm(LmTermination t) {
  switch (t) {
    case LmTermination::kConverged:
      return CalibrationTermination::kConverged;
    case LmTermination::kMaxIterations:
      return CalibrationTermination::kMaxIterations;
    case LmTermination::kCancelled:
      return CalibrationTermination::kCancelled;
    default:
      return CalibrationTermination::kFailed;
  }
}

// kPaper: QPSO over the raw 9 parameters, extrinsics fixed at the start's.
void RunPaper(const CalibrationData& data, const CalibrationOptions& options,
              const CameraIntrinsics& start, const std::vector<Pose>& poses, Executor* executor,
              const CalibrationCallback& callback, std::stop_token stop,
              CalibrationResult* result) {
  const auto t0 = Clock::now();
  const IntrinsicsMask mask = IntrinsicsMask::Paper9();
  const std::vector<int> free = mask.FreeIndices();
  // The training views (all, or the chosen subset).
  const CalibrationData training =
      options.paper_views.empty() ? data : data.Subset(options.paper_views);
  const std::vector<Pose> training_poses =
      options.paper_views.empty() ? poses
                                  : CalibrationData::SelectViews(poses, options.paper_views);
  result->training_views = options.paper_views;
  ReprojectionEvaluator evaluator;
  evaluator.Linearize(training, start, training_poses, ReprojectionEvaluator::Mode::kFixedPoses);

  // The paper starts the distortion at zero whatever the start says.
  Params base = start.ToArray();
  for (int i : {CameraIntrinsics::kK1, CameraIntrinsics::kK2, CameraIntrinsics::kP1,
                CameraIntrinsics::kP2, CameraIntrinsics::kK3}) {
    base[i] = 0.0;
  }
  const PaperBox& b = options.paper_box;
  QpsoProblem problem;
  problem.num_dimensions = static_cast<int>(free.size());
  for (int i : free) {
    double half = 0.0;
    switch (i) {
      case CameraIntrinsics::kFx:
      case CameraIntrinsics::kFy:
        half = b.focal_fraction * std::abs(base[i]);
        break;
      case CameraIntrinsics::kSkew:
        half = b.skew_px;
        break;
      case CameraIntrinsics::kCx:
      case CameraIntrinsics::kCy:
        half = b.principal_px;
        break;
      case CameraIntrinsics::kK1:
      case CameraIntrinsics::kK2:
        half = b.radial;
        break;
      default:
        half = b.tangential;
    }
    problem.lower.push_back(base[i] - half);
    problem.upper.push_back(base[i] + half);
  }
  auto to_params = [&](const double* x) {
    Params p = base;
    for (size_t f = 0; f < free.size(); ++f) p[free[f]] = x[f];
    return p;
  };
  problem.cost = [&](const double* x) {
    const Params p = to_params(x);
    return evaluator.Sse(p.data());
  };
  // Table 1's iteration-0 column is the start itself.
  result->history.push_back({"qpso", 0, evaluator.Sse(base.data()), base, 0});
  QpsoReporter reporter(options, callback, result);
  const QpsoSummary s = MinimizeQpso(
      problem, options.qpso, executor,
      [&](const QpsoIteration& it) {
        if (it.iteration > 0) reporter.Report(it, to_params(it.best_x->data()));
        return QpsoCallbackResult::kContinue;
      },
      stop);
  result->qpso_report = s.BriefReport();
  result->num_evaluations += s.num_evaluations;
  result->qpso_wall_s = SecondsSince(t0);
  result->termination = FromQpso(s.termination);
  if (!s.usable) {
    result->error = "QPSO found no usable point: " + s.BriefReport();
    return;
  }
  const Params best = to_params(s.best_x.data());
  result->intrinsics = CameraIntrinsics::FromArray(LensModel::kOpenCv5, best.data());
  result->training_rms_px =
      std::sqrt(evaluator.Sse(best.data()) / std::max(1, evaluator.NumPoints()));
  result->sse_px2 = TotalSse(data, result->intrinsics, poses);
  FillViews(data, result->intrinsics, poses, result);
  result->usable = true;
}

// The whitened, pose-eliminated QPSO search (kQpso, and the first phase of kHybrid).
// Returns the best intrinsics with their exactly re-solved poses in *poses.
bool RunQpsoSearch(const CalibrationData& data, const CalibrationOptions& options,
                   const CameraIntrinsics& start, std::vector<Pose>* poses, Executor* executor,
                   const CalibrationCallback& callback, std::stop_token stop,
                   CalibrationResult* result, CameraIntrinsics* best_intrinsics) {
  const auto t0 = Clock::now();
  const IntrinsicsMask mask = options.FreeParameters();
  const std::vector<int> free = mask.FreeIndices();
  const int d = static_cast<int>(free.size());
  const Params base = start.ToArray();

  // Whitening: with H = L L^T the profile's Gauss-Newton Hessian (halved) at the start and
  // theta = theta0 + S z, S = L^-T, the quadratic model is f0 + 2 (S^T g)^T z + |z|^2, an
  // isotropic bowl whose minimum z* = -S^T g is the Gauss-Newton step.
  Eigen::MatrixXd h;
  Eigen::VectorXd g;
  double f0 = 0.0;
  if (!ReducedNormalEquations(data, mask, start, *poses, &h, &g, &f0)) {
    result->error = "the start gives a singular or non-finite problem";
    return false;
  }
  // A tiny ridge keeps a parameter the data barely sees from making L singular.
  const double ridge = 1e-12 * h.diagonal().cwiseAbs().maxCoeff();
  h.diagonal().array() += ridge;
  const Eigen::LLT<Eigen::MatrixXd> llt(h);
  if (llt.info() != Eigen::Success) {
    result->error = "the start's normal equations are not positive definite";
    return false;
  }
  const Eigen::MatrixXd s_mat =
      llt.matrixU().solve(Eigen::MatrixXd::Identity(d, d));  // U^-1 = L^-T
  const Eigen::VectorXd z_gn = -s_mat.transpose() * g;
  const int dof = std::max(1, 2 * data.NumPoints() - d - 6 * static_cast<int>(data.views.size()));
  const double sigma = std::sqrt(f0 / dof);  // residual noise at the start, px
  const double half = options.box_gn_multiple * z_gn.norm() + options.box_floor_sigma * sigma;

  ReprojectionEvaluator evaluator;
  evaluator.Linearize(data, start, *poses, ReprojectionEvaluator::Mode::kPosesEliminated);
  auto to_params = [&](const double* z) {
    Params p = base;
    const Eigen::VectorXd dtheta = s_mat * Eigen::Map<const Eigen::VectorXd>(z, d);
    for (int f = 0; f < d; ++f) p[free[f]] += dtheta[f];
    return p;
  };
  QpsoProblem problem;
  problem.num_dimensions = d;
  problem.lower.assign(d, -half);
  problem.upper.assign(d, half);
  problem.initial_positions = {std::vector<double>(d, 0.0)};  // the start itself
  problem.cost = [&](const double* z) {
    const Params p = to_params(z);
    return evaluator.Sse(p.data());
  };
  LmOptions pose_lm = options.lm;
  pose_lm.max_iterations = 30;
  // The linearized elimination is exact only near its linearization point; far from it, it
  // can be optimistic, and the swarm may settle where the approximation is low but the true
  // cost is not. So every re-linearization moves to the incumbent (making the approximation
  // exact there) and checks its exact profile cost with the poses re-solved; the search
  // returns the best exactly verified point, never an unverified one, and so never anything
  // worse than its start.
  struct Verified {
    CameraIntrinsics intrinsics;
    std::vector<Pose> poses;
    double sse_px2;
  };
  Verified best{start, *poses, TotalSse(data, start, *poses)};
  std::vector<Pose> lin_poses = *poses;
  // Re-solves the poses for `p`; true (and lin_poses updated) when that worked.
  auto verify = [&](const Params& p) {
    const CameraIntrinsics candidate = CameraIntrinsics::FromArray(start.model, p.data());
    std::vector<Pose> trial = lin_poses;
    const LmSummary ps = RefinePoses(data, candidate, pose_lm, &trial);
    if (!ps.usable) return false;
    if (ps.final_sse_px2 < best.sse_px2) best = {candidate, trial, ps.final_sse_px2};
    lin_poses = std::move(trial);
    return true;
  };
  QpsoReporter reporter(options, callback, result);
  const QpsoSummary s = MinimizeQpso(
      problem, options.qpso, executor,
      [&](const QpsoIteration& it) {
        const Params p = to_params(it.best_x->data());
        reporter.Report(it, p);
        if (it.iteration == 0 || it.iteration % options.relinearize_every != 0 ||
            it.iteration >= options.qpso.max_iterations) {
          return QpsoCallbackResult::kContinue;
        }
        if (!verify(p)) return QpsoCallbackResult::kContinue;
        evaluator.Linearize(data, CameraIntrinsics::FromArray(start.model, p.data()), lin_poses,
                            ReprojectionEvaluator::Mode::kPosesEliminated);
        return QpsoCallbackResult::kObjectiveChanged;
      },
      stop);
  result->qpso_report = s.BriefReport();
  result->num_evaluations += s.num_evaluations;
  result->qpso_wall_s = SecondsSince(t0);
  result->termination = FromQpso(s.termination);
  if (s.usable) verify(to_params(s.best_x.data()));
  *best_intrinsics = best.intrinsics;
  *poses = best.poses;
  return true;
}

}  // namespace

const char* CalibrationMethodName(CalibrationMethod method) {
  return internal::NameOf(kCalibrationMethodNames, method);
}

bool ParseCalibrationMethod(const std::string& text, CalibrationMethod* method) {
  const auto parsed = internal::ParseName(kCalibrationMethodNames, text);
  if (parsed) *method = *parsed;
  return parsed.has_value();
}

IntrinsicsMask CalibrationOptions::FreeParameters() const {
  if (method == CalibrationMethod::kPaper) return IntrinsicsMask::Paper9();
  return IntrinsicsMask::ForModel(model, estimate_skew, estimate_k3);
}

std::vector<std::string> CalibrationOptions::Validate() const {
  internal::OptionChecks c("calibration.");
  // The QPSO fields the configuration names at the top of `calibration`, with the
  // calibration's own budget; QpsoOptions' other rules below, under "qpso.".
  c.InRange("particles", qpso.num_particles, 1, 100000, "must be in [1, 100000]");
  c.InRange("iterations", qpso.max_iterations, 1, 100000, "must be in [1, 100000]");
  c.InRange("alpha_start", qpso.alpha_start, 1e-9, 1.781 - 1e-9, "must be in (0, 1.781)");
  c.InRange("alpha_end", qpso.alpha_end, 1e-9, 1.781 - 1e-9, "must be in (0, 1.781)");
  for (const std::string& line : qpso.Validate()) {
    const bool checked_above =
        line.rfind("qpso.num_particles ", 0) == 0 || line.rfind("qpso.max_iterations ", 0) == 0 ||
        line.rfind("qpso.alpha_start ", 0) == 0 || line.rfind("qpso.alpha_end ", 0) == 0;
    if (!checked_above) c.Add("calibration." + line);
  }
  c.InRange("history_every", history_every, 1, 1e9, "must be >= 1");
  c.InRange("relinearize_every", relinearize_every, 1, 1e9, "must be >= 1");
  c.InRange("box_gn_multiple", box_gn_multiple, 1e-9, 1e9, "must be > 0");
  c.InRange("box_floor_sigma", box_floor_sigma, 1e-9, 1e9, "must be > 0");
  c.InRange("paper_box.focal_fraction", paper_box.focal_fraction, 1e-9, 1 - 1e-9,
            "must be in (0, 1)");
  c.InRange("paper_box.skew_px", paper_box.skew_px, 0, 1e9, "must be >= 0");
  c.InRange("paper_box.principal_px", paper_box.principal_px, 0, 1e9, "must be >= 0");
  c.InRange("paper_box.radial", paper_box.radial, 0, 1e9, "must be >= 0");
  c.InRange("paper_box.tangential", paper_box.tangential, 0, 1e9, "must be >= 0");
  c.InRange("fixing.max_relative_std", fixing.max_relative_std, 1e-300, 1e300, "must be > 0");
  for (const auto& name : fixing.candidates) {
    static constexpr const char* kFixable[] = {"skew", "k3", "p1", "p2", "k4", "k5",
                                               "k6",   "s1", "s2", "s3", "s4"};
    if (std::find(std::begin(kFixable), std::end(kFixable), name) == std::end(kFixable)) {
      c.Add("calibration.fixing.candidates: '" + name +
            "' is not one of skew, k3, p1, p2, k4, k5, k6, s1, s2, s3, s4");
    }
  }
  if (!ParseLensModel(LensModelName(model))) {
    c.Add("calibration.model = " + std::to_string(static_cast<int>(model)) + ": must be one of " +
          internal::NameList(kLensModelNames));
  } else if (method == CalibrationMethod::kPaper && model != LensModel::kOpenCv5) {
    c.Add(std::string("calibration.model = ") + LensModelName(model) +
          ": the paper method fits the seed's opencv5 model only");
  }
  if (initial_intrinsics && initial_intrinsics->model != model) {
    c.Add(std::string("calibration.initial_intrinsics: model ") +
          LensModelName(initial_intrinsics->model) +
          " differs from calibration.model = " + LensModelName(model));
  }
  c.Nest("calibration.", outliers.Validate());
  c.Nest("calibration.", gate.Validate());
  if (!paper_views.empty() && method != CalibrationMethod::kPaper) {
    c.Add("calibration.paper_views: only the paper method takes training views");
  }
  if (initial_intrinsics && !(initial_intrinsics->fx_px > 0 && initial_intrinsics->fy_px > 0)) {
    c.Add("calibration.initial_intrinsics: fx and fy must be > 0");
  }
  c.Nest("calibration.", lm.Validate());
  return c.Take();
}

std::string CalibrationResult::BriefReport() const {
  char buf[320];
  std::snprintf(buf, sizeof(buf), "%s: %s, RMS %.4f px over %d corners (start %.4f px), %.3f s",
                CalibrationMethodName(method),
                internal::NameOf(kCalibrationTerminationNames, termination), rms_px, num_points,
                initial_rms_px, total_wall_s);
  std::string out = buf;
  if (method == CalibrationMethod::kPaper && training_views.size() != views.size()) {
    std::snprintf(buf, sizeof(buf), "; on its %zu training view(s) only: RMS %.4f px",
                  training_views.size(), training_rms_px);
    out += buf;
  }
  if (outliers.run && (!outliers.corners.empty() || !outliers.views.empty())) {
    std::snprintf(buf, sizeof(buf),
                  "; %zu outlier corner(s) and %zu view(s) rejected (RMS %.4f px before)",
                  outliers.corners.size(), outliers.views.size(), outliers.rms_before_px);
    out += buf;
  }
  if (!fixed_parameters.empty()) {
    out += "; fixed";
    for (const auto& f : fixed_parameters) out += " " + f.name;
  }
  if (verdict.evaluated) {
    out += std::string("; verdict ") + verdict.Name();
    const size_t n = verdict.Reasons().size();
    if (n > 0) out += " (" + std::to_string(n) + " reason" + (n > 1 ? "s" : "") + ")";
  }
  return out;
}

// to_json(CalibrationResult) is core/calibration_document.cpp's: the document's writer.

namespace {
CalibrationResult CalibrateImpl(const CalibrationData& data, const CalibrationOptions& options,
                                Executor* executor, const CalibrationCallback& callback,
                                std::stop_token stop) {
  const auto t0 = Clock::now();
  CalibrationResult result;
  result.method = options.method;
  result.image_size = data.image_size;
  result.board = data.board;
  result.charuco = data.charuco;
  result.num_points = data.NumPoints();
  result.particles = options.method == CalibrationMethod::kLm ? 0 : options.qpso.num_particles;
  result.iterations = options.method == CalibrationMethod::kLm ? 0 : options.qpso.max_iterations;
  result.seed = options.qpso.seed;
  result.num_threads = executor != nullptr ? executor->NumThreads() : 1;
  result.free_parameters = options.FreeParameters().FreeNames();
  result.requested_parameters = result.free_parameters;
  auto finish = [&]() {
    if (result.usable) {
      result.rms_px = std::sqrt(result.sse_px2 / std::max(1, result.num_points));
      if (result.training_views.empty()) {
        result.training_rms_px = result.rms_px;
        for (int i = 0; i < static_cast<int>(data.views.size()); ++i) {
          result.training_views.push_back(i);
        }
      }
    }
    result.total_wall_s = SecondsSince(t0);
    return result;
  };
  std::vector<std::string> errors = options.Validate();
  for (auto& e : data.Validate()) errors.push_back(std::move(e));
  for (int i : options.paper_views) {
    if (i < 0 || i >= static_cast<int>(data.views.size())) {
      errors.push_back("calibration.paper_views: view " + std::to_string(i) + " does not exist (" +
                       std::to_string(data.views.size()) + " views)");
    }
  }
  if (!errors.empty()) {
    result.termination = CalibrationTermination::kInvalidInput;
    result.error = Join(errors);
    return finish();
  }

  // The start.
  const auto tz = Clock::now();
  CameraIntrinsics start;
  std::vector<Pose> poses;
  if (options.initial_intrinsics) {
    start = *options.initial_intrinsics;
    if (!InitialPoses(data, start, &poses)) {
      result.termination = CalibrationTermination::kFailed;
      result.error = "no pose could be solved for some view under the given initial intrinsics";
      return finish();
    }
    RefinePoses(data, start, options.lm, &poses);
  } else {
    ZhangOptions zo;
    zo.estimate_skew = options.method != CalibrationMethod::kPaper && options.estimate_skew;
    const ZhangResult z = options.model == LensModel::kFisheye ? FisheyeInitialEstimate(data, zo)
                                                               : ZhangInitialEstimate(data, zo);
    if (!z.ok) {
      result.termination = CalibrationTermination::kFailed;
      result.error = "initial estimate failed: " + z.error;
      return finish();
    }
    start = z.intrinsics;
    start.model = options.model;  // distortion zero in every model
    poses = z.poses;
    if (options.model == LensModel::kRational || options.model == LensModel::kThinPrism) {
      // The staged start (CalibrationOptions::model): opencv5's optimum, the new terms at 0.
      CameraIntrinsics five = start;
      five.model = LensModel::kOpenCv5;
      std::vector<Pose> five_poses = poses;
      const LmSummary s =
          RefineLm(data, IntrinsicsMask::ForModel(LensModel::kOpenCv5, zo.estimate_skew, false),
                   options.lm, &five, &five_poses, stop);
      if (s.usable && s.final_sse_px2 < TotalSse(data, start, poses)) {
        start = CameraIntrinsics::FromArray(options.model, five.ToArray().data());
        poses = std::move(five_poses);
      }
    }
  }
  result.zhang_wall_s = SecondsSince(tz);
  result.initial_intrinsics = start;
  result.initial_sse_px2 = TotalSse(data, start, poses);
  result.initial_rms_px = std::sqrt(result.initial_sse_px2 / std::max(1, result.num_points));
  if (callback) callback({"zhang", 0, 0, result.initial_sse_px2, start.ToArray(), 0});
  if (stop.stop_requested()) {
    result.termination = CalibrationTermination::kCancelled;
    return finish();
  }

  if (options.method == CalibrationMethod::kPaper) {
    RunPaper(data, options, start, poses, executor, callback, stop, &result);
    return finish();
  }

  CameraIntrinsics current = start;
  if (options.method == CalibrationMethod::kQpso || options.method == CalibrationMethod::kHybrid) {
    CameraIntrinsics searched;
    if (!RunQpsoSearch(data, options, start, &poses, executor, callback, stop, &result,
                       &searched)) {
      if (result.error.empty()) result.error = "pose re-solve after the QPSO search failed";
      result.termination = CalibrationTermination::kFailed;
      return finish();
    }
    current = searched;
    result.intrinsics = current;
    result.sse_px2 = TotalSse(data, current, poses);
    result.usable = true;
    FillViews(data, current, poses, &result);
    if (options.method == CalibrationMethod::kQpso ||
        result.termination == CalibrationTermination::kCancelled) {
      return finish();
    }
  }

  // LM: the whole of kLm, the polish of kHybrid.
  const auto tl = Clock::now();
  const LmSummary lm =
      RefineLm(data, options.FreeParameters(), options.lm, &current, &poses, stop,
               [&](int iteration, double sse) {
                 const Params p = current.ToArray();
                 if (callback) {
                   callback({"lm", iteration, options.lm.max_iterations, sse, p, 0});
                 }
               });
  result.lm_wall_s = SecondsSince(tl);
  result.lm_report = lm.BriefReport();
  result.num_evaluations += lm.num_evaluations;
  result.history.push_back(
      {"lm", lm.iterations, lm.final_sse_px2, current.ToArray(), result.num_evaluations});
  result.termination = FromLm(lm.termination);
  if (!lm.usable) {
    result.error = "Levenberg-Marquardt failed: " + lm.error;
    if (options.method == CalibrationMethod::kLm) result.usable = false;
    return finish();
  }
  result.intrinsics = current;
  result.sse_px2 = lm.final_sse_px2;
  result.usable = true;
  FillViews(data, current, poses, &result);
  return finish();
}

// What the steps after the fit work on: the data without outliers and the fit to them.
struct Refined {
  CalibrationData clean;        // used views and corners
  std::vector<int> used_views;  // their indices into the data
  IntrinsicsMask mask;          // estimated parameters (after fixing)
  std::vector<Pose> poses;      // per used view
};

int ParamIndex(const std::string& name) {
  for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
    if (name == CameraIntrinsics::kParamNames[i]) return i;
  }
  return -1;
}

// Fixes the candidates the data cannot determine, one at a time, refitting after each.
void FixUndetermined(const CalibrationOptions& options, std::stop_token stop, Refined* w,
                     CameraIntrinsics* intrinsics, CalibrationResult* result) {
  while (!stop.stop_requested()) {
    const CalibrationUncertainty u = EstimateUncertainty(w->clean, w->mask, *intrinsics, w->poses);
    FixedParameter fix;
    int index = -1;
    if (!u.ok && u.degrees_of_freedom > 0) {
      // Singular: the first free candidate goes.
      for (const auto& name : options.fixing.candidates) {
        const int i = ParamIndex(name);
        if (i >= 0 && w->mask.free[i]) {
          index = i;
          fix.name = name;
          fix.reason = "the normal equations are singular with it (" + u.error + ")";
          break;
        }
      }
    } else if (u.ok) {
      double worst = options.fixing.max_relative_std;
      const auto params = intrinsics->ToArray();
      for (const auto& name : options.fixing.candidates) {
        const int i = ParamIndex(name);
        if (i < 0 || !w->mask.free[i]) continue;
        const double sd = u.StdOf(name), est = params[i];
        const double relative = std::abs(est) > 0 ? sd / std::abs(est) : 1e300;
        if (relative > worst) {
          worst = relative;
          index = i;
          char buf[240];
          std::snprintf(buf, sizeof(buf),
                        "std %.3g > %g x |estimate %.3g|: the data cannot tell it from 0", sd,
                        options.fixing.max_relative_std, est);
          fix = {name, 0.0, est, sd, buf};
        }
      }
    }
    if (index < 0) return;
    IntrinsicsMask mask = w->mask;
    mask.free[index] = false;
    auto params = intrinsics->ToArray();
    params[index] = 0.0;
    CameraIntrinsics trial = CameraIntrinsics::FromArray(intrinsics->model, params.data());
    std::vector<Pose> poses = w->poses;
    const LmSummary s = RefineLm(w->clean, mask, options.lm, &trial, &poses, stop);
    if (!s.usable) {
      result->error =
          "refit with " + fix.name + " fixed failed (kept it estimated): " + s.BriefReport();
      return;
    }
    result->fixed_parameters.push_back(fix);
    w->mask = mask;
    w->poses = poses;
    *intrinsics = trial;
  }
}

// Outlier rejection and fixing of undetermined parameters on a usable least-squares result.
// Leaves the result untouched (bit for bit) when neither changes anything.
void Refine(const CalibrationData& data, const CalibrationOptions& options, std::stop_token stop,
            CalibrationResult* result, Refined* w) {
  std::vector<Pose> poses;
  for (const auto& v : result->views) poses.push_back(v.pose);
  CameraIntrinsics k = result->intrinsics;
  if (options.outliers.enabled) {
    const auto t0 = Clock::now();
    result->outliers =
        RejectOutliers(data, w->mask, options.outliers, options.lm, &k, &poses, stop);
    result->outliers_wall_s = SecondsSince(t0);
    if (!result->outliers.ok) {
      // Keep the fit to everything; the gate sees no rejection, the report says why.
      k = result->intrinsics;
      poses.clear();
      for (const auto& v : result->views) poses.push_back(v.pose);
      result->outliers.view_used.assign(data.views.size(), true);
      result->outliers.corner_used.clear();
      result->outliers.corners.clear();
      result->outliers.views.clear();
    }
  } else {
    result->outliers.error = "not requested (outliers.enabled = false)";
  }
  const OutlierResult& o = result->outliers;
  w->clean = o.view_used.empty() ? data : o.Apply(data, &w->used_views);
  if (o.view_used.empty()) {
    w->used_views.clear();
    for (int i = 0; i < static_cast<int>(data.views.size()); ++i) w->used_views.push_back(i);
  }
  w->poses = CalibrationData::SelectViews(poses, w->used_views);
  if (options.fixing.enabled) FixUndetermined(options, stop, w, &k, result);
  for (size_t i = 0; i < w->used_views.size(); ++i) poses[w->used_views[i]] = w->poses[i];

  const bool changed = !o.corners.empty() || !o.views.empty() || !result->fixed_parameters.empty();
  if (!changed) return;
  // Rejected views' poses under the final intrinsics (RejectOutliers solved them under its own).
  for (const auto& r : o.views) {
    std::vector<Pose> one = {poses[r.view]};
    RefinePoses(data.Subset({r.view}), k, options.lm, &one);
    poses[r.view] = one[0];
  }
  result->intrinsics = k;
  result->num_points = w->clean.NumPoints();
  result->sse_px2 = TotalSse(w->clean, k, w->poses);
  result->free_parameters = w->mask.FreeNames();
  if (o.view_used.empty()) {
    FillViews(data, k, poses, result);
  } else {
    FillViews(data, o, k, poses, result);
  }
  result->rms_px = std::sqrt(result->sse_px2 / std::max(1, result->num_points));
  result->training_views = w->used_views;
  result->training_rms_px = std::sqrt(result->sse_px2 / std::max(1, result->num_points));
}

// Uncertainty and held-out validation of a usable least-squares result.
void Assess(const CalibrationOptions& options, const Refined& w, CalibrationResult* result) {
  if (!result->usable || result->termination == CalibrationTermination::kCancelled) return;
  if (options.method == CalibrationMethod::kPaper) {
    result->uncertainty.error = result->validation.error =
        "not computed for the paper method: its extrinsics are held fixed, not estimated";
    return;
  }
  if (options.estimate_uncertainty) {
    result->uncertainty = EstimateUncertainty(w.clean, w.mask, result->intrinsics, w.poses);
  } else {
    result->uncertainty.error = "not requested (estimate_uncertainty = false)";
  }
  if (options.validate) {
    const auto t0 = Clock::now();
    ValidationOptions vo;
    vo.lm = options.lm;
    result->validation = ValidateCalibration(w.clean, w.mask, result->intrinsics, w.poses, vo);
    result->validation_wall_s = SecondsSince(t0);
  } else {
    result->validation.error = "not requested (validate = false)";
  }
}

void Judge(const CalibrationData& data, const CalibrationOptions& options, const Refined& w,
           CalibrationResult* result) {
  const QualityGateOptions& g = options.gate;
  QualityFigures f;
  f.usable = result->usable;
  f.num_views_total = static_cast<int>(data.views.size());
  f.num_views = static_cast<int>(w.used_views.size());
  result->coverage = ImageCoverage(w.clean, g.coverage_cols, g.coverage_rows);
  f.coverage = result->coverage;
  const OutlierResult& o = result->outliers;
  f.num_views_rejected = static_cast<int>(o.views.size());
  f.num_corners_rejected = static_cast<int>(o.corners.size());
  f.num_corners_considered = o.run && o.ok ? o.num_corners_considered : w.clean.NumPoints();
  const ValidationResult& v = result->validation;
  f.held_out_ok = v.ok;
  f.held_out_error = v.ok ? "" : (v.error.empty() ? "not run" : v.error);
  f.held_out_rms_px = v.held_out_rms_px;
  f.training_rms_px = v.training_rms_px;
  const CalibrationUncertainty& u = result->uncertainty;
  f.uncertainty_ok = u.ok;
  f.uncertainty_error = u.ok ? "" : (u.error.empty() ? "not run" : u.error);
  f.corner_projection_std_px = u.projection_std_aligned_corner_px;
  if (result->usable && result->intrinsics.model != LensModel::kOpenCv5) {
    const ModelValidity m = CheckModelValidity(result->intrinsics, data.image_size);
    f.model_checked = true;
    f.model_valid = m.valid;
    f.model_valid_radius_px = m.valid_radius_px;
    f.image_radius_px = m.image_radius_px;
    f.model_problem = m.problem;
  }
  result->verdict = EvaluateQualityGate(f, g);
}

// Where the model holds: see ValidRegion.
ValidRegion ComputeValidRegion(const CalibrationData& data, const CalibrationOptions& options,
                               const CalibrationResult& result) {
  ValidRegion region;
  const CalibrationUncertainty& u = result.uncertainty;
  if (!result.usable) {
    region.error = "no usable result";
    return region;
  }
  if (!u.ok || u.projection_std_aligned_px.size() !=
                   static_cast<size_t>(u.grid_cols) * static_cast<size_t>(u.grid_rows)) {
    region.error = "needs the projection uncertainty (" +
                   (u.error.empty() ? std::string("not computed") : u.error) + ")";
    return region;
  }
  const CameraIntrinsics& k = result.intrinsics;
  const ModelValidity m = CheckModelValidity(k, data.image_size);
  region.computed = true;
  region.image_radius_px = m.image_radius_px;
  region.monotone_radius_px = m.valid_radius_px;
  region.max_projection_std_px = options.gate.max_corner_projection_std_px;
  region.cols = u.grid_cols;
  region.rows = u.grid_rows;
  int num_valid = 0;
  const double w = data.image_size.width, h = data.image_size.height;
  for (int r = 0; r < u.grid_rows; ++r) {
    for (int c = 0; c < u.grid_cols; ++c) {
      // The uncertainty's grid points (core/uncertainty.cpp).
      const double px = c * (w - 1.0) / (u.grid_cols - 1), py = r * (h - 1.0) / (u.grid_rows - 1);
      const double yd = (py - k.cy_px) / k.fy_px;
      const double radius_px = std::hypot((px - k.cx_px - k.skew_px * yd) / k.fx_px, yd) * k.fx_px;
      const double sd = u.projection_std_aligned_px[r * u.grid_cols + c];
      const bool ok = (m.valid || radius_px <= m.valid_radius_px) && sd > 0.0 &&
                      sd <= region.max_projection_std_px;
      region.cells.push_back(ok ? 1 : 0);
      num_valid += ok ? 1 : 0;
    }
  }
  region.valid_fraction = static_cast<double>(num_valid) / std::max<size_t>(1, region.cells.size());
  return region;
}

}  // namespace

CalibrationResult Calibrate(const CalibrationData& data, const CalibrationOptions& options,
                            Executor* executor, const CalibrationCallback& callback,
                            std::stop_token stop) {
  CalibrationResult result = CalibrateImpl(data, options, executor, callback, stop);
  if (result.termination == CalibrationTermination::kInvalidInput) return result;
  Refined w;
  w.clean = data;
  for (int i = 0; i < static_cast<int>(data.views.size()); ++i) w.used_views.push_back(i);
  w.mask = options.FreeParameters();
  for (const auto& v : result.views) w.poses.push_back(v.pose);
  const bool least_squares = result.usable && options.method != CalibrationMethod::kPaper &&
                             result.termination != CalibrationTermination::kCancelled;
  if (least_squares) {
    Refine(data, options, stop, &result, &w);
  } else if (options.method == CalibrationMethod::kPaper) {
    result.outliers.error = "not run for the paper method (it stays the seed's procedure)";
  }
  Assess(options, w, &result);
  Judge(data, options, w, &result);
  result.valid_region = ComputeValidRegion(data, options, result);
  return result;
}

}  // namespace calibd
