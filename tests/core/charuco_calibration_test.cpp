// Calibration from rendered ChArUco views that hold part of the board (issue 16, phase 2): the
// seed's camera (Manta G-201, 1624x1234) and the default 12x9 board, 20 views of which 19 run
// partly out of the image (tools/render: PartialCharucoPoses), detected by DetectCharuco.
//  - every method and every stage after it works on views of different sizes and subsets, and
//    the result says which corner is which (ids in the views, in the outliers, in the report);
//  - side by side with OpenCV 4.6's own ChArUco pipeline (detectMarkers,
//    interpolateCornersCharuco, calibrateCameraCharuco) on the same images, both scored
//    against the true camera over the whole image and over its outer ring;
//  - whole-board captures against captures with partial views (same camera, same number of
//    views) for the 5-coefficient model, the README's figures.
// The images are rendered once per build into the test data cache (tests/support).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/aruco/charuco.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>

#include "core/calibration.h"
#include "core/calibration_document.h"
#include "core/charuco_detector.h"
#include "core/model_comparison.h"
#include "core/quality_gate.h"
#include "core/report.h"
#include "tests/support/charuco_views_cache.h"
#include "tests/support/opencv_charuco.h"
#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

// A rendered set: the true poses and the images.
struct RenderedSet {
  CameraIntrinsics camera = MantaG201Camera();
  ImageSize size = MantaG201ImageSize();
  CharucoBoardSpec board;
  std::vector<Pose> poses;
  std::vector<cv::Mat> images;
};

// `poses` rendered with base seed `seed` (RenderOptions' defaults: blur 0.8 px, noise 2 grey
// levels), through the cache.
RenderedSet Render(const std::string& key, std::vector<Pose> poses, uint64_t seed) {
  RenderedSet set;
  set.poses = std::move(poses);
  set.images = testing::CachedCharucoViews(key, set.camera, set.size, set.board, set.poses, seed);
  return set;
}

const RenderedSet& PartialSet() {
  static const RenderedSet set = [] {
    RenderedSet s;
    return Render("charuco_calibration_partial", PartialCharucoPoses(s.camera, s.size, s.board),
                  16);
  }();
  return set;
}

const RenderedSet& WholeSet() {
  static const RenderedSet set = [] {
    RenderedSet s;
    return Render("charuco_calibration_whole", WholeCharucoPoses(s.camera, s.size, s.board), 17);
  }();
  return set;
}

// calibd's detection of every view: the views found that give a pose, as calibration data,
// and their indices.
struct Detected {
  CalibrationData data;
  std::vector<int> set_index;   // per view of data: the rendered view it is
  std::vector<int> degenerate;  // found, but no pose (CalibrationView::DegenerateReason)
};

Detected Detect(const RenderedSet& set) {
  Detected d;
  d.data.image_size = set.size;
  d.data.board = set.board.ChessboardEquivalent();
  d.data.charuco = set.board;
  for (size_t k = 0; k < set.images.size(); ++k) {
    const CharucoDetection det = DetectCharuco(set.images[k], set.board);
    if (!det.found) continue;
    std::vector<int> ids;
    std::vector<Eigen::Vector2d> corners;
    for (const CharucoCorner& c : det.corners) {
      ids.push_back(c.id);
      corners.push_back(c.px);
    }
    CalibrationView view = CalibrationData::PartialView(d.data.board, "view" + std::to_string(k),
                                                        std::move(ids), std::move(corners));
    if (!view.DegenerateReason().empty()) {
      d.degenerate.push_back(static_cast<int>(k));
      continue;
    }
    d.data.views.push_back(std::move(view));
    d.set_index.push_back(static_cast<int>(k));
  }
  return d;
}

const Detected& PartialDetected() {
  static const Detected d = Detect(PartialSet());
  return d;
}

int NumUsed(const CalibrationResult& r) {
  return static_cast<int>(
      std::count_if(r.views.begin(), r.views.end(), [](const ViewResult& v) { return v.used; }));
}

// The true camera as a comparison sees it.
ProjectionDifferenceByRegion AgainstTruth(const RenderedSet& set, const CameraIntrinsics& k) {
  return CompareProjectionsByRegion(set.camera, k, set.size);
}

