// Chessboard detection per 1624 x 1234 frame (rendered Manta G-201 views, noise sigma 2, blur
// 0.8 px): calibd's DetectBoard against the plain OpenCV ways, with and without a board in
// the frame, and corner refinement per board (88 corners): cv::cornerSubPix 11 x 11 against
// the X-junction fit. Goals (issue 2): DetectBoard under 15 ms median without a board and
// under 30 ms with one.
// ChArUco (issue 16) side by side with the chessboard, per frame on one core
// (cv::setNumThreads(1)), p50 and p99 over every frame of a set: BM_PerFrame/chessboard (the
// 6 chessboard views and the empty frame) and BM_PerFrame/charuco (12 views of the 12x9 board,
// 8 of them partly outside the image, and the empty frame). Goal: ChArUco p99 under 33 ms.
//
//   build-*/bench/detection_bench --benchmark_repetitions=5 --benchmark_report_aggregates_only
//   taskset -c 1 build-*/bench/detection_bench --benchmark_filter=PerFrame
#include <algorithm>
#include <cmath>
#include <ctime>
#include <numbers>
#include <vector>

#include <benchmark/benchmark.h>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include <Eigen/Geometry>

#include "core/board_detector.h"
#include "core/charuco_detector.h"
#include "core/corner_refiner.h"
#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

constexpr int kNumViews = 6;

struct Frames {
  BoardSpec board;
  std::vector<cv::Mat> with_board;
  std::vector<std::vector<Eigen::Vector2d>> truth;
  cv::Mat without_board;
  Frames() {
    const CameraIntrinsics camera = MantaG201Camera();
    const ImageSize size = MantaG201ImageSize();
    ViewGeneratorOptions views;
    views.num_views = kNumViews;
    views.seed = 15;
    std::string error;
    const std::vector<Pose> poses = GenerateViews(camera, size, board, views, 1.0, &error);
    for (int k = 0; k < static_cast<int>(poses.size()); ++k) {
      RenderOptions render;
      render.seed = ViewRenderSeed(views.seed, k);
      with_board.push_back(RenderBoardView(camera, size, board, poses[k], render));
      truth.push_back(TrueCorners(camera, board, poses[k]));
    }
    // The same camera looking at the textured background only (board behind the camera).
    Pose behind;
    behind.tvec_mm = Eigen::Vector3d(0, 0, -1000);
    without_board = RenderBoardView(camera, size, board, behind, RenderOptions());
  }
};

const Frames& GetFrames() {
  static const Frames frames;
  return frames;
}

constexpr int kOpenCvFlags =
    cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_NORMALIZE_IMAGE | cv::CALIB_CB_FAST_CHECK;

void OpenCvFullResolution(const cv::Mat& image, const BoardSpec& board) {
  std::vector<cv::Point2f> corners;
  if (cv::findChessboardCorners(image, cv::Size(board.cols, board.rows), corners, kOpenCvFlags)) {
    cv::cornerSubPix(image, corners, cv::Size(5, 5), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 30, 0.001));
  }
  benchmark::DoNotOptimize(corners.data());
}

void BM_DetectBoard_NoBoard(benchmark::State& state) {
  const Frames& f = GetFrames();
  for (auto _ : state) {
    const BoardDetection d = DetectBoard(f.without_board, f.board);
    if (d.found) state.SkipWithError("found a board in an empty frame");
    benchmark::DoNotOptimize(d.found);
  }
}
BENCHMARK(BM_DetectBoard_NoBoard)->Unit(benchmark::kMillisecond);

void BM_DetectBoard_WithBoard(benchmark::State& state) {
  const Frames& f = GetFrames();
  size_t k = 0;
  double se = 0.0;
  int n = 0;
  for (auto _ : state) {
    const BoardDetection d = DetectBoard(f.with_board[k % kNumViews], f.board);
    if (!d.found) {
      state.SkipWithError("board not found");
      break;
    }
    for (size_t i = 0; i < d.corners_px.size(); ++i) {
      se += (d.corners_px[i] - f.truth[k % kNumViews][i]).squaredNorm();
      ++n;
    }
    ++k;
  }
  if (n > 0) state.counters["rms_px"] = std::sqrt(se / n);
}
BENCHMARK(BM_DetectBoard_WithBoard)->Unit(benchmark::kMillisecond);

void BM_OpenCvFastCheckFullRes_NoBoard(benchmark::State& state) {
  const Frames& f = GetFrames();
  for (auto _ : state) OpenCvFullResolution(f.without_board, f.board);
}
BENCHMARK(BM_OpenCvFastCheckFullRes_NoBoard)->Unit(benchmark::kMillisecond);

void BM_OpenCvFastCheckFullRes_WithBoard(benchmark::State& state) {
  const Frames& f = GetFrames();
  size_t k = 0;
  for (auto _ : state) OpenCvFullResolution(f.with_board[k++ % kNumViews], f.board);
}
BENCHMARK(BM_OpenCvFastCheckFullRes_WithBoard)->Unit(benchmark::kMillisecond);

