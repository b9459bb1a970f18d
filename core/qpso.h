// Quantum-behaved particle swarm optimization (QPSO): a derivative-free global minimizer over a
// box, as introduced by Sun, Feng & Xu (2004) with the mean-best position of Sun, Xu & Feng
// (2004), and used by the seed paper (Wang & Hu 2018, section 3, eqs. 13-16, and section 4,
// steps 3-7).
//
// The algorithm, for a swarm of M particles in D dimensions (minimization):
//   initialization (iteration 0): x_i = the caller's initial positions, the rest uniform in the
//     box; every particle is evaluated; pbest_i = x_i; gbest = the best pbest.
//   iteration t = 1 .. max_iterations:
//     a(t) = alpha_start + (alpha_end - alpha_start) * t / max_iterations
//     mbest_j = (1 / M) sum_i pbest_ij                                      (eq. 16)
//     for every particle i and dimension j, with r1, r2, u ~ U(0, 1]:
//       phi = r1 / (r1 + r2)
//       p_ij = phi * pbest_ij + (1 - phi) * gbest_j                         (eq. 15)
//       x_ij = p_ij +/- a(t) * |mbest_j - x_ij| * ln(1 / u)                 (eq. 14)
//       with + or - chosen with probability 1/2, then brought back into the box
//       (QpsoOptions::bounds_handling);
//     every particle is evaluated; pbest_i = x_i where f(x_i) < f(pbest_i) (step 4);
//     gbest = the best pbest (step 5); stop on budget, tolerance, callback or cancellation
//     (step 6). The result is gbest (step 7).
//
// Reproducibility: every random number is drawn on the calling thread, in a fixed order, from
// std::mt19937_64 seeded with QpsoOptions::seed (its output sequence is fixed by the C++
// standard, and the conversion to doubles is done here, not by std::uniform_real_distribution,
// whose output is implementation-defined). Only the cost evaluations run on the executor, each
// writing its own slot, and all reductions (mbest, gbest) run serially in particle order. The
// result is therefore bit-identical for the same seed whatever the executor and its number of
// threads, provided cost() itself is deterministic. The stream, for the record (a test
// re-implements it): initialization draws one w per coordinate of every particle without an
// initial position, x = lower + (upper - lower) * (w >> 11) * 2^-53; each iteration draws, per
// particle and then per dimension, r1, r2 and u, each ((w >> 11) + 1) * 2^-53, the sign being +
// when u's w is odd, and kResample draws one more w right after a coordinate it resamples.
//
// Names: the seed paper calls mbest "gBest" in eqs. 14 and 16 and gbest "p_g" in eq. 15.
//
// Evaluations: num_particles at initialization and num_particles per iteration, plus
// num_particles for every kObjectiveChanged returned by the callback.
#pragma once

#include <cstdint>
#include <functional>
#include <stop_token>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/executor.h"
#include "core/internal/enum_names.h"

namespace calibd {

// Upper bound of the contraction-expansion coefficient: a single QPSO particle converges for
// a < e^gamma = 1.781... (gamma = Euler's constant) and diverges above (Sun, Fang, Wu, Palade
// & Xu 2012, "QPSO: analysis of individual particle behavior and parameter selection").
inline constexpr double kQpsoMaxAlpha = 1.781;

struct QpsoOptions {
  // How a coordinate that the update (eq. 14) puts outside [lower_j, upper_j] is brought back.
  enum class BoundsHandling {
    // Set to the nearest bound. Keeps the move's direction; piles points up on the faces of
    // the box, which helps when the minimum is on a face and wastes evaluations otherwise.
    kClamp,
    // Mirror at the crossed bound (folded as often as needed: x - lower taken modulo
    // 2 * (upper - lower), then mirrored). Keeps the search density continuous at the faces
    // and puts no mass exactly on them.
    kReflect,
    // Draw the coordinate anew, uniformly in [lower_j, upper_j] (one extra random number,
    // drawn serially like all others, so reproducibility is kept).
    kResample,
  };