TEST(CharucoCalibrationTest, TheSetIsMostlyPartialViewsOfDifferentSubsets) {
  const RenderedSet& set = PartialSet();
  const Detected& d = PartialDetected();
  ASSERT_EQ(d.data.Validate(), std::vector<std::string>());
  // One view (12) shows only the board's first row, corners 0..10, along the image's bottom
  // edge: found, but its corners lie on one line and give no pose. Calibration data holding it
  // is refused, naming it.
  ASSERT_EQ(d.degenerate, std::vector<int>{12});
  const CharucoDetection row = DetectCharuco(set.images[12], set.board);
  ASSERT_TRUE(row.found);
  CalibrationData with_row = d.data;
  std::vector<int> ids;
  std::vector<Eigen::Vector2d> corners;
  for (const CharucoCorner& c : row.corners) {
    ids.push_back(c.id);
    corners.push_back(c.px);
  }
  with_row.views.push_back(CalibrationData::PartialView(with_row.board, "view12", ids, corners));
  EXPECT_EQ(with_row.Validate(),
            std::vector<std::string>{"views[19] ('view12'): its 11 corners lie on one line of "
                                     "the board: no pose"});
  const CalibrationResult refused = Calibrate(with_row, CalibrationOptions());
  EXPECT_EQ(refused.termination, CalibrationTermination::kInvalidInput);
  int partial = 0;
  std::vector<std::vector<int>> subsets;
  for (const auto& v : d.data.views) {
    if (v.NumPoints() < set.board.NumCorners()) ++partial;
    subsets.push_back(v.corner_ids);
  }
  std::sort(subsets.begin(), subsets.end());
  EXPECT_GT(partial, static_cast<int>(set.poses.size()) / 2);
  EXPECT_EQ(std::unique(subsets.begin(), subsets.end()) - subsets.begin(),
            static_cast<long>(d.data.views.size()))
      << "every view holds its own subset of the corners";
  // Every detected corner is where its id's corner is (within 0.2 px of the truth).
  for (size_t i = 0; i < d.data.views.size(); ++i) {
    const auto truth = TrueCharucoCorners(set.camera, set.board, set.poses[d.set_index[i]]);
    const CalibrationView& v = d.data.views[i];
    for (int k = 0; k < v.NumPoints(); ++k) {
      ASSERT_LT((v.corners_px[k] - truth[v.corner_ids[k]]).norm(), 0.2) << v.name << " " << k;
    }
  }
}

// Every method on the partial views: Zhang's start, LM, QPSO and hybrid reach the same
// optimum, each view's result keeps its own corners and ids, validation holds each view out.
TEST(CharucoCalibrationTest, EveryMethodCalibratesFromPartialViews) {
  const Detected& d = PartialDetected();
  CalibrationResult lm;
  for (CalibrationMethod method :
       {CalibrationMethod::kLm, CalibrationMethod::kQpso, CalibrationMethod::kHybrid}) {
    SCOPED_TRACE(CalibrationMethodName(method));
    CalibrationOptions options;
    options.method = method;
    options.qpso.max_iterations = 150;
    const CalibrationResult r = Calibrate(d.data, options);
    ASSERT_TRUE(r.usable) << r.error;
    ASSERT_TRUE(r.charuco.has_value());
    EXPECT_TRUE(r.verdict.pass) << nlohmann::json(r)["verdict_reasons"].dump();
    EXPECT_LT(r.rms_px, 0.05);
    EXPECT_LT(r.initial_rms_px, 5.0);  // Zhang's start from partial views
    ASSERT_EQ(r.views.size(), d.data.views.size());
    for (size_t i = 0; i < r.views.size(); ++i) {
      const ViewResult& v = r.views[i];
      // The old rule kept corners only for views holding every corner of the board.
      EXPECT_EQ(v.corners_px, d.data.views[i].corners_px) << v.name;
      EXPECT_EQ(v.corner_ids, d.data.views[i].corner_ids) << v.name;
      if (v.used) {
        EXPECT_EQ(v.num_points + v.num_corners_rejected, d.data.views[i].NumPoints());
      }
    }
    ASSERT_TRUE(r.validation.ok) << r.validation.error;
    EXPECT_EQ(static_cast<int>(r.validation.views.size()), NumUsed(r));
    EXPECT_LT(r.validation.held_out_rms_px, 2.0 * r.validation.training_rms_px + 0.01);
    ASSERT_TRUE(r.uncertainty.ok) << r.uncertainty.error;
    if (method == CalibrationMethod::kLm) {
      lm = r;
    } else {
      for (int p = 0; p < CameraIntrinsics::kNumParams; ++p) {
        EXPECT_NEAR(r.intrinsics.ToArray()[p], lm.intrinsics.ToArray()[p],
                    1e-3 * (1.0 + std::abs(lm.intrinsics.ToArray()[p])))
            << CameraIntrinsics::kParamNames[p];
      }
    }
  }
}