// findChessboardCorners without CALIB_CB_FAST_CHECK on the empty frame: the slow case the
// issue measured at ~2.7 s. Two iterations are enough to see it.
void BM_OpenCvPlainFullRes_NoBoard(benchmark::State& state) {
  const Frames& f = GetFrames();
  for (auto _ : state) {
    std::vector<cv::Point2f> corners;
    benchmark::DoNotOptimize(
        cv::findChessboardCorners(f.without_board, cv::Size(f.board.cols, f.board.rows), corners,
                                  cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_NORMALIZE_IMAGE));
  }
}
BENCHMARK(BM_OpenCvPlainFullRes_NoBoard)->Unit(benchmark::kMillisecond)->Iterations(2);

// Refinement of one board's 88 corners from the same start (truth + up to 0.5 px).
std::vector<std::vector<cv::Point2f>> Starts() {
  const Frames& f = GetFrames();
  std::vector<std::vector<cv::Point2f>> starts;
  for (const auto& truth : f.truth) {
    std::vector<cv::Point2f> s;
    for (size_t i = 0; i < truth.size(); ++i) {
      s.emplace_back(static_cast<float>(truth[i].x() + 0.4 * std::sin(i * 1.7)),
                     static_cast<float>(truth[i].y() + 0.4 * std::cos(i * 2.3)));
    }
    starts.push_back(s);
  }
  return starts;
}

void BM_CornerSubPix11x11_PerBoard(benchmark::State& state) {
  const Frames& f = GetFrames();
  const auto starts = Starts();
  size_t k = 0;
  double se = 0.0;
  int n = 0;
  for (auto _ : state) {
    std::vector<cv::Point2f> corners = starts[k % kNumViews];
    cv::cornerSubPix(f.with_board[k % kNumViews], corners, cv::Size(5, 5), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 30, 0.001));
    for (size_t i = 0; i < corners.size(); ++i) {
      se += (Eigen::Vector2d(corners[i].x, corners[i].y) - f.truth[k % kNumViews][i]).squaredNorm();
      ++n;
    }
    ++k;
  }
  state.counters["rms_px"] = std::sqrt(se / n);
}
BENCHMARK(BM_CornerSubPix11x11_PerBoard)->Unit(benchmark::kMillisecond);

// The X-junction fit alone, started from cornerSubPix's result (as DetectBoard does); the
// cornerSubPix time is not included.
void BM_XJunctionFit_PerBoard(benchmark::State& state) {
  const Frames& f = GetFrames();
  const auto starts = Starts();
  std::vector<std::vector<Eigen::Vector2d>> subpix;
  for (int k = 0; k < kNumViews; ++k) {
    std::vector<cv::Point2f> corners = starts[k];
    cv::cornerSubPix(f.with_board[k], corners, cv::Size(5, 5), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 30, 0.001));
    std::vector<Eigen::Vector2d> s;
    for (const cv::Point2f& p : corners) s.emplace_back(p.x, p.y);
    subpix.push_back(s);
  }
  size_t k = 0;
  double se = 0.0;
  int n = 0;
  for (auto _ : state) {
    const auto fits = RefineBoardCorners(f.with_board[k % kNumViews], subpix[k % kNumViews],
                                         f.board.cols, f.board.rows, CornerRefinerOptions());
    for (size_t i = 0; i < fits.size(); ++i) {
      se += (fits[i].corner_px - f.truth[k % kNumViews][i]).squaredNorm();
      ++n;
    }
    ++k;
  }
  state.counters["rms_px"] = std::sqrt(se / n);
}
BENCHMARK(BM_XJunctionFit_PerBoard)->Unit(benchmark::kMillisecond);

// The renderer itself, one 1624 x 1234 frame (still, and with motion blur over 8 time samples).
void BM_RenderMantaFrame(benchmark::State& state) {
  const BoardSpec board;
  Pose pose;
  pose.rvec = Eigen::Vector3d(0.3, 0.2, 0.05);
  pose.tvec_mm = Eigen::Vector3d(-150, -105, 800);
  Pose end = pose;
  end.tvec_mm.x() += 3.0;
  const bool motion = state.range(0) != 0;
  for (auto _ : state) {
    const cv::Mat image = motion ? RenderBoardView(MantaG201Camera(), MantaG201ImageSize(), board,
                                                   pose, RenderOptions(), end)
                                 : RenderBoardView(MantaG201Camera(), MantaG201ImageSize(), board,
                                                   pose, RenderOptions());
    benchmark::DoNotOptimize(image.data);
  }
}
BENCHMARK(BM_RenderMantaFrame)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

