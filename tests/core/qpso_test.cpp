#include "core/qpso.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <new>
#include <ostream>
#include <random>
#include <stop_token>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "core/internal/test_functions.h"
#include "runtime/thread_pool.h"

// Counts heap allocations, for the test that the iterations allocate nothing. GCC 12 cannot
// see that the replaced operator new and delete match malloc and free and warns at every
// inlined new/delete pair of this file.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
namespace {
std::atomic<int64_t> g_num_allocations{0};
}  // namespace
void* operator new(std::size_t size) {
  ++g_num_allocations;
  if (void* p = std::malloc(size == 0 ? 1 : size)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

namespace calibd {
namespace {

using internal::GriewankFunction;
using internal::RastriginFunction;
using internal::RosenbrockFunction;
using internal::SphereFunction;
using ::testing::HasSubstr;

constexpr double kInf = std::numeric_limits<double>::infinity();

QpsoProblem BoxProblem(int d, double lower, double upper,
                       std::function<double(const double*)> cost) {
  QpsoProblem problem;
  problem.num_dimensions = d;
  problem.lower.assign(d, lower);
  problem.upper.assign(d, upper);
  problem.cost = std::move(cost);
  return problem;
}

QpsoProblem SphereProblem(int d) {
  return BoxProblem(d, -100.0, 100.0, [d](const double* x) { return SphereFunction(x, d); });
}

bool BitEqual(const std::vector<double>& a, const std::vector<double>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(double)) == 0;
}

// ---------------------------------------------------------------------------------------------
// Classic benchmarks, in the setting of Sun, Xu & Feng (2004, "A global search strategy of
// quantum-behaved particle swarm optimization"): 20 particles, 1000 / 1500 / 2000 iterations at
// 10 / 20 / 30 dimensions, a(t) linear 1.0 -> 0.5, and the asymmetric initialization usual in
// that literature (the swarm starts away from the optimum, in the upper part of the box; passed
// here as initial_positions). Boxes: Sphere and Rosenbrock [-100, 100], Rastrigin [-5.12, 5.12],
// Griewank [-600, 600].
//
// Measured with this implementation (default kReflect), median over seeds 1..31, and in
// brackets the median over seeds 1..5 that this test asserts on:
//   Sphere      7e-37 / 2e-18 / 5e-12   [6e-36 / 5e-18 / 9e-12]
//   Rosenbrock  6.3 / 70 / 93           [21 / 17 / 89]  (heavy tail: single runs up to ~800)
//   Rastrigin   5.0 / 17 / 36           [5.0 / 22 / 35]
//   Griewank    0.064 / 0.017 / 0.012   [0.058 / 0.017 / 0.023]
// This is the level Sun et al. report for QPSO in this setting (mean best fitness of order
// 1e-40 / 1e-20 / 1e-13 on Sphere, tens to ~200 on Rosenbrock, ~5 / ~20 / ~40 on Rastrigin
// and a few 0.01 on Griewank), far better than the standard PSO of that time. The thresholds
// leave a margin of 2-3x over the asserted medians (orders of magnitude on Sphere): a changed
// random stream passes, a broken update rule fails by far. Tried: always taking the + sign of
// eq. 14, a fixed step instead of ln(1/u), or the attractor at pbest alone (phi = 1) each give
// medians 10x to 1e20x above the thresholds. Replacing mbest by gbest in eq. 14 (Sun's first
// variant) still passes here; FirstIterationsFollowEquations14To16 catches that.
// ---------------------------------------------------------------------------------------------
struct BenchmarkCase {
  const char* name;
  double (*function)(const double*, int);
  int num_dimensions;
  double box;         // search box [-box, box]^D
  double init_lower;  // initial positions uniform in [init_lower, init_upper]^D
  double init_upper;
  double median_at_most;  // threshold on the median over the seeds
};

void PrintTo(const BenchmarkCase& c, std::ostream* os) {
  *os << c.name << " D=" << c.num_dimensions << " median <= " << c.median_at_most;
}

std::string CaseName(const ::testing::TestParamInfo<BenchmarkCase>& info) {
  return std::string(info.param.name) + std::to_string(info.param.num_dimensions);
}

class QpsoBenchmark : public ::testing::TestWithParam<BenchmarkCase> {};

TEST_P(QpsoBenchmark, MedianOverSeedsReachesQpsoLevel) {
  const BenchmarkCase& c = GetParam();
  const int d = c.num_dimensions;
  const int num_iterations = d == 10 ? 1000 : d == 20 ? 1500 : 2000;
  constexpr int kNumSeeds = 5;
  std::vector<double> finals;
  for (int seed = 1; seed <= kNumSeeds; ++seed) {
    QpsoProblem problem =
        BoxProblem(d, -c.box, c.box, [f = c.function, d](const double* x) { return f(x, d); });
    QpsoOptions options;
    options.num_particles = 20;
    options.max_iterations = num_iterations;
    options.seed = seed;
    std::mt19937_64 rng(1000 + seed);
    std::uniform_real_distribution<double> init(c.init_lower, c.init_upper);
    for (int i = 0; i < options.num_particles; ++i) {
      std::vector<double> x(d);
      for (double& v : x) v = init(rng);
      problem.initial_positions.push_back(x);
    }
    const QpsoSummary summary = MinimizeQpso(problem, options);
    ASSERT_EQ(summary.termination, QpsoTermination::kMaxIterations) << summary.BriefReport();
    ASSERT_TRUE(summary.usable);
    EXPECT_EQ(summary.num_evaluations, 20LL * (num_iterations + 1));
    // The reported cost is the cost of the reported point.
    EXPECT_EQ(summary.final_best_cost, c.function(summary.best_x.data(), d));
    EXPECT_LT(summary.final_best_cost, summary.initial_best_cost);
    finals.push_back(summary.final_best_cost);
  }
  std::sort(finals.begin(), finals.end());
  const double median = finals[kNumSeeds / 2];
  EXPECT_LE(median, c.median_at_most) << "median over " << kNumSeeds << " seeds";
  char text[32];
  std::snprintf(text, sizeof(text), "%.4g", median);
  RecordProperty("median_final_cost", text);
}

INSTANTIATE_TEST_SUITE_P(
    SunEtAl2004Setting, QpsoBenchmark,
    ::testing::Values(BenchmarkCase{"Sphere", SphereFunction, 10, 100, 50, 100, 1e-30},
                      BenchmarkCase{"Sphere", SphereFunction, 20, 100, 50, 100, 1e-14},
                      BenchmarkCase{"Sphere", SphereFunction, 30, 100, 50, 100, 1e-9},
                      BenchmarkCase{"Rosenbrock", RosenbrockFunction, 10, 100, 15, 30, 60},
                      BenchmarkCase{"Rosenbrock", RosenbrockFunction, 20, 100, 15, 30, 150},
                      BenchmarkCase{"Rosenbrock", RosenbrockFunction, 30, 100, 15, 30, 250},
                      BenchmarkCase{"Rastrigin", RastriginFunction, 10, 5.12, 2.56, 5.12, 12},
                      BenchmarkCase{"Rastrigin", RastriginFunction, 20, 5.12, 2.56, 5.12, 45},
                      BenchmarkCase{"Rastrigin", RastriginFunction, 30, 5.12, 2.56, 5.12, 80},
                      BenchmarkCase{"Griewank", GriewankFunction, 10, 600, 300, 600, 0.15},
                      BenchmarkCase{"Griewank", GriewankFunction, 20, 600, 300, 600, 0.06},
                      BenchmarkCase{"Griewank", GriewankFunction, 30, 600, 300, 600, 0.06}),
    CaseName);

// The update rule itself, against a plain re-implementation of the header's description:
// eqs. 14-16 with the documented random stream (std::mt19937_64(seed); per particle and
// dimension three draws r1, r2, u, each (draw >> 11) + 1 times 2^-53, the sign + when u's draw
// is odd). With every particle's start given, no draw is spent on initialization. Three
// iterations, so that mbest (the mean of the pbests, not of the current positions) and the
// pbest update are both exercised; the box is wide enough that no bound is hit.
TEST(Qpso, FirstIterationsFollowEquations14To16) {
  const int n = 4, d = 3, num_iterations = 3;
  const std::vector<std::vector<double>> start = {
      {1.0, -2.0, 3.0}, {-4.0, 5.0, 0.5}, {2.5, 2.5, -1.0}, {0.0, -3.0, 4.0}};
  // Not separable and not symmetric, so that pbests and gbest differ from particle to particle.
  const auto f = [](const double* x) {
    return (x[0] - 1.0) * (x[0] - 1.0) + 2.0 * (x[1] + 0.5) * (x[1] + 0.5) +
           (x[2] - x[0]) * (x[2] - x[0]);
  };
  std::vector<std::vector<double>> evaluated;
  QpsoProblem problem = BoxProblem(d, -1e6, 1e6, [&](const double* x) {
    evaluated.emplace_back(x, x + d);
    return f(x);
  });
  problem.initial_positions = start;
  QpsoOptions options;
  options.num_particles = n;
  options.max_iterations = num_iterations;
  options.seed = 12345;
  const QpsoSummary summary = MinimizeQpso(problem, options);
  ASSERT_EQ(evaluated.size(), static_cast<size_t>(n * (num_iterations + 1)));

  std::mt19937_64 rng(12345);
  const auto draw = [&](uint64_t* raw) {
    *raw = rng();
    return static_cast<double>((*raw >> 11) + 1) * 0x1.0p-53;
  };
  std::vector<std::vector<double>> x = start, pbest = start;
  std::vector<double> pbest_cost(n);
  for (int i = 0; i < n; ++i) pbest_cost[i] = f(start[i].data());
  int g =
      static_cast<int>(std::min_element(pbest_cost.begin(), pbest_cost.end()) - pbest_cost.begin());
  for (int t = 1; t <= num_iterations; ++t) {
    const double alpha = 1.0 + (0.5 - 1.0) * t / num_iterations;
    std::vector<double> mbest(d, 0.0);
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < d; ++j) mbest[j] += pbest[i][j] / n;
    }
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < d; ++j) {
        uint64_t raw;
        const double r1 = draw(&raw), r2 = draw(&raw), u = draw(&raw);
        const double p = (r1 * pbest[i][j] + r2 * pbest[g][j]) / (r1 + r2);
        const double step = alpha * std::abs(mbest[j] - x[i][j]) * std::log(1.0 / u);
        x[i][j] = (raw & 1) ? p + step : p - step;
      }
      const std::vector<double>& got = evaluated[static_cast<size_t>(t) * n + i];
      for (int j = 0; j < d; ++j) {
        ASSERT_NEAR(got[j], x[i][j], 1e-12 * (1.0 + std::abs(x[i][j])))
            << "iteration " << t << " particle " << i << " dimension " << j;
      }
      x[i] = got;  // continue from the optimizer's exact values
    }
    for (int i = 0; i < n; ++i) {
      const double c = f(x[i].data());
      if (c < pbest_cost[i]) {
        pbest_cost[i] = c;
        pbest[i] = x[i];
      }
    }
    g = static_cast<int>(std::min_element(pbest_cost.begin(), pbest_cost.end()) -
                         pbest_cost.begin());
  }
  EXPECT_EQ(summary.best_x, pbest[g]);
  EXPECT_EQ(summary.final_best_cost, pbest_cost[g]);
}