// The seed's own method (fixed extrinsics from the start) runs on partial views too.
TEST(CharucoCalibrationTest, ThePaperMethodRunsOnPartialViews) {
  const Detected& d = PartialDetected();
  CalibrationOptions options;
  options.method = CalibrationMethod::kPaper;
  options.qpso.max_iterations = 100;
  const CalibrationResult r = Calibrate(d.data, options);
  ASSERT_TRUE(r.usable) << r.error;
  EXPECT_EQ(r.num_points, d.data.NumPoints());
  EXPECT_LE(r.sse_px2, r.initial_sse_px2);
}

// A corner knocked 3 px off in a view whose corners are not the board's first ones: the
// rejection names it by its id, not by its place in the view.
TEST(CharucoCalibrationTest, AnOutlierCornerIsNamedByItsId) {
  CalibrationData data = PartialDetected().data;
  int view = -1, point = -1;
  for (size_t i = 0; i < data.views.size() && view < 0; ++i) {
    const CalibrationView& v = data.views[i];
    const int k = v.NumPoints() / 2;
    if (v.NumPoints() >= 20 && v.corner_ids[k] != k) view = static_cast<int>(i), point = k;
  }
  ASSERT_GE(view, 0);
  const int id = data.views[view].corner_ids[point];
  data.views[view].corners_px[point] += Eigen::Vector2d(3.0, -2.0);
  CalibrationOptions options;
  options.method = CalibrationMethod::kLm;
  const CalibrationResult r = Calibrate(data, options);
  ASSERT_TRUE(r.usable) << r.error;
  ASSERT_TRUE(r.outliers.ok) << r.outliers.error;
  ASSERT_EQ(r.outliers.corners.size(), 1u) << nlohmann::json(r.outliers).dump();
  const RejectedCorner& c = r.outliers.corners[0];
  EXPECT_EQ(c.view, view);
  EXPECT_EQ(c.corner, point);
  EXPECT_EQ(c.corner_id, id);
  EXPECT_EQ(r.views[view].num_corners_rejected, 1);
  const nlohmann::json j = r;
  EXPECT_EQ(j["outliers"]["corners"][0]["corner_id"], id);
  // The view's corners, the bad one included, are in the result with their ids.
  EXPECT_EQ(j["views"][view]["corner_ids"][point], id);
}

// The report draws each partial view's own corners with their residuals (the old report
// refused a view whose corners were not the whole board).
TEST(CharucoCalibrationTest, TheReportDrawsPartialViewsResiduals) {
  const Detected& d = PartialDetected();
  CalibrationOptions options;
  options.method = CalibrationMethod::kLm;
  const CalibrationResult r = Calibrate(d.data, options);
  ASSERT_TRUE(r.usable) << r.error;
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(ParseCalibrationDocument(nlohmann::json(r).dump(), &doc, &error)) << error;
  ReportInput in;
  ASSERT_TRUE(ReportInputFromDocument(doc, &in, &error)) << error;
  ASSERT_EQ(static_cast<int>(in.views.size()), NumUsed(r));
  double sse = 0;
  int n = 0;
  for (size_t i = 0, used = 0; i < r.views.size(); ++i) {
    if (!r.views[i].used) continue;
    const ReportView& v = in.views[used++];
    EXPECT_TRUE(v.corners_observed);
    EXPECT_EQ(v.corner_ids, d.data.views[i].corner_ids);
    ASSERT_EQ(v.residuals_px.size(), d.data.views[i].corners_px.size());
    for (const auto& res : v.residuals_px) {
      sse += res.squaredNorm();
      ++n;
    }
  }
  // The residuals are the calibration's: their RMS is the result's over the same corners
  // (rejected corners included, so at least it).
  EXPECT_GE(std::sqrt(sse / n), r.rms_px * 0.999);
  EXPECT_LT(std::sqrt(sse / n), 3.0 * r.rms_px);
  Report report;
  ASSERT_TRUE(BuildReport(in, cv::Mat(), "", ReportOptions{}, &report, &error)) << error;
  EXPECT_FALSE(report.pictures.empty());
}