  // Swarm size M. Range [1, 1000000]. Default 50 (the seed paper's).
  int num_particles = 50;
  // Iteration budget, not counting initialization (iteration 0). Range [1, 100000000].
  // Default 600 (the seed paper's). Evaluations are num_particles * (max_iterations + 1).
  int max_iterations = 600;
  // Contraction-expansion coefficient a(t) (eq. 14), dimensionless, linear in t from
  // alpha_start (t = 0) to alpha_end (t = max_iterations). Each in (0, kQpsoMaxAlpha); larger
  // values explore more, smaller values converge faster. Defaults 1.0 -> 0.5 (Sun et al.).
  // Set both equal for a constant coefficient.
  double alpha_start = 1.0;
  double alpha_end = 0.5;
  // Seed of the random number generator; the same seed gives bit-identical results.
  uint64_t seed = 1;
  // Stall test (off by default): stop with kFunctionTolerance after iteration t when
  //   best_cost(t - stall_iterations) - best_cost(t) <= function_tolerance * |best_cost(t -
  //   stall_iterations)|,
  // i.e. gbest's cost improved by at most this fraction over the last stall_iterations
  // iterations (both costs finite). function_tolerance is relative and dimensionless, >= 0
  // (0 = stop only when there was no improvement at all). stall_iterations is a number of
  // iterations, >= 0; 0 turns the test off. Defaults 0 and 0.
  double function_tolerance = 0.0;
  int stall_iterations = 0;
  // Default kReflect. On the classic benchmarks of tests/core/qpso_test.cpp (median over 31
  // seeds) it beat kClamp on Rastrigin at 20 and 30 dimensions (17 vs 22, 36 vs 48), was
  // within the seed-to-seed spread of it on Sphere, Rosenbrock and Griewank (Griewank 30-D:
  // 0.012 vs 0.007), and had fewer bad outliers than kResample (Rosenbrock 30-D worst run 430
  // vs 3500).
  BoundsHandling bounds_handling = BoundsHandling::kReflect;

  // Every violated rule, one line each, naming the field, the value and the rule
  // ("qpso.num_particles = 0: must be > 0"); empty when the options are valid.
  std::vector<std::string> Validate() const;
};

inline constexpr internal::EnumName<QpsoOptions::BoundsHandling> kBoundsHandlingNames[] = {
    {QpsoOptions::BoundsHandling::kClamp, "clamp"},
    {QpsoOptions::BoundsHandling::kReflect, "reflect"},
    {QpsoOptions::BoundsHandling::kResample, "resample"}};
CALIBD_ENUM_JSON(QpsoOptions::BoundsHandling, kBoundsHandlingNames)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(QpsoOptions, num_particles, max_iterations, alpha_start,
                                   alpha_end, seed, function_tolerance, stall_iterations,
                                   bounds_handling)

struct QpsoProblem {
  // D, >= 1.
  int num_dimensions = 0;
  // The search box, D entries each, finite, lower[j] <= upper[j]. lower[j] == upper[j] fixes
  // dimension j. Every point passed to cost() lies inside the box.
  std::vector<double> lower, upper;
  // The function to minimize, at x[0 .. D-1]. Must be thread-safe (it is called concurrently
  // from the executor's threads) and deterministic for reproducible results. May return +inf
  // for an infeasible point; NaN is treated as +inf.
  std::function<double(const double* x)> cost;
  // Optional starting positions of the first particles (e.g. the start estimate as particle
  // 0), each with D finite entries inside the box; at most QpsoOptions::num_particles of them
  // (checked by MinimizeQpso). The other particles start uniformly in the box.
  std::vector<std::vector<double>> initial_positions;