// Pure random search: the best of `budget` points uniform in the box.
double RandomSearch(const QpsoProblem& problem, int64_t budget, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<double> x(problem.num_dimensions);
  double best = kInf;
  for (int64_t k = 0; k < budget; ++k) {
    for (int j = 0; j < problem.num_dimensions; ++j) {
      x[j] = std::uniform_real_distribution<double>(problem.lower[j], problem.upper[j])(rng);
    }
    best = std::min(best, problem.cost(x.data()));
  }
  return best;
}

TEST(Qpso, BeatsRandomSearchAtEqualBudgetOnEverySeed) {
  const int d = 10;
  const std::vector<QpsoProblem> problems = {
      SphereProblem(d),
      BoxProblem(d, -100, 100, [d](const double* x) { return RosenbrockFunction(x, d); }),
      BoxProblem(d, -5.12, 5.12, [d](const double* x) { return RastriginFunction(x, d); }),
      BoxProblem(d, -600, 600, [d](const double* x) { return GriewankFunction(x, d); })};
  QpsoOptions options;
  options.num_particles = 20;
  options.max_iterations = 250;
  for (size_t k = 0; k < problems.size(); ++k) {
    for (uint64_t seed = 1; seed <= 5; ++seed) {
      options.seed = seed;
      const QpsoSummary summary = MinimizeQpso(problems[k], options);
      const double random = RandomSearch(problems[k], summary.num_evaluations, 100 + seed);
      EXPECT_LT(summary.final_best_cost, 0.5 * random) << "problem " << k << " seed " << seed;
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Reproducibility.
// ---------------------------------------------------------------------------------------------
struct Trace {
  QpsoSummary summary;
  std::vector<double> best_costs;            // per iteration, from the callback
  std::vector<std::vector<double>> best_xs;  // per iteration
};

Trace RunTraced(const QpsoProblem& problem, const QpsoOptions& options, Executor* executor) {
  Trace trace;
  trace.summary = MinimizeQpso(problem, options, executor, [&](const QpsoIteration& it) {
    trace.best_costs.push_back(it.best_cost);
    trace.best_xs.push_back(*it.best_x);
    return QpsoCallbackResult::kContinue;
  });
  return trace;
}

void ExpectBitIdentical(const Trace& a, const Trace& b) {
  EXPECT_EQ(a.summary.termination, b.summary.termination);
  EXPECT_EQ(a.summary.num_evaluations, b.summary.num_evaluations);
  EXPECT_TRUE(BitEqual(a.summary.best_x, b.summary.best_x));
  EXPECT_TRUE(BitEqual(a.best_costs, b.best_costs));
  ASSERT_EQ(a.best_xs.size(), b.best_xs.size());
  for (size_t t = 0; t < a.best_xs.size(); ++t) {
    ASSERT_TRUE(BitEqual(a.best_xs[t], b.best_xs[t])) << "iteration " << t;
  }
}

// Rastrigin in 9 dimensions (the calibration problem's size) with some extra work per call,
// so that the pool's threads really interleave.
QpsoProblem Rastrigin9() {
  return BoxProblem(9, -5.12, 5.12, [](const double* x) {
    double sum = 0.0;
    for (int repeat = 0; repeat < 20; ++repeat) sum += RastriginFunction(x, 9);
    return sum / 20.0;
  });
}

TEST(Qpso, RepeatedRunsAreBitIdentical) {
  QpsoOptions options;
  options.max_iterations = 200;
  options.seed = 42;
  const QpsoProblem problem = Rastrigin9();
  const Trace a = RunTraced(problem, options, nullptr);
  const Trace b = RunTraced(problem, options, nullptr);
  ASSERT_EQ(a.best_costs.size(), 201u);
  ExpectBitIdentical(a, b);
}

TEST(Qpso, DifferentSeedsGiveDifferentRuns) {
  QpsoOptions options;
  options.max_iterations = 50;
  const QpsoProblem problem = Rastrigin9();
  options.seed = 1;
  const QpsoSummary a = MinimizeQpso(problem, options);
  options.seed = 2;
  const QpsoSummary b = MinimizeQpso(problem, options);
  EXPECT_FALSE(BitEqual(a.best_x, b.best_x));
}

TEST(Qpso, OneTwoAndFourThreadsGiveBitIdenticalResults) {
  const QpsoProblem problem = Rastrigin9();
  for (const auto bounds :
       {QpsoOptions::BoundsHandling::kClamp, QpsoOptions::BoundsHandling::kReflect,
        QpsoOptions::BoundsHandling::kResample}) {
    QpsoOptions options;
    options.max_iterations = 150;
    options.seed = 7;
    options.bounds_handling = bounds;
    const Trace inline_run = RunTraced(problem, options, nullptr);
    for (int threads : {1, 2, 4}) {
      ThreadPool pool(threads);
      const Trace pooled = RunTraced(problem, options, &pool);
      EXPECT_EQ(pooled.summary.num_threads_used, threads);
      SCOPED_TRACE("threads " + std::to_string(threads) + ", bounds handling " +
                   std::to_string(static_cast<int>(bounds)));
      ExpectBitIdentical(inline_run, pooled);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Control: callback, cancellation, tolerance, changed objective.
// ---------------------------------------------------------------------------------------------
TEST(Qpso, CallbackSeesEveryIterationAndTheLinearAlphaSchedule) {
  QpsoOptions options;
  options.num_particles = 10;
  options.max_iterations = 40;
  options.alpha_start = 1.2;
  options.alpha_end = 0.4;
  std::vector<QpsoIteration> seen;
  const QpsoSummary summary =
      MinimizeQpso(SphereProblem(3), options, nullptr, [&](const QpsoIteration& it) {
        seen.push_back(it);
        EXPECT_EQ(it.best_cost, SphereFunction(it.best_x->data(), 3));
        return QpsoCallbackResult::kContinue;
      });
  ASSERT_EQ(seen.size(), 41u);
  for (int t = 0; t <= 40; ++t) {
    EXPECT_EQ(seen[t].iteration, t);
    EXPECT_NEAR(seen[t].alpha, 1.2 + (0.4 - 1.2) * t / 40.0, 1e-15);
    EXPECT_EQ(seen[t].num_evaluations, 10 * (t + 1));
    if (t > 0) {
      EXPECT_LE(seen[t].best_cost, seen[t - 1].best_cost);  // gbest never worsens
    }
  }
  EXPECT_EQ(seen.back().best_cost, summary.final_best_cost);
  EXPECT_EQ(seen.front().best_cost, summary.initial_best_cost);
}

TEST(Qpso, CallbackStopReturnsTheBestSoFar) {
  QpsoOptions options;
  options.num_particles = 10;
  double best_at_stop = 0.0;
  const QpsoSummary summary =
      MinimizeQpso(SphereProblem(4), options, nullptr, [&](const QpsoIteration& it) {
        best_at_stop = it.best_cost;
        return it.iteration == 5 ? QpsoCallbackResult::kStop : QpsoCallbackResult::kContinue;
      });
  EXPECT_EQ(summary.termination, QpsoTermination::kStoppedByCallback);
  EXPECT_TRUE(summary.usable);
  EXPECT_EQ(summary.num_iterations, 5);
  EXPECT_EQ(summary.num_evaluations, 60);
  EXPECT_EQ(summary.final_best_cost, best_at_stop);
  EXPECT_EQ(summary.final_best_cost, SphereFunction(summary.best_x.data(), 4));
}

TEST(Qpso, StopTokenCancelsBetweenIterations) {
  std::stop_source source;
  QpsoOptions options;
  options.num_particles = 10;
  const QpsoSummary summary = MinimizeQpso(
      SphereProblem(4), options, nullptr,
      [&](const QpsoIteration& it) {
        if (it.iteration == 12) source.request_stop();
        return QpsoCallbackResult::kContinue;
      },
      source.get_token());
  EXPECT_EQ(summary.termination, QpsoTermination::kCancelled);
  EXPECT_TRUE(summary.usable);
  EXPECT_EQ(summary.num_iterations, 12);
  EXPECT_EQ(summary.num_evaluations, 130);
  EXPECT_EQ(summary.final_best_cost, SphereFunction(summary.best_x.data(), 4));
}

TEST(Qpso, StopTokenCancelsInsideAnEvaluationBatch) {
  std::stop_source source;
  std::atomic<int> calls{0};
  QpsoProblem problem = SphereProblem(4);
  problem.cost = [&](const double* x) {
    if (++calls == 237) source.request_stop();
    return SphereFunction(x, 4);
  };
  QpsoOptions options;  // 50 particles: the stop comes in the middle of iteration 4
  ThreadPool pool(2);
  const QpsoSummary summary = MinimizeQpso(problem, options, &pool, {}, source.get_token());
  EXPECT_EQ(summary.termination, QpsoTermination::kCancelled);
  EXPECT_TRUE(summary.usable);
  // Every call is counted; only calls already running when the stop came are allowed to end.
  EXPECT_EQ(summary.num_evaluations, calls.load());
  EXPECT_GE(summary.num_evaluations, 237);
  EXPECT_LT(summary.num_evaluations, 250);
  EXPECT_EQ(summary.num_iterations, 3);
  EXPECT_EQ(summary.final_best_cost, SphereFunction(summary.best_x.data(), 4));
}

TEST(Qpso, StopBeforeTheStartEvaluatesNothing) {
  std::stop_source source;
  source.request_stop();
  const QpsoSummary summary =
      MinimizeQpso(SphereProblem(3), QpsoOptions{}, nullptr, {}, source.get_token());
  EXPECT_EQ(summary.termination, QpsoTermination::kCancelled);
  EXPECT_FALSE(summary.usable);
  EXPECT_EQ(summary.num_evaluations, 0);
  EXPECT_EQ(summary.final_best_cost, kInf);
}

TEST(Qpso, FunctionToleranceStopsAStalledSwarm) {
  // A flat-bottomed function: once the swarm is in the flat region nothing improves.
  QpsoProblem problem =
      BoxProblem(3, -10, 10, [](const double* x) { return std::max(1.0, SphereFunction(x, 3)); });
  QpsoOptions options;
  options.num_particles = 10;
  options.max_iterations = 1000;
  options.function_tolerance = 1e-9;
  options.stall_iterations = 25;
  std::vector<double> best;
  const QpsoSummary summary = MinimizeQpso(problem, options, nullptr, [&](const QpsoIteration& it) {
    best.push_back(it.best_cost);
    return QpsoCallbackResult::kContinue;
  });
  EXPECT_EQ(summary.termination, QpsoTermination::kFunctionTolerance);
  EXPECT_TRUE(summary.usable);
  EXPECT_EQ(summary.final_best_cost, 1.0);
  ASSERT_LT(summary.num_iterations, 1000);
  const int t = summary.num_iterations;
  ASSERT_EQ(best.size(), static_cast<size_t>(t + 1));
  // It stopped at the first iteration where the rule held, not before.
  const auto rule = [&](int k) {
    return k >= 25 && best[k - 25] - best[k] <= 1e-9 * std::abs(best[k - 25]);
  };
  EXPECT_TRUE(rule(t));
  for (int k = 0; k < t; ++k) EXPECT_FALSE(rule(k)) << k;
}

TEST(Qpso, ObjectiveChangedReevaluatesEveryPersonalBest) {
  // Sphere around a centre that the callback moves from 0 to 3 at iteration 30.
  double centre = 0.0;  // written only on the calling thread, between evaluations
  const int d = 2;
  QpsoProblem problem = BoxProblem(d, -10, 10, [&](const double* x) {
    double sum = 0.0;
    for (int j = 0; j < d; ++j) sum += (x[j] - centre) * (x[j] - centre);
    return sum;
  });
  const auto shifted_cost = [&](const std::vector<double>& x) { return problem.cost(x.data()); };
  QpsoOptions options;
  options.num_particles = 10;
  options.max_iterations = 200;

  for (const bool announce : {true, false}) {
    centre = 0.0;
    std::vector<QpsoIteration> seen;
    std::vector<double> recomputed;  // the reported gbest's cost under the current objective
    const QpsoSummary summary =
        MinimizeQpso(problem, options, nullptr, [&](const QpsoIteration& it) {
          seen.push_back(it);
          recomputed.push_back(shifted_cost(*it.best_x));
          if (it.iteration == 30) {
            centre = 3.0;
            if (announce) return QpsoCallbackResult::kObjectiveChanged;
          }
          return QpsoCallbackResult::kContinue;
        });
    SCOPED_TRACE(announce ? "announced" : "not announced");
    ASSERT_EQ(seen.size(), 201u);
    if (announce) {
      // Re-evaluation costs one evaluation per particle, and afterwards the reported best is
      // the true best of the new objective.
      EXPECT_EQ(seen[31].num_evaluations, seen[30].num_evaluations + 2 * 10);
      for (size_t t = 31; t < seen.size(); ++t) EXPECT_EQ(seen[t].best_cost, recomputed[t]);
      EXPECT_LT(summary.final_best_cost, 1e-6);
      EXPECT_NEAR(summary.best_x[0], 3.0, 1e-3);
      EXPECT_NEAR(summary.best_x[1], 3.0, 1e-3);
    } else {
      // Without the announcement the stale costs (near 0, from the old objective) keep gbest
      // at the old centre, so the reported cost is wrong: this is what the flag is for.
      EXPECT_EQ(seen[31].num_evaluations, seen[30].num_evaluations + 10);
      EXPECT_LT(seen[31].best_cost, 0.1 * recomputed[31]);
    }
  }
}

TEST(Qpso, IterationsAllocateNothing) {
  // The number of heap allocations of a call must not grow with the number of iterations:
  // everything is allocated once, before the first evaluation.
  ThreadPool pool(2);
  const QpsoProblem problem = SphereProblem(9);
  const QpsoCallback callback = [](const QpsoIteration& it) {
    return it.best_cost < 0.0 ? QpsoCallbackResult::kStop : QpsoCallbackResult::kContinue;
  };
  for (Executor* executor : {static_cast<Executor*>(nullptr), static_cast<Executor*>(&pool)}) {
    std::vector<int64_t> counts;
    for (int num_iterations : {10, 1000}) {
      QpsoOptions options;
      options.max_iterations = num_iterations;
      options.stall_iterations = num_iterations;  // with the stall test's ring buffer
      const int64_t before = g_num_allocations.load();
      const QpsoSummary summary = MinimizeQpso(problem, options, executor, callback);
      counts.push_back(g_num_allocations.load() - before);
      ASSERT_EQ(summary.num_iterations, num_iterations);
    }
    EXPECT_EQ(counts[0], counts[1]) << (executor ? "thread pool" : "inline");
  }
}

// ---------------------------------------------------------------------------------------------
// The box, infeasible points, initial positions.
// ---------------------------------------------------------------------------------------------
TEST(Qpso, EveryEvaluatedPointIsInsideTheBox) {
  // The minimum (10, ..., 10) is outside the box, so the swarm presses against the upper face;
  // dimension 2 is fixed (lower == upper).
  const std::vector<double> lower = {-1.0, -2.0, 0.5, -3.0, -1.0};
  const std::vector<double> upper = {2.0, 1.0, 0.5, 4.0, 2.0};
  for (const auto bounds :
       {QpsoOptions::BoundsHandling::kClamp, QpsoOptions::BoundsHandling::kReflect,
        QpsoOptions::BoundsHandling::kResample}) {
    SCOPED_TRACE(static_cast<int>(bounds));
    int64_t num_outside = 0, num_calls = 0;
    QpsoProblem problem;
    problem.num_dimensions = 5;
    problem.lower = lower;
    problem.upper = upper;
    problem.cost = [&](const double* x) {
      ++num_calls;
      double sum = 0.0;
      for (int j = 0; j < 5; ++j) {
        if (!(x[j] >= lower[j] && x[j] <= upper[j])) ++num_outside;
        sum += (x[j] - 10.0) * (x[j] - 10.0);
      }
      return sum;
    };
    QpsoOptions options;
    options.num_particles = 20;
    options.max_iterations = 300;
    options.bounds_handling = bounds;
    const QpsoSummary summary = MinimizeQpso(problem, options);  // inline: counters unshared
    EXPECT_EQ(num_calls, summary.num_evaluations);
    EXPECT_EQ(num_outside, 0);
    // Clamping lands exactly on the face; reflecting approaches it from inside; resampling
    // wastes the moves that leave the box and gets least close.
    const double tolerance = bounds == QpsoOptions::BoundsHandling::kClamp     ? 0.0
                             : bounds == QpsoOptions::BoundsHandling::kReflect ? 1e-3
                                                                               : 0.05;
    for (int j = 0; j < 5; ++j) {
      EXPECT_NEAR(summary.best_x[j], upper[j], tolerance) << j;
      EXPECT_LE(summary.best_x[j], upper[j]);
    }
    EXPECT_EQ(summary.best_x[2], 0.5);
  }
}

TEST(Qpso, InfeasiblePointsAreAvoided) {
  // +inf for x0 < 1 and NaN for x1 < 1: the constrained minimum is (1, 1, 0).
  QpsoProblem problem = BoxProblem(3, -5, 5, [](const double* x) {
    if (x[0] < 1.0) return kInf;
    if (x[1] < 1.0) return std::numeric_limits<double>::quiet_NaN();
    return SphereFunction(x, 3);
  });
  QpsoOptions options;
  options.num_particles = 20;
  options.max_iterations = 300;
  const QpsoSummary summary = MinimizeQpso(problem, options);
  EXPECT_EQ(summary.termination, QpsoTermination::kMaxIterations);
  EXPECT_TRUE(summary.usable);
  EXPECT_NEAR(summary.final_best_cost, 2.0, 1e-4);
  EXPECT_GE(summary.best_x[0], 1.0);
  EXPECT_GE(summary.best_x[1], 1.0);
}

TEST(Qpso, NoFeasiblePointIsReported) {
  QpsoProblem problem = BoxProblem(2, -1, 1, [](const double*) { return kInf; });
  QpsoOptions options;
  options.num_particles = 5;
  options.max_iterations = 10;
  const QpsoSummary summary = MinimizeQpso(problem, options);
  EXPECT_EQ(summary.termination, QpsoTermination::kNoFeasiblePoint);
  EXPECT_FALSE(summary.usable);
  EXPECT_EQ(summary.num_evaluations, 55);
  EXPECT_EQ(summary.final_best_cost, kInf);
}

TEST(Qpso, InitialPositionsAreEvaluatedFirst) {
  QpsoProblem problem = SphereProblem(3);
  problem.initial_positions = {{0.0, 0.0, 0.0}, {100.0, -100.0, 3.0}};
  std::vector<std::vector<double>> first_points;
  problem.cost = [&](const double* x) {
    if (first_points.size() < 2) first_points.emplace_back(x, x + 3);
    return SphereFunction(x, 3);
  };
  QpsoOptions options;
  options.num_particles = 10;
  options.max_iterations = 5;
  const QpsoSummary summary = MinimizeQpso(problem, options);
  ASSERT_EQ(first_points.size(), 2u);
  EXPECT_EQ(first_points[0], problem.initial_positions[0]);
  EXPECT_EQ(first_points[1], problem.initial_positions[1]);
  EXPECT_EQ(summary.initial_best_cost, 0.0);
  EXPECT_EQ(summary.final_best_cost, 0.0);
  EXPECT_EQ(summary.best_x, problem.initial_positions[0]);
}

// ---------------------------------------------------------------------------------------------
// Invalid input.
// ---------------------------------------------------------------------------------------------
TEST(QpsoOptions, DefaultsAreValid) { EXPECT_TRUE(QpsoOptions{}.Validate().empty()); }

TEST(QpsoOptions, ValidateNamesFieldValueAndRule) {
  QpsoOptions options;
  options.num_particles = 0;
  options.max_iterations = -3;
  options.alpha_start = 1.781;
  options.alpha_end = std::numeric_limits<double>::quiet_NaN();
  options.function_tolerance = -0.5;
  options.stall_iterations = -1;
  EXPECT_THAT(options.Validate(),
              ::testing::ElementsAre(
                  "qpso.num_particles = 0: must be > 0", "qpso.max_iterations = -3: must be > 0",
                  "qpso.alpha_start = 1.781: must be in (0, 1.781); QPSO diverges for alpha >= "
                  "1.781",
                  "qpso.alpha_end = nan: must be in (0, 1.781); QPSO diverges for alpha >= 1.781",
                  "qpso.function_tolerance = -0.5: must be finite and >= 0",
                  "qpso.stall_iterations = -1: must be >= 0 (0 = off)"));

  QpsoOptions stall;
  stall.function_tolerance = 1e-6;
  EXPECT_THAT(stall.Validate(),
              ::testing::ElementsAre("qpso.function_tolerance = 1e-06 with "
                                     "qpso.stall_iterations = 0: the tolerance needs "
                                     "stall_iterations > 0"));
  stall.stall_iterations = 700;
  EXPECT_THAT(stall.Validate(), ::testing::ElementsAre("qpso.stall_iterations = 700: must be <= "
                                                       "qpso.max_iterations = 600"));
  QpsoOptions alpha;
  alpha.alpha_start = 1.7809;
  alpha.alpha_end = 0.0;
  EXPECT_THAT(alpha.Validate(),
              ::testing::ElementsAre("qpso.alpha_end = 0: must be in (0, 1.781); QPSO diverges "
                                     "for alpha >= 1.781"));
}

TEST(Qpso, InvalidOptionsAreReportedWithoutEvaluating) {
  int calls = 0;
  QpsoProblem problem = BoxProblem(2, -1, 1, [&](const double*) { return ++calls, 0.0; });
  QpsoOptions options;
  options.num_particles = -1;
  const QpsoSummary summary = MinimizeQpso(problem, options);
  EXPECT_EQ(summary.termination, QpsoTermination::kInvalidInput);
  EXPECT_FALSE(summary.usable);
  EXPECT_EQ(summary.error, "qpso.num_particles = -1: must be > 0");
  EXPECT_EQ(calls, 0);
  EXPECT_EQ(summary.num_evaluations, 0);
  EXPECT_TRUE(summary.best_x.empty());
  EXPECT_EQ(summary.BriefReport(), "QPSO: invalid_input: qpso.num_particles = -1: must be > 0");
  options.max_iterations = 0;
  options.alpha_end = 2.0;
  EXPECT_EQ(MinimizeQpso(problem, options).BriefReport(),
            "QPSO: invalid_input: qpso.num_particles = -1: must be > 0 (and 2 more)");
}

struct InvalidProblemCase {
  const char* name;
  std::function<void(QpsoProblem&)> spoil;
  std::string error;  // the whole error text
};

TEST(Qpso, InvalidProblemsGiveExactErrors) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const std::vector<InvalidProblemCase> cases = {
      {"no dimensions",
       [](QpsoProblem& p) {
         p.num_dimensions = 0;
         p.lower.clear();
         p.upper.clear();
       },
       "qpso.problem.num_dimensions = 0: must be > 0"},
      {"lower > upper", [](QpsoProblem& p) { p.lower[1] = 2.0; },
       "qpso.problem.lower[1] = 2 > upper[1] = 1: the box is empty, lower must be <= upper"},
      {"NaN bound", [nan](QpsoProblem& p) { p.upper[0] = nan; },
       "qpso.problem.upper[0] = nan: must be finite"},
      {"infinite bound", [](QpsoProblem& p) { p.lower[2] = -kInf; },
       "qpso.problem.lower[2] = -inf: must be finite"},
      {"short bounds", [](QpsoProblem& p) { p.upper.pop_back(); },
       "qpso.problem.upper has 2 entries: must have num_dimensions = 3"},
      {"no cost", [](QpsoProblem& p) { p.cost = nullptr; },
       "qpso.problem.cost is empty: must be set"},
      {"initial position too short",
       [](QpsoProblem& p) {
         p.initial_positions = {{0.0, 0.0}};
       },
       "qpso.problem.initial_positions[0] has 2 entries: must have num_dimensions = 3"},
      {"initial position outside",
       [](QpsoProblem& p) {
         p.initial_positions = {{0.0, 0.0, 0.0}, {0.0, 1.5, 0.0}};
       },
       "qpso.problem.initial_positions[1][1] = 1.5: must be inside [lower, upper] = [-1, 1]"},
      {"initial position NaN",
       [nan](QpsoProblem& p) {
         p.initial_positions = {{0.0, 0.0, nan}};
       },
       "qpso.problem.initial_positions[0][2] = nan: must be finite"},
      {"more initial positions than particles",
       [](QpsoProblem& p) {
         p.initial_positions.assign(11, {0.0, 0.0, 0.0});
       },
       "qpso.problem.initial_positions has 11 entries: must be <= qpso.num_particles = 10"},
      {"two faults",
       [nan](QpsoProblem& p) {
         p.lower[0] = nan;
         p.cost = nullptr;
       },
       "qpso.problem.lower[0] = nan: must be finite\nqpso.problem.cost is empty: must be set"},
  };
  QpsoOptions options;
  options.num_particles = 10;
  for (const InvalidProblemCase& c : cases) {
    SCOPED_TRACE(c.name);
    QpsoProblem problem = BoxProblem(3, -1, 1, [](const double* x) { return x[0]; });
    c.spoil(problem);
    const QpsoSummary summary = MinimizeQpso(problem, options);
    EXPECT_EQ(summary.termination, QpsoTermination::kInvalidInput);
    EXPECT_FALSE(summary.usable);
    EXPECT_EQ(summary.num_evaluations, 0);
    EXPECT_EQ(summary.error, c.error);
  }
}

TEST(QpsoSummary, JsonAndBriefReportNameTheTermination) {
  QpsoOptions options;
  options.num_particles = 5;
  options.max_iterations = 3;
  ThreadPool pool(2);
  const QpsoSummary summary = MinimizeQpso(SphereProblem(2), options, &pool);
  const nlohmann::json j = summary;
  EXPECT_EQ(j.at("termination"), "max_iterations");
  EXPECT_EQ(j.at("num_evaluations"), 20);
  EXPECT_EQ(j.at("num_threads_used"), 2);
  EXPECT_EQ(j.at("best_x").size(), 2u);
  EXPECT_THAT(summary.BriefReport(),
              HasSubstr("QPSO: max_iterations after 3 iterations, 20 evaluations"));
  EXPECT_THAT(summary.BriefReport(), HasSubstr("on 2 threads"));
  const nlohmann::json o = options;
  EXPECT_EQ(o.at("bounds_handling"), "reflect");
}

}  // namespace
}  // namespace calibd
