// QPSO's own cost per iteration and its parallel speed-up.
//
//   BM_QpsoOverhead/<executor>: 50 particles x 9 dimensions (the calibration problem's shape),
//     600 iterations, on about the cheapest cost there is (a shifted Sphere), so the time is the
//     optimizer's: random draws, eqs. 14-16, bounds, bookkeeping and the executor's dispatch.
//     `time_per_iteration` (s) is the figure to read. BM_SphereCostOnly makes the same number of
//     cost calls without the optimizer, to subtract.
//   BM_QpsoExpensiveCost/<threads>: the same run with a cost of about 20 us per call (about the
//     reprojection objective of 15 views x 88 corners), on a ThreadPool of 1 and 2 threads; the
//     reported (real) time is one 50 x 600 run.
//
// Only the const overload of benchmark::DoNotOptimize is used: with Google Benchmark 1.7 and
// GCC 12 the non-const one ("+m,r") corrupted a double held in a register (final costs of 0 and
// 1e184 showed up here).
#include <benchmark/benchmark.h>

#include <cmath>
#include <memory>
#include <string>

#include "core/internal/test_functions.h"
#include "core/qpso.h"
#include "runtime/thread_pool.h"

namespace calibd {
namespace {

constexpr int kNumParticles = 50;
constexpr int kNumDimensions = 9;
constexpr int kNumIterations = 600;

QpsoProblem MakeProblem(std::function<double(const double*)> cost) {
  QpsoProblem problem;
  problem.num_dimensions = kNumDimensions;
  problem.lower.assign(kNumDimensions, -5.0);
  problem.upper.assign(kNumDimensions, 5.0);
  problem.cost = std::move(cost);
  return problem;
}

QpsoOptions MakeOptions() {
  QpsoOptions options;
  options.num_particles = kNumParticles;
  options.max_iterations = kNumIterations;
  return options;
}

benchmark::Counter TimePerIteration(const benchmark::State& state) {
  return benchmark::Counter(static_cast<double>(kNumIterations) * state.iterations(),
                            benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}

// Minimum at (1.2345, ...): with the minimum at 0 the swarm converges to subnormal numbers,
// whose arithmetic is many times slower and would distort the figure.
double ShiftedSphere(const double* x) {
  double sum = 0.0;
  for (int j = 0; j < kNumDimensions; ++j) sum += (x[j] - 1.2345) * (x[j] - 1.2345);
  return sum;
}

// Arg 0: inline (nullptr), 1: ThreadPool(1), 2: ThreadPool(2).
void BM_QpsoOverhead(benchmark::State& state) {
  const int mode = static_cast<int>(state.range(0));
  std::unique_ptr<ThreadPool> pool;
  if (mode > 0) pool = std::make_unique<ThreadPool>(mode);
  const QpsoProblem problem = MakeProblem(ShiftedSphere);
  const QpsoOptions options = MakeOptions();
  double best = 0.0;
  for (auto _ : state) {
    const QpsoSummary summary = MinimizeQpso(problem, options, pool.get());
    benchmark::DoNotOptimize(summary.final_best_cost);
    best = summary.final_best_cost;
  }
  state.counters["time_per_iteration"] = TimePerIteration(state);
  state.counters["final_cost"] = best;
  state.SetLabel(mode == 0 ? "inline" : mode == 1 ? "ThreadPool(1)" : "ThreadPool(2)");
}
BENCHMARK(BM_QpsoOverhead)->Arg(0)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_SphereCostOnly(benchmark::State& state) {
  std::vector<double> x(static_cast<size_t>(kNumParticles) * kNumDimensions);
  for (size_t k = 0; k < x.size(); ++k) x[k] = std::sin(static_cast<double>(k));
  for (auto _ : state) {
    double sum = 0.0;
    for (int t = 0; t <= kNumIterations; ++t) {
      for (int i = 0; i < kNumParticles; ++i) {
        benchmark::DoNotOptimize(x.data());
        sum += ShiftedSphere(x.data() + i * kNumDimensions);
      }
    }
    const double total = sum;
    benchmark::DoNotOptimize(total);
  }
  state.counters["time_per_iteration"] = TimePerIteration(state);
}
BENCHMARK(BM_SphereCostOnly)->Unit(benchmark::kMillisecond);

// About 20 us per call: Rastrigin, repeated.
double ExpensiveCost(const double* x) {
  double sum = 0.0;
  for (int repeat = 0; repeat < 200; ++repeat) {
    benchmark::DoNotOptimize(x[0]);
    sum += internal::RastriginFunction(x, kNumDimensions);
  }
  return sum / 200.0;
}

void BM_ExpensiveCostOneCall(benchmark::State& state) {
  const double x[kNumDimensions] = {0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7, -0.8, 0.9};
  for (auto _ : state) {
    const double c = ExpensiveCost(x);
    benchmark::DoNotOptimize(c);
  }
}
BENCHMARK(BM_ExpensiveCostOneCall)->Unit(benchmark::kMicrosecond);

void BM_QpsoExpensiveCost(benchmark::State& state) {
  const int num_threads = static_cast<int>(state.range(0));
  ThreadPool pool(num_threads);
  const QpsoProblem problem = MakeProblem(ExpensiveCost);
  const QpsoOptions options = MakeOptions();
  double best = 0.0;
  for (auto _ : state) {
    const QpsoSummary summary = MinimizeQpso(problem, options, &pool);
    benchmark::DoNotOptimize(summary.final_best_cost);
    best = summary.final_best_cost;
  }
  state.counters["final_cost"] = best;  // the same for every thread count
  state.SetLabel(num_threads == 1 ? "ThreadPool(1), 50 x 600" : "ThreadPool(2), 50 x 600");
}
BENCHMARK(BM_QpsoExpensiveCost)
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(2.0);

}  // namespace
}  // namespace calibd

BENCHMARK_MAIN();