// OpenCV 4.6's ChArUco pipeline with its defaults: detectMarkers, interpolateCornersCharuco
// (no camera: the local homographies), calibrateCameraCharuco (5 coefficients).
struct OpenCvCharuco {
  bool ok = false;
  int num_views = 0;
  CameraIntrinsics intrinsics;
  double rms_px = 0;
  double bias_u_px = 0, bias_v_px = 0;
  int num_corners = 0;
};

// `shift_px` is added to every corner interpolateCornersCharuco returns before calibrating
// (-0.5 undoes 4.6's half-pixel offset, below).
OpenCvCharuco RunOpenCvCharuco(const RenderedSet& set, float shift_px = 0.0f) {
  OpenCvCharuco out;
  const testing::OpenCvCharucoBoard cv_board = testing::MakeOpenCvCharucoBoard(set.board);
  const cv::Ptr<cv::aruco::Dictionary>& dict = cv_board.dictionary;
  const cv::Ptr<cv::aruco::CharucoBoard>& board = cv_board.board;
  std::vector<cv::Mat> all_corners, all_ids;
  double sum_u = 0, sum_v = 0;
  for (size_t k = 0; k < set.images.size(); ++k) {
    std::vector<int> ids;
    std::vector<std::vector<cv::Point2f>> corners;
    cv::aruco::detectMarkers(set.images[k], dict, corners, ids);
    if (ids.empty()) continue;
    cv::Mat ch_corners, ch_ids;
    cv::aruco::interpolateCornersCharuco(corners, ids, set.images[k], board, ch_corners, ch_ids);
    if (ch_ids.total() < 6) continue;
    ch_corners += cv::Scalar(shift_px, shift_px);
    const auto truth = TrueCharucoCorners(set.camera, set.board, set.poses[k]);
    for (int i = 0; i < static_cast<int>(ch_ids.total()); ++i) {
      const cv::Point2f p = ch_corners.at<cv::Point2f>(i);
      const Eigen::Vector2d& t = truth[ch_ids.at<int>(i)];
      sum_u += p.x - t.x();
      sum_v += p.y - t.y();
      ++out.num_corners;
    }
    all_corners.push_back(ch_corners);
    all_ids.push_back(ch_ids);
  }
  out.num_views = static_cast<int>(all_corners.size());
  if (out.num_views < 3) return out;
  out.bias_u_px = sum_u / out.num_corners;
  out.bias_v_px = sum_v / out.num_corners;
  cv::Mat k, dist;
  std::vector<cv::Mat> rvecs, tvecs;
  out.rms_px = cv::aruco::calibrateCameraCharuco(all_corners, all_ids, board,
                                                 cv::Size(set.size.width, set.size.height), k, dist,
                                                 rvecs, tvecs);
  out.intrinsics.fx_px = k.at<double>(0, 0);
  out.intrinsics.fy_px = k.at<double>(1, 1);
  out.intrinsics.cx_px = k.at<double>(0, 2);
  out.intrinsics.cy_px = k.at<double>(1, 2);
  out.intrinsics.k1 = dist.at<double>(0);
  out.intrinsics.k2 = dist.at<double>(1);
  out.intrinsics.p1 = dist.at<double>(2);
  out.intrinsics.p2 = dist.at<double>(3);
  out.intrinsics.k3 = dist.at<double>(4);
  out.ok = true;
  return out;
}

double ParameterStd(const CalibrationResult& r, const std::string& name) {
  for (size_t i = 0; i < r.uncertainty.names.size(); ++i) {
    if (r.uncertainty.names[i] == name) return r.uncertainty.std[i];
  }
  return 0.0;
}