  // Every violated rule, one line each ("qpso.problem.lower[2] = nan: must be finite").
  std::vector<std::string> Validate() const;
};

enum class QpsoCallbackResult {
  kContinue,
  // Stop now; MinimizeQpso returns kStoppedByCallback with the best point so far.
  kStop,
  // The caller changed what cost() computes (e.g. re-solved quantities cost() depends on):
  // every pbest is re-evaluated (num_particles evaluations) and gbest recomputed from them
  // before the next iteration; the stall test restarts.
  kObjectiveChanged,
};

// The swarm's state as reported to the callback.
struct QpsoIteration {
  int iteration = 0;       // 0 after initialization, then 1 .. max_iterations
  double alpha = 0.0;      // a(t) used in this iteration (alpha_start at iteration 0)
  double best_cost = 0.0;  // cost of gbest (+inf while no feasible point was found)
  const std::vector<double>* best_x = nullptr;  // gbest, D entries; valid during the call only
  int64_t num_evaluations = 0;                  // cost() calls so far
};

// Called on the calling thread after initialization (iteration 0) and after every iteration.
using QpsoCallback = std::function<QpsoCallbackResult(const QpsoIteration&)>;

enum class QpsoTermination {
  kNotRun,
  kMaxIterations,      // the iteration budget was used up
  kFunctionTolerance,  // the stall test (function_tolerance, stall_iterations) fired
  kCancelled,          // the stop_token was triggered
  kStoppedByCallback,  // the callback returned kStop
  kInvalidInput,       // options or problem invalid, see QpsoSummary::error; nothing evaluated
  kNoFeasiblePoint,    // the budget was used and every evaluated cost was +inf or NaN
};

inline constexpr internal::EnumName<QpsoTermination> kQpsoTerminationNames[] = {
    {QpsoTermination::kNotRun, "not_run"},
    {QpsoTermination::kMaxIterations, "max_iterations"},
    {QpsoTermination::kFunctionTolerance, "function_tolerance"},
    {QpsoTermination::kCancelled, "cancelled"},
    {QpsoTermination::kStoppedByCallback, "stopped_by_callback"},
    {QpsoTermination::kInvalidInput, "invalid_input"},
    {QpsoTermination::kNoFeasiblePoint, "no_feasible_point"}};
CALIBD_ENUM_JSON(QpsoTermination, kQpsoTerminationNames)

const char* QpsoTerminationName(QpsoTermination termination);

struct QpsoSummary {
  QpsoTermination termination = QpsoTermination::kNotRun;
  // True when best_x holds an evaluated point of finite cost. After kCancelled and
  // kStoppedByCallback it is the best of all points evaluated until then (a cancellation in
  // the middle of an iteration keeps that iteration's finished evaluations, but
  // num_iterations does not count the iteration).
  bool usable = false;
  int num_iterations = 0;       // iterations completed, not counting initialization
  int64_t num_evaluations = 0;  // cost() calls
  // Cost of gbest after initialization and at the end (+inf when none was finite; written
  // as null in JSON).
  double initial_best_cost = 0.0;
  double final_best_cost = 0.0;
  std::vector<double> best_x;  // gbest, D entries (empty on kInvalidInput)
  double wall_s = 0.0;         // wall-clock time of the whole call, s
  int num_threads_used = 0;    // the executor's NumThreads() (1 for nullptr)
  std::string error;           // kInvalidInput: every violated rule, one per line

  // One line, e.g. "QPSO: max_iterations after 600 iterations, 30050 evaluations, best cost
  // 1.234e-05 (initial 12.5), 0.021 s on 2 threads".
  std::string BriefReport() const;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(QpsoSummary, termination, usable, num_iterations,
                                   num_evaluations, initial_best_cost, final_best_cost, best_x,
                                   wall_s, num_threads_used, error)

// Minimizes problem.cost over the box. Never aborts on bad input: invalid options or problem
// give kInvalidInput with the reasons in QpsoSummary::error. `executor` runs the evaluations
// (nullptr: inline on the calling thread); `callback` may be empty; `stop` is checked between
// iterations and before each evaluation, and returns kCancelled with the best point so far.
QpsoSummary MinimizeQpso(const QpsoProblem& problem, const QpsoOptions& options,
                         Executor* executor = nullptr, const QpsoCallback& callback = {},
                         std::stop_token stop = {});

}  // namespace calibd
