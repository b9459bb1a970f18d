#include "core/qpso.h"

#include <algorithm>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <random>

#include "core/internal/option_checks.h"

namespace calibd {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr int kMaxParticles = 1000000;
constexpr int kMaxIterations = 100000000;

// Messages print numbers as the shortest text that reads back to the same double ("1.781",
// "nan", "-inf").
using internal::FormatShortest;

// std::uniform_real_distribution is implementation-defined; these conversions are not, so the
// sequence of doubles is the same with every standard library.
// [0, 1)
double UniformHalfOpen(std::mt19937_64& rng) {
  return static_cast<double>(rng() >> 11) * 0x1.0p-53;
}
// (0, 1], so that r1 + r2 > 0 and ln(1 / u) is finite.
double UniformPositive(uint64_t raw) { return static_cast<double>((raw >> 11) + 1) * 0x1.0p-53; }

double Reflect(double x, double lower, double upper) {
  const double width = upper - lower;
  if (!(width > 0.0)) return lower;
  double y = std::fmod(x - lower, 2.0 * width);
  if (y < 0.0) y += 2.0 * width;
  if (y > width) y = 2.0 * width - y;
  return std::clamp(lower + y, lower, upper);
}

// Evaluations of one batch of points. Each task writes only its own slots, so the result does
// not depend on how the executor schedules tasks.
struct EvaluationJob {
  const std::function<double(const double*)>* cost = nullptr;
  const std::stop_token* stop = nullptr;
  int num_dimensions = 0;
  int num_points = 0;
  int points_per_task = 1;
  const double* points = nullptr;  // num_points x num_dimensions, row-major
  double* costs = nullptr;
  unsigned char* evaluated = nullptr;

  void RunTask(int task) const {
    const int begin = task * points_per_task;
    const int end = std::min(num_points, begin + points_per_task);
    for (int i = begin; i < end; ++i) {
      if (stop->stop_requested()) return;
      const double c = (*cost)(points + static_cast<size_t>(i) * num_dimensions);
      costs[i] = std::isnan(c) ? kInf : c;
      evaluated[i] = 1;
    }
  }
};

}  // namespace

const char* QpsoTerminationName(QpsoTermination termination) {
  return internal::NameOf(kQpsoTerminationNames, termination, "unknown");
}

std::vector<std::string> QpsoOptions::Validate() const {
  internal::OptionChecks c("qpso.");
  if (num_particles <= 0) {
    c.RequireInt(false, "num_particles", num_particles, "must be > 0");
  } else {
    c.RequireInt(num_particles <= kMaxParticles, "num_particles", num_particles,
                 "must be <= " + std::to_string(kMaxParticles));
  }
  if (max_iterations <= 0) {
    c.RequireInt(false, "max_iterations", max_iterations, "must be > 0");
  } else {
    c.RequireInt(max_iterations <= kMaxIterations, "max_iterations", max_iterations,
                 "must be <= " + std::to_string(kMaxIterations));
  }
  const std::string alpha_rule = "must be in (0, " + FormatShortest(kQpsoMaxAlpha) +
                                 "); QPSO diverges for alpha >= " + FormatShortest(kQpsoMaxAlpha);
  const std::pair<const char*, double> alphas[] = {{"alpha_start", alpha_start},
                                                   {"alpha_end", alpha_end}};
  for (const auto& [name, value] : alphas) {
    if (!(value > 0.0 && value < kQpsoMaxAlpha)) c.Fail(name, FormatShortest(value), alpha_rule);
  }
  if (!(function_tolerance >= 0.0) || !std::isfinite(function_tolerance)) {
    c.Fail("function_tolerance", FormatShortest(function_tolerance), "must be finite and >= 0");
  }
  if (stall_iterations < 0) {
    c.RequireInt(false, "stall_iterations", stall_iterations, "must be >= 0 (0 = off)");
  } else if (max_iterations > 0 && stall_iterations > max_iterations) {
    c.RequireInt(false, "stall_iterations", stall_iterations,
                 "must be <= qpso.max_iterations = " + std::to_string(max_iterations));
  }
  if (function_tolerance > 0.0 && stall_iterations == 0) {
    c.Add("qpso.function_tolerance = " + FormatShortest(function_tolerance) +
          " with qpso.stall_iterations = 0: the tolerance needs stall_iterations > 0");
  }
  switch (bounds_handling) {
    case BoundsHandling::kClamp:
    case BoundsHandling::kReflect:
    case BoundsHandling::kResample:
      break;
    default:
      c.RequireInt(false, "bounds_handling", static_cast<int>(bounds_handling),
                   "must be kClamp, kReflect or kResample");
  }
  return c.Take();
}

