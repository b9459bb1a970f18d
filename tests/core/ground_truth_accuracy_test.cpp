// Accuracy against ground truth: images rendered with a known camera (the seed paper's Manta
// G-201), through the whole pipeline (detection, refinement, calibration), compared with
// OpenCV's own pipeline on the same images.
#include <gtest/gtest.h>

#include <cstdio>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "core/board_detector.h"
#include "core/calibration.h"
#include "core/model_comparison.h"
#include "runtime/thread_pool.h"
#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

struct RenderedSet {
  CameraIntrinsics truth = MantaG201Camera();
  ImageSize size = MantaG201ImageSize();
  BoardSpec board;
  std::vector<cv::Mat> images;
};

// 15 views, noise sigma 2 grey levels, optical blur 0.8 px, from a fixed seed.
const RenderedSet& Set() {
  static const RenderedSet set = [] {
    RenderedSet s;
    ViewGeneratorOptions vo;
    vo.num_views = 15;
    vo.seed = 2018;
    RenderOptions ro;
    std::string error;
    const auto poses = GenerateViews(s.truth, s.size, s.board, vo, ro.margin_squares, &error);
    EXPECT_EQ(poses.size(), 15u) << error;
    for (size_t i = 0; i < poses.size(); ++i) {
      ro.seed = ViewRenderSeed(vo.seed, static_cast<int>(i));
      s.images.push_back(RenderBoardView(s.truth, s.size, s.board, poses[i], ro));
    }
    return s;
  }();
  return set;
}

CalibrationData OurCorners(const RenderedSet& s) {
  CalibrationData data;
  data.image_size = s.size;
  data.board = s.board;
  for (size_t i = 0; i < s.images.size(); ++i) {
    const BoardDetection d = DetectBoard(s.images[i], s.board);
    EXPECT_TRUE(d.found) << "view " << i << ": " << d.BriefReport();
    if (d.found) {
      data.views.push_back(
          CalibrationData::FullBoardView(s.board, "view" + std::to_string(i), d.corners_px));
    }
  }
  return data;
}

// OpenCV's way: findChessboardCorners, cornerSubPix 11x11, calibrateCamera (k3 fixed, as ours).
CameraIntrinsics OpenCvCalibration(const RenderedSet& s, double* rms_px) {
  std::vector<std::vector<cv::Point3f>> object;
  std::vector<std::vector<cv::Point2f>> image;
  std::vector<cv::Point3f> board_points;
  for (const auto& p : s.board.CornersInBoard()) board_points.emplace_back(p.x(), p.y(), 0.f);
  for (const auto& img : s.images) {
    std::vector<cv::Point2f> corners;
    if (!cv::findChessboardCorners(img, cv::Size(s.board.cols, s.board.rows), corners,
                                   cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_NORMALIZE_IMAGE |
                                       cv::CALIB_CB_FAST_CHECK)) {
      continue;
    }
    cv::cornerSubPix(img, corners, cv::Size(5, 5), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 100, 1e-4));
    object.push_back(board_points);
    image.push_back(corners);
  }
  EXPECT_GE(image.size(), 12u);
  cv::Mat k, dist;
  std::vector<cv::Mat> rvecs, tvecs;
  *rms_px = cv::calibrateCamera(object, image, cv::Size(s.size.width, s.size.height), k, dist,
                                rvecs, tvecs, cv::CALIB_FIX_K3);
  std::vector<double> d(dist.begin<double>(), dist.end<double>());
  return CameraIntrinsics::FromOpenCv(LensModel::kOpenCv5, cv::Matx33d(k), d);
}

