// Calibration speed, side by side in one run (these machines are noisy: compare within a run).
//
//  - Objective evaluations per second on 15 views x 88 corners:
//      BM_EvaluateProjectPoints  the seed paper's way: cv::projectPoints per view, then SSE
//      BM_EvaluateFixedPoses     ReprojectionEvaluator, kFixedPoses (kPaper's objective)
//      BM_EvaluatePosesEliminated ReprojectionEvaluator, kPosesEliminated (kQpso's objective)
//  - Whole methods, 50 particles x 600 iterations, on 1 and 2 threads:
//      BM_Calibrate/<method>/<threads>; the QPSO phase's own wall time is reported as the
//      counter qpso_s, the LM phase's as lm_s.
#include <benchmark/benchmark.h>

#include <opencv2/calib3d.hpp>

#include "core/calibration.h"
#include "core/reprojection_evaluator.h"
#include "core/zhang.h"
#include "runtime/thread_pool.h"
#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

const CalibrationData& Data() {
  static const CalibrationData data = [] {
    const BoardSpec board;
    const auto poses =
        testing::SyntheticPoses(testing::SeedCamera(), testing::MantaSize(), board, 15, 11);
    return testing::SyntheticData(testing::SeedCamera(), testing::MantaSize(), board, poses, 0.1,
                                  2);
  }();
  return data;
}

const ZhangResult& Start() {
  static const ZhangResult z = ZhangInitialEstimate(Data(), {});
  return z;
}

// A candidate that differs from the start, so nothing is trivially cached.
std::array<double, CameraIntrinsics::kNumParams> Candidate() {
  auto p = Start().intrinsics.ToArray();
  p[CameraIntrinsics::kFx] += 1.5;
  p[CameraIntrinsics::kK1] = -0.09;
  p[CameraIntrinsics::kK2] = 0.15;
  return p;
}

void BM_EvaluateProjectPoints(benchmark::State& state) {
  const auto& data = Data();
  std::vector<std::vector<cv::Point3f>> object(data.views.size());
  std::vector<std::vector<cv::Point2f>> image(data.views.size());
  for (size_t v = 0; v < data.views.size(); ++v) {
    for (int k = 0; k < data.views[v].NumPoints(); ++k) {
      const auto& p = data.views[v].p_in_board[k];
      object[v].emplace_back(p.x(), p.y(), p.z());
      image[v].emplace_back(data.views[v].corners_px[k].x(), data.views[v].corners_px[k].y());
    }
  }
  const auto params = Candidate();
  std::vector<cv::Point2f> projected;
  for (auto _ : state) {
    const CameraIntrinsics c = CameraIntrinsics::FromArray(LensModel::kOpenCv5, params.data());
    const cv::Mat k(c.CameraMatrix());
    const auto d = c.Distortion();
    const cv::Mat dist(std::vector<double>(d.begin(), d.end()));
    double sse = 0.0;
    for (size_t v = 0; v < data.views.size(); ++v) {
      const Pose& pose = Start().poses[v];
      const cv::Vec3d rvec(pose.rvec.x(), pose.rvec.y(), pose.rvec.z());
      const cv::Vec3d tvec(pose.tvec_mm.x(), pose.tvec_mm.y(), pose.tvec_mm.z());
      cv::projectPoints(object[v], rvec, tvec, k, dist, projected);
      for (size_t i = 0; i < projected.size(); ++i) {
        const double du = projected[i].x - image[v][i].x, dv = projected[i].y - image[v][i].y;
        sse += du * du + dv * dv;
      }
    }
    const double result = sse;
    benchmark::DoNotOptimize(result);
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_EvaluateProjectPoints);

void BM_Evaluate(benchmark::State& state, ReprojectionEvaluator::Mode mode) {
  ReprojectionEvaluator evaluator;
  evaluator.Linearize(Data(), Start().intrinsics, Start().poses, mode);
  const auto params = Candidate();
  for (auto _ : state) benchmark::DoNotOptimize(evaluator.Sse(params.data()));
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK_CAPTURE(BM_Evaluate, FixedPoses, ReprojectionEvaluator::Mode::kFixedPoses);
BENCHMARK_CAPTURE(BM_Evaluate, PosesEliminated, ReprojectionEvaluator::Mode::kPosesEliminated);

void BM_Calibrate(benchmark::State& state) {
  const auto method = static_cast<CalibrationMethod>(state.range(0));
  ThreadPool pool(static_cast<int>(state.range(1)));
  CalibrationOptions o;
  o.method = method;
  CalibrationResult r;
  for (auto _ : state) r = Calibrate(Data(), o, &pool);
  state.counters["qpso_s"] = r.qpso_wall_s;
  state.counters["lm_s"] = r.lm_wall_s;
  state.counters["rms_px"] = r.rms_px;
  state.counters["evaluations"] = static_cast<double>(r.num_evaluations);
  state.SetLabel(CalibrationMethodName(method));
}
BENCHMARK(BM_Calibrate)
    ->ArgsProduct(
        {{static_cast<int>(CalibrationMethod::kPaper), static_cast<int>(CalibrationMethod::kQpso),
          static_cast<int>(CalibrationMethod::kHybrid), static_cast<int>(CalibrationMethod::kLm)},
         {1, 2}})
    ->ArgNames({"method", "threads"})
    ->Unit(benchmark::kMillisecond)
    ->MinTime(2.0);

}  // namespace
}  // namespace calibd

BENCHMARK_MAIN();