// ChArUco frames: 12 views of the default 12x9 board (30 mm squares, 22 mm markers,
// DICT_5X5_1000) at 450..900 mm, aimed at the image centre, edges, corners and beyond.
struct CharucoFrames {
  CharucoBoardSpec board;
  std::vector<cv::Mat> frames;  // the views, then the empty frame
  CharucoFrames() {
    const CameraIntrinsics camera = MantaG201Camera();
    const ImageSize size = MantaG201ImageSize();
    static constexpr double kAims[12][2] = {{0.0, 0.0}, {-1.0, 0.0},  {1.0, 0.0},  {0.0, -1.0},
                                            {0.0, 1.0}, {-1.0, -1.0}, {1.0, 1.0},  {-1.3, 0.2},
                                            {0.6, 0.5}, {-0.7, 0.6},  {0.9, -0.8}, {-0.5, -0.4}};
    const Eigen::Vector3d centre((board.squares_x - 2) * board.square_mm / 2.0,
                                 (board.squares_y - 2) * board.square_mm / 2.0, 0.0);
    for (int k = 0; k < 12; ++k) {
      const double deg = std::numbers::pi / 180.0;
      const double dir = 37.0 * k * deg;
      const Eigen::Matrix3d r =
          (Eigen::AngleAxisd((10.0 + 30.0 * std::fmod(k * 0.382, 1.0)) * deg,
                             Eigen::Vector3d(std::cos(dir), std::sin(dir), 0.0)) *
           Eigen::AngleAxisd((-20.0 + 40.0 * std::fmod(k * 0.27, 1.0)) * deg,
                             Eigen::Vector3d::UnitZ()))
              .toRotationMatrix();
      const Eigen::Vector2d target(size.width / 2.0 * (1.0 + kAims[k][0]),
                                   size.height / 2.0 * (1.0 + kAims[k][1]));
      const Pose pose = PoseAimedAt(camera, centre, target,
                                    450.0 + 450.0 * std::fmod(0.5 + k * 0.618034, 1.0), r);
      RenderOptions render;
      render.seed = ViewRenderSeed(16, k);
      frames.push_back(RenderCharucoView(camera, size, board, pose, render));
    }
    Pose behind;
    behind.tvec_mm = Eigen::Vector3d(0, 0, -1000);
    frames.push_back(RenderCharucoView(camera, size, board, behind, RenderOptions()));
  }
};

const CharucoFrames& GetCharucoFrames() {
  static const CharucoFrames frames;
  return frames;
}

// Every frame of the set in turn, each timed alone (CPU time of the thread, which does all the
// work with cv::setNumThreads(1)); p50 and p99 (nearest rank) of the per-frame times as
// counters, ms. Arg 0 = the chessboard's frames, 1 = ChArUco's.
void BM_PerFrame(benchmark::State& state) {
  const bool charuco = state.range(0) != 0;
  state.SetLabel(charuco ? "charuco" : "chessboard");
  // Frames are rendered with every core, measured with one.
  const Frames& chess = GetFrames();
  const CharucoFrames& coded = GetCharucoFrames();
  cv::setNumThreads(1);
  // Per-frame CPU time of this thread (the machine is shared: wall time would count waits).
  auto cpu_ms = [] {
    timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
  };
  std::vector<double> ms;
  double markers_ms = 0.0, corners_ms = 0.0;
  size_t k = 0;
  int num_found = 0, num_corners = 0;
  for (auto _ : state) {
    const double t0 = cpu_ms();
    if (charuco) {
      const CharucoDetection d = DetectCharuco(coded.frames[k % coded.frames.size()], coded.board);
      num_found += d.found;
      num_corners += static_cast<int>(d.corners.size());
      markers_ms += d.markers_ms;
      corners_ms += d.corners_ms;
    } else {
      const size_t n = chess.with_board.size() + 1;
      const cv::Mat& frame =
          k % n < chess.with_board.size() ? chess.with_board[k % n] : chess.without_board;
      const BoardDetection d = DetectBoard(frame, chess.board);
      num_found += d.found;
      num_corners += static_cast<int>(d.corners_px.size());
    }
    ms.push_back(cpu_ms() - t0);
    ++k;
  }
  cv::setNumThreads(-1);
  std::sort(ms.begin(), ms.end());
  auto rank = [&](double q) {
    return ms[std::min(ms.size() - 1, static_cast<size_t>(std::ceil(q * ms.size())) - 1)];
  };
  state.counters["p50_ms"] = rank(0.50);
  state.counters["p99_ms"] = rank(0.99);
  state.counters["max_ms"] = ms.back();
  state.counters["found_fraction"] = static_cast<double>(num_found) / ms.size();
  state.counters["corners_per_frame"] = static_cast<double>(num_corners) / ms.size();
  if (charuco) {
    state.counters["markers_ms"] = markers_ms / ms.size();
    state.counters["corners_ms"] = corners_ms / ms.size();
  }
}
BENCHMARK(BM_PerFrame)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->Iterations(260);

}  // namespace
}  // namespace calibd

BENCHMARK_MAIN();