// Issue 16's Done-when, on the partial set: at least 90% of the views used, corner bias under
// 0.02 px on each axis, calibd's projection error against the true camera no larger than
// OpenCV's ChArUco pipeline's on the same images (whole image and outer ring), and the
// principal point within 3 reported sigma of the truth. calibd runs its defaults (hybrid, with
// outlier rejection, fixing, uncertainty, validation).
TEST(CharucoCalibrationTest, SideBySideWithOpenCvsCharucoPipeline) {
  const RenderedSet& set = PartialSet();
  const Detected& d = PartialDetected();
  const CalibrationResult r = Calibrate(d.data, CalibrationOptions());
  ASSERT_TRUE(r.usable) << r.error;
  const OpenCvCharuco cv = RunOpenCvCharuco(set);
  ASSERT_TRUE(cv.ok) << cv.num_views << " views";
  // OpenCV 4.6's interpolateCornersCharuco returns every corner +0.5 px off on both axes
  // (opencv#25539: its cornerSubPix call shifts the point by -0.5 px and back by +0.5 px; fixed
  // in opencv#28380, after 4.6): the same pipeline with that offset taken off, for comparison.
  const OpenCvCharuco cv_fixed = RunOpenCvCharuco(set, -0.5f);
  ASSERT_TRUE(cv_fixed.ok);

  // Views used: detected and not rejected, of the 20 rendered.
  const int used = NumUsed(r);
  EXPECT_GE(used, static_cast<int>(std::ceil(0.9 * set.poses.size())));

  // calibd's corner bias over the used views' used corners.
  double sum_u = 0, sum_v = 0;
  int n = 0;
  std::vector<int> kept;
  const CalibrationData clean = r.outliers.Apply(d.data, &kept);
  for (size_t i = 0; i < clean.views.size(); ++i) {
    const auto truth = TrueCharucoCorners(set.camera, set.board, set.poses[d.set_index[kept[i]]]);
    const CalibrationView& v = clean.views[i];
    for (int k = 0; k < v.NumPoints(); ++k) {
      sum_u += v.corners_px[k].x() - truth[v.corner_ids[k]].x();
      sum_v += v.corners_px[k].y() - truth[v.corner_ids[k]].y();
      ++n;
    }
  }
  const double bias_u = sum_u / n, bias_v = sum_v / n;
  EXPECT_LT(std::abs(bias_u), 0.02);
  EXPECT_LT(std::abs(bias_v), 0.02);

  const ProjectionDifferenceByRegion ours = AgainstTruth(set, r.intrinsics);
  const ProjectionDifferenceByRegion theirs = AgainstTruth(set, cv.intrinsics);
  const ProjectionDifferenceByRegion theirs_fixed = AgainstTruth(set, cv_fixed.intrinsics);
  EXPECT_LE(ours.whole.rms_px, theirs.whole.rms_px);
  EXPECT_LE(ours.outer_ring.rms_px, theirs.outer_ring.rms_px);

  const double sx = ParameterStd(r, "cx"), sy = ParameterStd(r, "cy");
  ASSERT_GT(sx, 0.0);
  ASSERT_GT(sy, 0.0);
  EXPECT_LE(std::abs(r.intrinsics.cx_px - set.camera.cx_px), 3.0 * sx);
  EXPECT_LE(std::abs(r.intrinsics.cy_px - set.camera.cy_px), 3.0 * sy);

  std::printf(
      "ChArUco, %zu rendered views (Manta G-201 1624x1234, 12x9 board):\n"
      "  calibd: %d views used, %d corners, bias u/v %+.4f / %+.4f px, RMS %.4f px, %s;\n"
      "          vs truth: whole image %.4f px, outer ring %.4f px (max %.4f px);\n"
      "          cx %.3f +/- %.3f (truth %.3f), cy %.3f +/- %.3f (truth %.3f)\n"
      "  OpenCV: %d views, %d corners, bias u/v %+.4f / %+.4f px, RMS %.4f px;\n"
      "          vs truth: whole image %.4f px, outer ring %.4f px (max %.4f px);\n"
      "          cx %.3f, cy %.3f\n"
      "  OpenCV, its corners -0.5 px: bias u/v %+.4f / %+.4f px, RMS %.4f px;\n"
      "          vs truth: whole image %.4f px, outer ring %.4f px; cx %.3f, cy %.3f\n",
      set.poses.size(), used, r.num_points, bias_u, bias_v, r.rms_px, r.BriefReport().c_str(),
      ours.whole.rms_px, ours.outer_ring.rms_px, ours.whole.max_px, r.intrinsics.cx_px, sx,
      set.camera.cx_px, r.intrinsics.cy_px, sy, set.camera.cy_px, cv.num_views, cv.num_corners,
      cv.bias_u_px, cv.bias_v_px, cv.rms_px, theirs.whole.rms_px, theirs.outer_ring.rms_px,
      theirs.whole.max_px, cv.intrinsics.cx_px, cv.intrinsics.cy_px, cv_fixed.bias_u_px,
      cv_fixed.bias_v_px, cv_fixed.rms_px, theirs_fixed.whole.rms_px,
      theirs_fixed.outer_ring.rms_px, cv_fixed.intrinsics.cx_px, cv_fixed.intrinsics.cy_px);
}