std::vector<std::string> QpsoProblem::Validate() const {
  std::vector<std::string> errors;
  if (num_dimensions <= 0) {
    errors.push_back("qpso.problem.num_dimensions = " + std::to_string(num_dimensions) +
                     ": must be > 0");
  }
  const size_t d = num_dimensions > 0 ? static_cast<size_t>(num_dimensions) : 0;
  if (lower.size() != d) {
    errors.push_back("qpso.problem.lower has " + std::to_string(lower.size()) +
                     " entries: must have num_dimensions = " + std::to_string(num_dimensions));
  }
  if (upper.size() != d) {
    errors.push_back("qpso.problem.upper has " + std::to_string(upper.size()) +
                     " entries: must have num_dimensions = " + std::to_string(num_dimensions));
  }
  const bool box_sized = d > 0 && lower.size() == d && upper.size() == d;
  bool box_valid = box_sized;
  for (size_t j = 0; j < lower.size(); ++j) {
    if (!std::isfinite(lower[j])) {
      errors.push_back("qpso.problem.lower[" + std::to_string(j) +
                       "] = " + FormatShortest(lower[j]) + ": must be finite");
      box_valid = false;
    }
  }
  for (size_t j = 0; j < upper.size(); ++j) {
    if (!std::isfinite(upper[j])) {
      errors.push_back("qpso.problem.upper[" + std::to_string(j) +
                       "] = " + FormatShortest(upper[j]) + ": must be finite");
      box_valid = false;
    }
  }
  if (box_sized) {
    for (size_t j = 0; j < d; ++j) {
      if (lower[j] > upper[j]) {
        errors.push_back("qpso.problem.lower[" + std::to_string(j) +
                         "] = " + FormatShortest(lower[j]) + " > upper[" + std::to_string(j) +
                         "] = " + FormatShortest(upper[j]) +
                         ": the box is empty, lower must be <= upper");
        box_valid = false;
      }
    }
  }
  if (!cost) errors.push_back("qpso.problem.cost is empty: must be set");
  for (size_t k = 0; k < initial_positions.size(); ++k) {
    const std::vector<double>& x = initial_positions[k];
    const std::string name = "qpso.problem.initial_positions[" + std::to_string(k) + "]";
    if (x.size() != d) {
      errors.push_back(name + " has " + std::to_string(x.size()) +
                       " entries: must have num_dimensions = " + std::to_string(num_dimensions));
      continue;
    }
    for (size_t j = 0; j < d; ++j) {
      const std::string entry = name + "[" + std::to_string(j) + "] = " + FormatShortest(x[j]);
      if (!std::isfinite(x[j])) {
        errors.push_back(entry + ": must be finite");
      } else if (box_valid && (x[j] < lower[j] || x[j] > upper[j])) {
        errors.push_back(entry + ": must be inside [lower, upper] = [" + FormatShortest(lower[j]) +
                         ", " + FormatShortest(upper[j]) + "]");
      }
    }
  }
  return errors;
}

std::string QpsoSummary::BriefReport() const {
  if (termination == QpsoTermination::kInvalidInput) {
    const size_t end = error.find('\n');
    std::string report = "QPSO: invalid_input: " + error.substr(0, end);
    if (end != std::string::npos) {
      const auto more = std::count(error.begin(), error.end(), '\n');
      report += " (and " + std::to_string(more) + " more)";
    }
    return report;
  }
  char buffer[256];
  std::snprintf(buffer, sizeof(buffer),
                "QPSO: %s after %d iterations, %lld evaluations, best cost %.6g (initial %.6g), "
                "%.3f s on %d thread%s",
                QpsoTerminationName(termination), num_iterations,
                static_cast<long long>(num_evaluations), final_best_cost, initial_best_cost, wall_s,
                num_threads_used, num_threads_used == 1 ? "" : "s");
  return buffer;
}