TEST(GroundTruthAccuracy, FifteenRenderedViewsBeatOpenCvAgainstTheTrueCamera) {
  const RenderedSet& s = Set();
  ASSERT_EQ(s.images.size(), 15u);
  const CalibrationData data = OurCorners(s);
  ASSERT_EQ(data.views.size(), 15u);

  ThreadPool pool(2);
  CalibrationOptions hybrid_options;  // hybrid, 50 x 600, seed 1
  const CalibrationResult hybrid = Calibrate(data, hybrid_options, &pool);
  CalibrationOptions lm_options;
  lm_options.method = CalibrationMethod::kLm;
  const CalibrationResult lm = Calibrate(data, lm_options, &pool);
  ASSERT_TRUE(hybrid.usable) << hybrid.error;
  ASSERT_TRUE(lm.usable) << lm.error;

  const CameraIntrinsics& t = s.truth;
  const CameraIntrinsics& c = hybrid.intrinsics;
  EXPECT_NEAR(c.fx_px, t.fx_px, 1e-3 * t.fx_px);
  EXPECT_NEAR(c.fy_px, t.fy_px, 1e-3 * t.fy_px);
  EXPECT_NEAR(c.cx_px, t.cx_px, 2.0);
  EXPECT_NEAR(c.cy_px, t.cy_px, 2.0);
  EXPECT_NEAR(hybrid.rms_px / lm.rms_px, 1.0, 1e-6);

  double opencv_rms = 0.0;
  const CameraIntrinsics opencv = OpenCvCalibration(s, &opencv_rms);
  const ProjectionDifference ours_vs_truth = CompareProjections(c, t, s.size);
  const ProjectionDifference opencv_vs_truth = CompareProjections(opencv, t, s.size);
  std::printf(
      "[ measured ] ours (DetectBoard + hybrid): RMS %.4f px, fx %.3f fy %.3f cx %.3f cy %.3f, "
      "projection vs truth RMS %.4f px max %.4f px\n"
      "[ measured ] OpenCV (findChessboardCorners + cornerSubPix 11x11 + calibrateCamera): RMS "
      "%.4f px, fx %.3f fy %.3f cx %.3f cy %.3f, projection vs truth RMS %.4f px max %.4f px\n",
      hybrid.rms_px, c.fx_px, c.fy_px, c.cx_px, c.cy_px, ours_vs_truth.rms_px, ours_vs_truth.max_px,
      opencv_rms, opencv.fx_px, opencv.fy_px, opencv.cx_px, opencv.cy_px, opencv_vs_truth.rms_px,
      opencv_vs_truth.max_px);
  EXPECT_LE(ours_vs_truth.rms_px, opencv_vs_truth.rms_px);
  EXPECT_LE(ours_vs_truth.max_px, opencv_vs_truth.max_px);
  // Held out, the calibration does about as well as on its training views.
  ASSERT_TRUE(hybrid.validation.ok) << hybrid.validation.error;
  std::printf(
      "[ measured ] held-out (leave-one-view-out) RMS %.4f px vs training %.4f px; "
      "fx std %.4f px, projection std mean %.4f px max %.4f px\n",
      hybrid.validation.held_out_rms_px, hybrid.rms_px, hybrid.uncertainty.StdOf("fx"),
      hybrid.uncertainty.projection_std_mean_px, hybrid.uncertainty.projection_std_max_px);
  EXPECT_LE(hybrid.validation.held_out_rms_px, 1.2 * hybrid.rms_px);
  // The truth is within 3 sigma of the estimate for the focal lengths.
  EXPECT_LE(std::abs(c.fx_px - t.fx_px), 3 * hybrid.uncertainty.StdOf("fx"));
}

TEST(GroundTruthAccuracy, QpsoAloneIsWithinTwoPercentOfTheLmOptimumOnRenderedViews) {
  const CalibrationData data = OurCorners(Set());
  ThreadPool pool(2);
  CalibrationOptions o;
  o.method = CalibrationMethod::kQpso;
  const CalibrationResult qpso = Calibrate(data, o, &pool);
  o.method = CalibrationMethod::kLm;
  const CalibrationResult lm = Calibrate(data, o, &pool);
  o.method = CalibrationMethod::kPaper;
  const CalibrationResult paper = Calibrate(data, o, &pool);
  std::printf("[ measured ] RMS px: lm %.5f, qpso %.5f (x%.5f), paper %.5f (x%.2f), start %.4f\n",
              lm.rms_px, qpso.rms_px, qpso.rms_px / lm.rms_px, paper.rms_px,
              paper.rms_px / lm.rms_px, lm.initial_rms_px);
  EXPECT_LE(qpso.rms_px, 1.02 * lm.rms_px);
  // The paper's fixed extrinsics cannot reach the joint optimum (reported, not hidden).
  EXPECT_GT(paper.rms_px, 2.0 * lm.rms_px);
}

}  // namespace
}  // namespace calibd