// The 5-coefficient model (k1 k2 p1 p2 k3, none fixed) from 20 whole-board views against 20
// views of the same rotations that run out of the image: the partial views put corners in
// the image's corners and edges, where the whole board cannot go, and the model is better
// there. The same for the richer models (issue 17: rational, thin_prism, every coefficient
// estimated), which have more to lose where no corner is. The README's figures come from this
// test's output.
TEST(CharucoCalibrationTest, PartialViewsImproveTheOuterRing) {
  struct Row {
    const char* name;
    const RenderedSet* set;
    Detected detected;
    CalibrationResult result;
    ProjectionDifferenceByRegion vs_truth;
    double coverage = 0;
  };
  // The same views of both sets: those of the partial set that give a pose (19 of 20).
  const Detected& partial = PartialDetected();
  Detected whole = Detect(WholeSet());
  ASSERT_EQ(whole.data.views.size(), WholeSet().poses.size());
  whole.data = whole.data.Subset(partial.set_index);
  // The whole-board set holds every corner in every view.
  for (const auto& v : whole.data.views) EXPECT_EQ(v.NumPoints(), 88) << v.name;
  for (const LensModel model : {LensModel::kOpenCv5, LensModel::kRational, LensModel::kThinPrism}) {
    SCOPED_TRACE(LensModelName(model));
    CalibrationOptions options;
    options.method = CalibrationMethod::kLm;
    options.model = model;
    options.estimate_k3 = true;
    options.fixing.enabled = false;
    std::vector<Row> rows;
    rows.push_back({"whole-board views", &WholeSet(), whole, {}, {}, 0});
    rows.push_back({"with partial views", &PartialSet(), partial, {}, {}, 0});
    for (Row& row : rows) {
      ASSERT_EQ(row.detected.data.views.size(), partial.set_index.size()) << row.name;
      row.result = Calibrate(row.detected.data, options);
      ASSERT_TRUE(row.result.usable) << row.name << ": " << row.result.error;
      EXPECT_EQ(row.result.intrinsics.model, model);
      row.vs_truth = AgainstTruth(*row.set, row.result.intrinsics);
      row.coverage = ImageCoverage(row.detected.data, 16, 12);
    }
    std::printf(
        "model %s (LM, every coefficient estimated), %zu views each, against the true "
        "camera:\n",
        LensModelName(model), partial.set_index.size());
    std::printf("%-20s %8s %10s %13s %12s %12s\n", "capture", "corners", "coverage", "RMS",
                "whole image", "outer ring");
    for (const Row& row : rows) {
      std::printf("%-20s %8d %9.0f%% %10.4f px %9.4f px %9.4f px\n", row.name,
                  row.result.num_points, 100.0 * row.coverage, row.result.rms_px,
                  row.vs_truth.whole.rms_px, row.vs_truth.outer_ring.rms_px);
      std::printf("  distortion:");
      for (const double d : row.result.intrinsics.Distortion()) std::printf(" %.3g", d);
      std::printf("\n");
    }
    EXPECT_GT(rows[1].coverage, rows[0].coverage);
    EXPECT_LT(rows[1].vs_truth.outer_ring.rms_px, rows[0].vs_truth.outer_ring.rms_px);
  }
}

}  // namespace
}  // namespace calibd