QpsoSummary MinimizeQpso(const QpsoProblem& problem, const QpsoOptions& options, Executor* executor,
                         const QpsoCallback& callback, std::stop_token stop) {
  const auto start_time = std::chrono::steady_clock::now();
  InlineExecutor inline_executor;
  if (executor == nullptr) executor = &inline_executor;

  QpsoSummary summary;
  summary.num_threads_used = executor->NumThreads();
  std::vector<std::string> errors = options.Validate();
  for (std::string& e : problem.Validate()) errors.push_back(std::move(e));
  if (options.num_particles > 0 &&
      problem.initial_positions.size() > static_cast<size_t>(options.num_particles)) {
    errors.push_back(
        "qpso.problem.initial_positions has " + std::to_string(problem.initial_positions.size()) +
        " entries: must be <= qpso.num_particles = " + std::to_string(options.num_particles));
  }
  const auto elapsed_s = [&] {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_time).count();
  };
  if (!errors.empty()) {
    summary.termination = QpsoTermination::kInvalidInput;
    for (size_t k = 0; k < errors.size(); ++k) summary.error += (k ? "\n" : "") + errors[k];
    summary.wall_s = elapsed_s();
    return summary;
  }

  const int n = options.num_particles;
  const int d = problem.num_dimensions;
  const size_t nd = static_cast<size_t>(n) * d;
  const double* lower = problem.lower.data();
  const double* upper = problem.upper.data();
  std::mt19937_64 rng(options.seed);

  // All state is allocated here, once; the iterations below allocate nothing.
  std::vector<double> x(nd), pbest(nd), cost(n), pbest_cost(n, kInf), mbest(d), best_x(d);
  std::vector<unsigned char> evaluated(n);
  const int stall = options.stall_iterations;
  std::vector<double> recent_best(stall > 0 ? stall + 1 : 0);  // ring buffer for the stall test

  EvaluationJob job;
  job.cost = &problem.cost;
  job.stop = &stop;
  job.num_dimensions = d;
  job.num_points = n;
  // A few tasks per thread balance uneven costs without paying the executor's per-task
  // overhead for every particle.
  const int num_tasks = std::min(n, 4 * std::max(1, executor->NumThreads()));
  job.points_per_task = (n + num_tasks - 1) / num_tasks;
  job.costs = cost.data();
  job.evaluated = evaluated.data();
  const std::function<void(int)> task = [&job](int t) { job.RunTask(t); };
  const auto evaluate = [&](const double* points) {
    job.points = points;
    std::fill(evaluated.begin(), evaluated.end(), 0);
    executor->ParallelFor(0, num_tasks, task);
    for (int i = 0; i < n; ++i) summary.num_evaluations += evaluated[i];
  };

  int best = 0;  // index of gbest among the pbests
  const auto update_best_x = [&] {
    std::copy_n(pbest.data() + static_cast<size_t>(best) * d, d, best_x.data());
  };
  const auto finish = [&](QpsoTermination termination) {
    summary.termination = termination;
    summary.final_best_cost = pbest_cost[best];
    summary.best_x = best_x;
    summary.usable = std::isfinite(summary.final_best_cost);
    if (termination == QpsoTermination::kMaxIterations && !summary.usable) {
      summary.termination = QpsoTermination::kNoFeasiblePoint;
    }
    summary.wall_s = elapsed_s();
    return summary;
  };

  // Step 3: initial positions, the caller's first, the rest uniform in the box.
  for (int i = 0; i < n; ++i) {
    double* xi = x.data() + static_cast<size_t>(i) * d;
    if (static_cast<size_t>(i) < problem.initial_positions.size()) {
      std::copy_n(problem.initial_positions[i].data(), d, xi);
      continue;
    }
    for (int j = 0; j < d; ++j) {
      xi[j] = std::min(upper[j], lower[j] + (upper[j] - lower[j]) * UniformHalfOpen(rng));
    }
  }
  evaluate(x.data());
  pbest = x;
  for (int i = 0; i < n; ++i) {
    if (evaluated[i]) pbest_cost[i] = cost[i];
    if (pbest_cost[i] < pbest_cost[best]) best = i;
  }
  update_best_x();
  summary.initial_best_cost = pbest_cost[best];
  if (stop.stop_requested()) return finish(QpsoTermination::kCancelled);

  int stall_start = 0;  // first iteration whose best cost the stall test may look back to
  const auto record_best = [&](int t) {
    if (stall > 0) recent_best[t % (stall + 1)] = pbest_cost[best];
  };
  record_best(0);

  // Returns true when the callback asked to stop. kObjectiveChanged re-evaluates every pbest
  // under the new objective; one that a cancellation left unevaluated gets +inf, because its
  // old cost belongs to the old objective.
  const auto report = [&](int t, double alpha) {
    if (!callback) return false;
    QpsoIteration it;
    it.iteration = t;
    it.alpha = alpha;
    it.best_cost = pbest_cost[best];
    it.best_x = &best_x;
    it.num_evaluations = summary.num_evaluations;
    const QpsoCallbackResult result = callback(it);
    if (result == QpsoCallbackResult::kStop) return true;
    if (result == QpsoCallbackResult::kObjectiveChanged) {
      evaluate(pbest.data());
      best = 0;
      for (int i = 0; i < n; ++i) {
        pbest_cost[i] = evaluated[i] ? cost[i] : kInf;
        if (pbest_cost[i] < pbest_cost[best]) best = i;
      }
      update_best_x();
      stall_start = t;
      record_best(t);
    }
    return false;
  };
  if (report(0, options.alpha_start)) return finish(QpsoTermination::kStoppedByCallback);

  const double inv_n = 1.0 / n;
  const int num_iterations = options.max_iterations;
  for (int t = 1; t <= num_iterations; ++t) {
    if (stop.stop_requested()) return finish(QpsoTermination::kCancelled);
    const double alpha = options.alpha_start + (options.alpha_end - options.alpha_start) *
                                                   (static_cast<double>(t) / num_iterations);
    // Eq. 16, summed in particle order.
    std::fill(mbest.begin(), mbest.end(), 0.0);
    for (int i = 0; i < n; ++i) {
      const double* pi = pbest.data() + static_cast<size_t>(i) * d;
      for (int j = 0; j < d; ++j) mbest[j] += pi[j];
    }
    for (int j = 0; j < d; ++j) mbest[j] *= inv_n;

    // Eqs. 15 and 14. Three draws per coordinate, in particle-major order; the sign comes from
    // the lowest bit of u's draw, which the 53-bit mantissa of u does not use.
    const double* g = best_x.data();
    for (int i = 0; i < n; ++i) {
      double* xi = x.data() + static_cast<size_t>(i) * d;
      const double* pi = pbest.data() + static_cast<size_t>(i) * d;
      for (int j = 0; j < d; ++j) {
        const double r1 = UniformPositive(rng());
        const double r2 = UniformPositive(rng());
        const uint64_t raw = rng();
        const double u = UniformPositive(raw);
        const double phi = r1 / (r1 + r2);
        const double attractor = phi * pi[j] + (1.0 - phi) * g[j];
        const double step = alpha * std::abs(mbest[j] - xi[j]) * -std::log(u);
        double v = (raw & 1) ? attractor + step : attractor - step;
        if (v < lower[j] || v > upper[j]) {
          switch (options.bounds_handling) {
            case QpsoOptions::BoundsHandling::kClamp:
              v = std::clamp(v, lower[j], upper[j]);
              break;
            case QpsoOptions::BoundsHandling::kReflect:
              v = Reflect(v, lower[j], upper[j]);
              break;
            case QpsoOptions::BoundsHandling::kResample:
              v = std::min(upper[j], lower[j] + (upper[j] - lower[j]) * UniformHalfOpen(rng));
              break;
          }
        }
        xi[j] = v;
      }
    }

    evaluate(x.data());
    // Steps 4 and 5, in particle order. gbest moves only on a strict improvement.
    for (int i = 0; i < n; ++i) {
      if (!evaluated[i] || !(cost[i] < pbest_cost[i])) continue;
      pbest_cost[i] = cost[i];
      std::copy_n(x.data() + static_cast<size_t>(i) * d, d,
                  pbest.data() + static_cast<size_t>(i) * d);
      if (cost[i] < pbest_cost[best]) best = i;
    }
    update_best_x();
    if (stop.stop_requested()) {
      summary.num_iterations = t - 1;  // this iteration's evaluations may be incomplete
      return finish(QpsoTermination::kCancelled);
    }
    summary.num_iterations = t;
    record_best(t);

    if (report(t, alpha)) return finish(QpsoTermination::kStoppedByCallback);
    if (stall > 0 && t - stall >= stall_start) {
      const double before = recent_best[(t - stall) % (stall + 1)];
      const double now = pbest_cost[best];
      if (std::isfinite(before) && std::isfinite(now) &&
          before - now <= options.function_tolerance * std::abs(before)) {
        return finish(QpsoTermination::kFunctionTolerance);
      }
    }
  }
  return finish(QpsoTermination::kMaxIterations);
}

}  // namespace calibd
