// Lens models beyond five coefficients (issue 17, phase 1), on rendered ChArUco sets with known
// cameras (tools/render: WideAngleCamera, FisheyeCamera, MantaG201Camera; 20 views each, the
// ChArUco test set's aims, most views running out of the image so that corners reach the image
// corners), detected by DetectCharuco:
//  - each model fitted on its own set recovers the true camera: the projection difference
//    against the truth (CompareProjectionsByRegion) over the whole image and over its outer
//    ring is no larger than that of OpenCV's own pipeline fitted with the true family on the
//    same images (its ChArUco detection, then calibrateCamera with CALIB_RATIONAL_MODEL;
//    cv::fisheye::calibrate; calibrateCamera with CALIB_FIX_K3 for the seed's camera, calibd's
//    default parameters), and within 5% (+0.0005 px) of OpenCV's fit on calibd's own corners
//    (the two optimizers side by side);
//  - opencv5 on the wide-angle set fits with a small RMS yet leaves large errors at the image's
//    outer ring (the README's figure);
//  - the result names its model and writes its coefficients in OpenCV's order; a guard refuses
//    a model that folds back inside the image.
// Every figure is printed; the images are rendered once per build (tests/support).
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/aruco/charuco.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>

#include "core/calibration.h"
#include "core/calibration_document.h"
#include "core/charuco_board.h"
#include "core/charuco_detector.h"
#include "core/model_comparison.h"
#include "core/model_selection.h"
#include "core/report.h"
#include "core/zhang.h"
#include "tests/support/charuco_views_cache.h"
#include "tests/support/opencv_charuco.h"
#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

struct LensSet {
  CameraIntrinsics camera;
  ImageSize size = MantaG201ImageSize();
  CharucoBoardSpec board;
  std::vector<Pose> poses;
  std::vector<cv::Mat> images;  // the rendered views
  CalibrationData data;         // their detections by calibd
};

// Renders (through the cache) and detects the 20 views of `camera`.
LensSet MakeSet(const std::string& key, const CameraIntrinsics& camera, double distance_scale,
                double face_fraction, uint64_t seed) {
  LensSet set;
  set.camera = camera;
  set.poses = LensCharucoPoses(camera, set.size, set.board, distance_scale, face_fraction);
  set.images = testing::CachedCharucoViews(key, set.camera, set.size, set.board, set.poses, seed);
  const std::vector<cv::Mat>& images = set.images;
  set.data.image_size = set.size;
  set.data.board = set.board.ChessboardEquivalent();
  set.data.charuco = set.board;
  for (size_t k = 0; k < images.size(); ++k) {
    const std::string name = testing::CachedViewName(k);
    const CharucoDetection det = DetectCharuco(images[k], set.board);
    if (!det.found) continue;
    std::vector<int> ids;
    std::vector<Eigen::Vector2d> corners;
    for (const CharucoCorner& c : det.corners) {
      ids.push_back(c.id);
      corners.push_back(c.px);
    }
    CalibrationView view =
        CalibrationData::PartialView(set.data.board, name, std::move(ids), std::move(corners));
    if (view.NumPoints() < 8 || !view.DegenerateReason().empty()) continue;
    set.data.views.push_back(std::move(view));
  }
  return set;
}

const LensSet& WideSet() {
  static const LensSet set = MakeSet("lens_wide", WideAngleCamera(), 0.55, 0.5, 171);
  return set;
}
// The wide set's poses with another draw of the renderer's noise (`seed`).
const LensSet& WideSetDraw(uint64_t seed) {
  static std::map<uint64_t, LensSet> sets;
  auto it = sets.find(seed);
  if (it == sets.end()) {
    it = sets.emplace(seed, MakeSet("lens_wide_draw" + std::to_string(seed), WideAngleCamera(),
                                    0.55, 0.5, seed))
             .first;
  }
  return it->second;
}
const LensSet& FisheyeSet() {
  static const LensSet set = MakeSet("lens_fisheye", FisheyeCamera(), 0.4, 0.7, 172);
  return set;
}
const LensSet& SeedSet() {
  static const LensSet set = MakeSet("lens_seed", MantaG201Camera(), 1.0, 0.0, 173);
  return set;
}

// OpenCV's own fit of `model` on the same corners.
struct OpenCvFit {
  bool ok = false;
  std::string error;
  std::string default_start_error;  // OpenCV's own start failed; it ran from calibd's
  double rms_px = 0.0;
  CameraIntrinsics intrinsics;
};

// OpenCV's fit of `model` on the given points (OpenCV's calibrators want float points).
OpenCvFit FitOpenCv(const LensSet& set, const std::vector<std::vector<cv::Point3f>>& object,
                    const std::vector<std::vector<cv::Point2f>>& image, LensModel model) {
  OpenCvFit out;
  const cv::Size size(set.size.width, set.size.height);
  cv::Matx33d k;
  std::vector<double> d;
  std::vector<cv::Mat> rvecs, tvecs;
  try {
    if (model == LensModel::kFisheye) {
      cv::Mat dm;
      const int flags = cv::fisheye::CALIB_RECOMPUTE_EXTRINSIC | cv::fisheye::CALIB_FIX_SKEW;
      const cv::TermCriteria stop(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 200, 1e-12);
      try {
        out.rms_px = cv::fisheye::calibrate(object, image, size, k, dm, rvecs, tvecs, flags, stop);
      } catch (const cv::Exception& e) {
        // cv::fisheye's own start (f = max(width, height) / pi, 517 px here against the true
        // 690) puts the image's corners past 90 degrees, where its undistortion of the corners
        // breaks its first homographies. Given calibd's start (FisheyeInitialEstimate) as its
        // guess it runs.
        out.default_start_error = e.what();
        const ZhangResult z = FisheyeInitialEstimate(set.data, {});
        if (!z.ok) throw;
        k = z.intrinsics.CameraMatrix();
        dm = cv::Mat::zeros(4, 1, CV_64F);
        out.rms_px = cv::fisheye::calibrate(object, image, size, k, dm, rvecs, tvecs,
                                            flags | cv::fisheye::CALIB_USE_INTRINSIC_GUESS, stop);
      }
      d.assign(dm.begin<double>(), dm.end<double>());
    } else {
      int flags = 0;
      if (model == LensModel::kOpenCv5) flags = cv::CALIB_FIX_K3;
      if (model == LensModel::kRational) flags = cv::CALIB_RATIONAL_MODEL;
      if (model == LensModel::kThinPrism)
        flags = cv::CALIB_RATIONAL_MODEL | cv::CALIB_THIN_PRISM_MODEL;
      cv::Mat dm;
      out.rms_px = cv::calibrateCamera(
          object, image, size, k, dm, rvecs, tvecs, flags,
          cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 200, 1e-12));
      d.assign(dm.begin<double>(), dm.end<double>());
      d.resize(NumDistortionCoefficients(model));
    }
  } catch (const cv::Exception& e) {
    out.error = e.what();
    return out;
  }
  out.intrinsics = CameraIntrinsics::FromOpenCv(model, k, d);
  out.ok = true;
  return out;
}

// OpenCV's fit of `model` on calibd's corners: the optimizers side by side.
OpenCvFit RunOpenCv(const LensSet& set, LensModel model) {
  std::vector<std::vector<cv::Point3f>> object;
  std::vector<std::vector<cv::Point2f>> image;
  for (const CalibrationView& v : set.data.views) {
    object.emplace_back();
    image.emplace_back();
    for (int k = 0; k < v.NumPoints(); ++k) {
      object.back().emplace_back(v.p_in_board[k].x(), v.p_in_board[k].y(), v.p_in_board[k].z());
      image.back().emplace_back(v.corners_px[k].x(), v.corners_px[k].y());
    }
  }
  return FitOpenCv(set, object, image, model);
}

// OpenCV's own ChArUco corners of the set's images: detectMarkers and interpolateCornersCharuco
// with their defaults (no camera: the local homographies), with their board points.
struct OpenCvCorners {
  std::vector<std::vector<cv::Point3f>> object;
  std::vector<std::vector<cv::Point2f>> image;
};

OpenCvCorners DetectWithOpenCv(const LensSet& set) {
  const testing::OpenCvCharucoBoard cv_board = testing::MakeOpenCvCharucoBoard(set.board);
  const cv::Ptr<cv::aruco::Dictionary>& dict = cv_board.dictionary;
  const cv::Ptr<cv::aruco::CharucoBoard>& board = cv_board.board;
  OpenCvCorners out;
  for (const cv::Mat& view : set.images) {
    std::vector<int> ids;
    std::vector<std::vector<cv::Point2f>> markers;
    cv::aruco::detectMarkers(view, dict, markers, ids);
    if (ids.empty()) continue;
    std::vector<cv::Point2f> corners;
    std::vector<int> corner_ids;
    cv::aruco::interpolateCornersCharuco(markers, ids, view, board, corners, corner_ids);
    if (corner_ids.size() < 6) continue;
    // A view whose corners lie on one line leaves calibrateCamera's homography start singular
    // (it throws, naming cvFindExtrinsicCameraParams2): kept out by the rule calibd applies
    // to its own views (CalibrationView::DegenerateReason), as any user of OpenCV must.
    std::vector<Eigen::Vector2d> px;
    for (const cv::Point2f& c : corners) px.emplace_back(c.x, c.y);
    const CalibrationView check =
        CalibrationData::PartialView(set.data.board, "check", corner_ids, std::move(px));
    if (!check.DegenerateReason().empty()) continue;
    out.object.emplace_back();
    for (int id : corner_ids) out.object.back().push_back(board->chessboardCorners[id]);
    out.image.push_back(std::move(corners));
  }
  return out;
}

// OpenCV's own pipeline on the same images: its corners (DetectWithOpenCv), each moved by
// `shift_px` on both axes, then its fit of `model` on them (calibrateCamera with the model's
// flags, as calibrateCameraCharuco calls it, or cv::fisheye::calibrate). OpenCV 4.6's
// interpolateCornersCharuco returns every corner 0.5 px off on both axes (opencv#25539, see
// charuco_calibration_test.cpp): `shift_px` -0.5 undoes it.
OpenCvFit RunOpenCvPipeline(const LensSet& set, const OpenCvCorners& corners, LensModel model,
                            float shift_px = 0.0f) {
  OpenCvFit out;
  if (corners.object.size() < 3) {
    out.error =
        "OpenCV's ChArUco detection found " + std::to_string(corners.object.size()) + " views";
    return out;
  }
  std::vector<std::vector<cv::Point2f>> image = corners.image;
  for (auto& view : image) {
    for (cv::Point2f& p : view) p += cv::Point2f(shift_px, shift_px);
  }
  return FitOpenCv(set, corners.object, image, model);
}

CalibrationResult RunCalibd(
    const LensSet& set, LensModel model,
    double rational_regularization_px = LmOptions{}.rational_regularization_px) {
  CalibrationOptions options;
  options.model = model;
  options.method = CalibrationMethod::kLm;
  options.lm.rational_regularization_px = rational_regularization_px;
  return Calibrate(set.data, options);
}

void Print(const char* what, const ProjectionDifferenceByRegion& d, double rms_px) {
  std::printf(
      "  %-34s RMS %.5f px | vs truth: whole %.5f px (max %.4f), outer ring %.5f px "
      "(max %.4f)\n",
      what, rms_px, d.whole.rms_px, d.whole.max_px, d.outer_ring.rms_px, d.outer_ring.max_px);
}

// Ours and OpenCV's fit of `model` on `set`, against the truth; ours must be no worse. Returns
// ours.
CalibrationResult SideBySide(const char* name, const LensSet& set, LensModel model) {
  EXPECT_GE(set.data.views.size(), 15u) << name << ": too few views detected";
  const CalibrationResult ours = RunCalibd(set, model);
  EXPECT_TRUE(ours.usable) << ours.error;
  if (!ours.usable || set.data.views.size() < 15u) return ours;
  EXPECT_EQ(ours.intrinsics.model, model);
  const OpenCvFit cv_fit = RunOpenCv(set, model);
  const auto d_ours = CompareProjectionsByRegion(set.camera, ours.intrinsics, set.size);
  std::printf("%s set, %zu views, %d corners, model %s:\n", name, set.data.views.size(),
              set.data.NumPoints(), LensModelName(model));
  Print("calibd (lm)", d_ours, ours.rms_px);
  std::string fixed;
  for (const FixedParameter& f : ours.fixed_parameters) fixed += " " + f.name;
  std::printf("  calibd verdict %s, %zu outlier corners, fixed:%s\n", ours.verdict.Name(),
              ours.outliers.corners.size(), fixed.empty() ? " none" : fixed.c_str());
  EXPECT_TRUE(cv_fit.ok) << "OpenCV: " << cv_fit.error;
  if (!cv_fit.ok) return ours;
  const auto d_cv = CompareProjectionsByRegion(set.camera, cv_fit.intrinsics, set.size);
  if (!cv_fit.default_start_error.empty()) {
    std::printf(
        "  OpenCV from its own start failed (%s); from calibd's start:\n",
        cv_fit.default_start_error.substr(0, cv_fit.default_start_error.find('\n')).c_str());
  }
  Print("OpenCV (same corners, true family)", d_cv, cv_fit.rms_px);
  const OpenCvCorners cv_corners = DetectWithOpenCv(set);
  const OpenCvFit pipeline = RunOpenCvPipeline(set, cv_corners, model);
  const OpenCvFit pipeline_fixed = RunOpenCvPipeline(set, cv_corners, model, -0.5f);
  EXPECT_TRUE(pipeline.ok && pipeline_fixed.ok) << pipeline.error << pipeline_fixed.error;
  if (!pipeline.ok || !pipeline_fixed.ok) return ours;
  const auto d_pipe = CompareProjectionsByRegion(set.camera, pipeline.intrinsics, set.size);
  const auto d_fixed = CompareProjectionsByRegion(set.camera, pipeline_fixed.intrinsics, set.size);
  Print("OpenCV's own pipeline (its corners)", d_pipe, pipeline.rms_px);
  Print("  the same, its corners -0.5 px", d_fixed, pipeline_fixed.rms_px);
  // The Done-when: calibd's error against the truth at most that of OpenCV's own
  // pipeline fitted with the true family on the same images.
  EXPECT_LE(d_ours.whole.rms_px, d_pipe.whole.rms_px);
  EXPECT_LE(d_ours.outer_ring.rms_px, d_pipe.outer_ring.rms_px);
  // Ours no worse than OpenCV's, allowing 5% and 0.0005 px: on the wide set calibd is
  // 0.0001 px behind OpenCV's 0.0045 (calibd's fixing drops k3, whose std exceeds half its
  // estimate; OpenCV keeps it).
  EXPECT_LE(d_ours.whole.rms_px, 1.05 * d_cv.whole.rms_px + 0.0005);
  EXPECT_LE(d_ours.outer_ring.rms_px, 1.05 * d_cv.outer_ring.rms_px + 0.0005);
  return ours;
}

TEST(LensModelTest, WideAngleSetReachesTheImageCorners) {
  const LensSet& set = WideSet();
  // Corners of the data within 10% of the image's width of each of its four corners.
  int reached = 0;
  for (const Eigen::Vector2d& corner :
       {Eigen::Vector2d(0, 0), Eigen::Vector2d(set.size.width, 0),
        Eigen::Vector2d(0, set.size.height), Eigen::Vector2d(set.size.width, set.size.height)}) {
    bool near = false;
    for (const auto& v : set.data.views) {
      for (const auto& p : v.corners_px) near = near || (p - corner).norm() < 0.1 * set.size.width;
    }
    reached += near ? 1 : 0;
  }
  EXPECT_EQ(reached, 4);
  std::printf("wide set: %zu of %zu views detected, %d corners\n", set.data.views.size(),
              set.poses.size(), set.data.NumPoints());
}

TEST(LensModelTest, RationalOnTheWideSetMatchesOpenCvsRationalFit) {
  SideBySide("wide (rational truth)", WideSet(), LensModel::kRational);
}

// Two other draws of the wide set's noise, on which LM without the rational regularization
// walks along the valley of the ratio (numerator and denominator growing together, the SSE
// unchanged to 0.1%) until the denominator nears zero at the image's corners: the fold guard
// then fails the result and the projection is 0.25 px off the truth there. Regularized, both
// pass, converge and match OpenCV's rational fit.
TEST(LensModelTest, RationalRegularizationKeepsTheFitOffTheFoldOnOtherNoiseDraws) {
  for (uint64_t seed : {202u, 205u}) {
    SCOPED_TRACE("noise draw " + std::to_string(seed));
    const LensSet& set = WideSetDraw(seed);
    const std::string name = "wide, noise draw " + std::to_string(seed);
    const CalibrationResult ours = SideBySide(name.c_str(), set, LensModel::kRational);
    EXPECT_TRUE(ours.verdict.pass) << ours.verdict.Name();
    EXPECT_NE(ours.lm_report.find("converged"), std::string::npos) << ours.lm_report;
    const CalibrationResult bare = RunCalibd(set, LensModel::kRational, 0.0);
    ASSERT_TRUE(bare.usable) << bare.error;
    const auto d_ours = CompareProjectionsByRegion(set.camera, ours.intrinsics, set.size);
    const auto d_bare = CompareProjectionsByRegion(set.camera, bare.intrinsics, set.size);
    Print("calibd (lm, unregularized)", d_bare, bare.rms_px);
    std::printf("  unregularized verdict %s\n", bare.verdict.Name());
    // The data cannot tell them apart; the truth can.
    EXPECT_NEAR(bare.rms_px, ours.rms_px, 1e-3 * ours.rms_px);
    EXPECT_LT(d_ours.outer_ring.max_px, d_bare.outer_ring.max_px);
  }
}

// The README's table: the wide set's poses under eight draws of the renderer's noise, calibd
// (regularized and not) against OpenCV's rational fit. Slow (renders eight sets once per
// build): run with --gtest_also_run_disabled_tests.
TEST(LensModelTest, DISABLED_RationalOverEightNoiseDrawsAgainstOpenCv) {
  std::printf(
      "draw | calibd whole, ring, verdict | unregularized whole, ring, verdict | "
      "OpenCV whole, ring\n");
  for (uint64_t seed : {171u, 201u, 202u, 203u, 204u, 205u, 206u, 207u}) {
    const LensSet& set = seed == 171u ? WideSet() : WideSetDraw(seed);
    const CalibrationResult ours = RunCalibd(set, LensModel::kRational);
    const CalibrationResult bare = RunCalibd(set, LensModel::kRational, 0.0);
    const OpenCvFit cv_fit = RunOpenCv(set, LensModel::kRational);
    ASSERT_TRUE(ours.usable && bare.usable && cv_fit.ok);
    const auto a = CompareProjectionsByRegion(set.camera, ours.intrinsics, set.size);
    const auto b = CompareProjectionsByRegion(set.camera, bare.intrinsics, set.size);
    const auto c = CompareProjectionsByRegion(set.camera, cv_fit.intrinsics, set.size);
    std::printf("%4d | %.5f %.5f %s | %.5f %.5f %s | %.5f %.5f\n", static_cast<int>(seed),
                a.whole.rms_px, a.outer_ring.rms_px, ours.verdict.Name(), b.whole.rms_px,
                b.outer_ring.rms_px, bare.verdict.Name(), c.whole.rms_px, c.outer_ring.rms_px);
  }
}

TEST(LensModelTest, ThinPrismOnTheWideSetMatchesOpenCvsThinPrismFit) {
  SideBySide("wide (rational truth)", WideSet(), LensModel::kThinPrism);
}

TEST(LensModelTest, FisheyeOnTheFisheyeSetMatchesCvFisheye) {
  SideBySide("fisheye", FisheyeSet(), LensModel::kFisheye);
}

TEST(LensModelTest, Opencv5OnTheSeedSetMatchesOpenCv) {
  SideBySide("seed", SeedSet(), LensModel::kOpenCv5);
}

// The figure: on the wide-angle set opencv5 fits with a small RMS, yet the camera it
// gives is far from the truth at the image's outer ring, where rational is not.
TEST(LensModelTest, Opencv5OnTheWideSetLooksFineButMissesTheCorners) {
  const LensSet& set = WideSet();
  const CalibrationResult five = RunCalibd(set, LensModel::kOpenCv5);
  const CalibrationResult rational = RunCalibd(set, LensModel::kRational);
  ASSERT_TRUE(five.usable && rational.usable);
  const auto d5 = CompareProjectionsByRegion(set.camera, five.intrinsics, set.size);
  const auto dr = CompareProjectionsByRegion(set.camera, rational.intrinsics, set.size);
  std::printf("wide set, opencv5 against rational:\n");
  Print("calibd opencv5", d5, five.rms_px);
  Print("calibd rational", dr, rational.rms_px);
  EXPECT_GT(d5.outer_ring.rms_px, 5.0 * dr.outer_ring.rms_px);
  EXPECT_LT(rational.rms_px, five.rms_px);
}

// QPSO's whitened search and hybrid's polish work over each model's own parameters: on the
// fisheye set and the wide set they reach LM's optimum; paper refuses every model but opencv5.
TEST(LensModelTest, EveryMethodFitsEveryModel) {
  for (const auto& [set, model] : {std::pair{&WideSet(), LensModel::kRational},
                                   std::pair{&FisheyeSet(), LensModel::kFisheye}}) {
    SCOPED_TRACE(LensModelName(model));
    const CalibrationResult lm = RunCalibd(*set, model);
    ASSERT_TRUE(lm.usable) << lm.error;
    for (CalibrationMethod method : {CalibrationMethod::kQpso, CalibrationMethod::kHybrid}) {
      SCOPED_TRACE(CalibrationMethodName(method));
      CalibrationOptions options;
      options.model = model;
      options.method = method;
      options.qpso.max_iterations = 150;
      const CalibrationResult r = Calibrate(set->data, options);
      ASSERT_TRUE(r.usable) << r.error;
      EXPECT_EQ(r.intrinsics.model, model);
      EXPECT_EQ(r.free_parameters, lm.free_parameters);
      EXPECT_LT(r.rms_px, 1.05 * lm.rms_px + 1e-3) << r.BriefReport();
      const auto d = CompareProjectionsByRegion(lm.intrinsics, r.intrinsics, set->size);
      EXPECT_LT(d.whole.rms_px, 0.05) << r.BriefReport();
    }
  }
  CalibrationOptions paper;
  paper.method = CalibrationMethod::kPaper;
  paper.model = LensModel::kRational;
  const CalibrationResult refused = Calibrate(WideSet().data, paper);
  EXPECT_EQ(refused.termination, CalibrationTermination::kInvalidInput);
  EXPECT_NE(
      refused.error.find(
          "calibration.model = rational: the paper method fits the seed's opencv5 model only"),
      std::string::npos)
      << refused.error;
}

// The result names its model, writes its coefficients in OpenCV's order, and reads back.
TEST(LensModelTest, TheDocumentNamesItsModelAndReadsBack) {
  const LensSet& set = FisheyeSet();
  const CalibrationResult r = RunCalibd(set, LensModel::kFisheye);
  ASSERT_TRUE(r.usable) << r.error;
  const nlohmann::json j = r;
  EXPECT_EQ(j["model"], "fisheye");
  EXPECT_EQ(j["intrinsics"]["model"], "fisheye");
  ASSERT_EQ(j["distortion"].size(), 4u);
  EXPECT_EQ(j["distortion"][3].get<double>(), r.intrinsics.k4);
  EXPECT_EQ(j["free_parameters"], nlohmann::json({"fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"}));
  EXPECT_TRUE(j["valid_region"]["computed"].get<bool>()) << j["valid_region"].dump();
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  EXPECT_EQ(doc.intrinsics.ToArray(), r.intrinsics.ToArray());
  EXPECT_EQ(doc.intrinsics.model, LensModel::kFisheye);
  EXPECT_EQ(nlohmann::json(doc), j);
  // The report draws the fisheye's pictures and names its model and coefficients.
  ReportInput in;
  ASSERT_TRUE(ReportInputFromDocument(doc, &in, &error)) << error;
  Report report;
  ASSERT_TRUE(BuildReport(in, cv::Mat(), "", ReportOptions{}, &report, &error)) << error;
  EXPECT_FALSE(report.pictures.empty());
  for (const ReportPicture& p : report.pictures) EXPECT_FALSE(p.image.empty()) << p.file_name;
  EXPECT_NE(report.html.find("<th>model</th><td class=\"n\">fisheye</td>"), std::string::npos);
  EXPECT_NE(report.html.find("<th>k4</th>"), std::string::npos);
  EXPECT_EQ(report.html.find("<th>p1</th>"), std::string::npos);
  nlohmann::json bad = j;
  bad["intrinsics"]["model"] = "pinhole";
  EXPECT_FALSE(CalibrationDocumentFromJson(bad, &doc, &error));
  EXPECT_EQ(error.rfind("intrinsics.model: ", 0), 0u) << error;
  bad = j;
  bad["intrinsics"]["p1"] = 0.0;
  EXPECT_FALSE(CalibrationDocumentFromJson(bad, &doc, &error));
  EXPECT_EQ(error.rfind("intrinsics.p1: not a coefficient of the fisheye model", 0), 0u) << error;
  bad = j;
  bad["model"] = "rational";
  EXPECT_FALSE(CalibrationDocumentFromJson(bad, &doc, &error));
  EXPECT_EQ(error.rfind("model: ", 0), 0u) << error;
}

// The guard: a rational camera whose radial mapping folds back inside the image fails the
// gate with the reason naming the model and where.
TEST(LensModelTest, TheGateRefusesAModelThatFoldsBackInsideTheImage) {
  QualityFigures f;
  f.usable = true;
  CameraIntrinsics folding = WideAngleCamera();
  folding.k1 = -0.3;
  folding.k2 = folding.k4 = 0.0;
  const ModelValidity m = CheckModelValidity(folding, MantaG201ImageSize());
  f.model_checked = true;
  f.model_valid = m.valid;
  f.model_valid_radius_px = m.valid_radius_px;
  f.image_radius_px = m.image_radius_px;
  f.model_problem = m.problem;
  const QualityVerdict v = EvaluateQualityGate(f, QualityGateOptions());
  bool found = false;
  for (const GateCheck& c : v.Reasons()) {
    if (c.figure == "model_valid_radius_px") {
      found = true;
      EXPECT_EQ(c.message.rfind("rational: the radial mapping folds back at r = 70", 0), 0u)
          << c.message;
    }
  }
  EXPECT_TRUE(found);
  EXPECT_FALSE(v.pass);
}

// `--model auto` (core/model_selection.h) on each rendered set: every candidate fitted, the
// true family chosen, never a richer model than the truth needs. The table is printed.
void ExpectAutoPicks(const char* name, const LensSet& set, LensModel truth) {
  CalibrationOptions options;
  options.method = CalibrationMethod::kLm;
  const CalibrationResult r = CalibrateSelectingModel(set.data, options);
  ASSERT_TRUE(r.usable) << r.error;
  ASSERT_TRUE(r.model_selection.has_value());
  std::printf("%s set, --model auto:\n%s", name, ModelSelectionTable(*r.model_selection).c_str());
  const auto d = CompareProjectionsByRegion(set.camera, r.intrinsics, set.size);
  Print("chosen model", d, r.rms_px);
  EXPECT_EQ(r.model_selection->chosen, truth) << r.model_selection->reason;
  EXPECT_EQ(r.intrinsics.model, r.model_selection->chosen);
  EXPECT_EQ(r.model_selection->candidates.size(), 4u);
  // Each candidate was validated, or could not be fitted at all and says why (a pinhole model
  // cannot start on views reaching 80 degrees off the axis).
  for (const ModelCandidate& c : r.model_selection->candidates) {
    EXPECT_TRUE(c.validated || (!c.usable && !c.error.empty()))
        << LensModelName(c.model) << ": " << c.error;
    if (c.model == truth) {
      EXPECT_TRUE(c.validated && c.adequate) << c.assessment;
    }
  }
  // The document carries the selection and reads back with it.
  const nlohmann::json j = r;
  ASSERT_TRUE(j.contains("model_selection"));
  EXPECT_EQ(j["model_selection"]["chosen"], LensModelName(truth));
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  ASSERT_TRUE(doc.model_selection.has_value());
  EXPECT_EQ(nlohmann::json(doc), j);
  nlohmann::json bad = j;
  bad["model_selection"]["chosen"] = truth == LensModel::kOpenCv5 ? "rational" : "opencv5";
  EXPECT_FALSE(CalibrationDocumentFromJson(bad, &doc, &error));
  EXPECT_EQ(error.rfind("model_selection.chosen: ", 0), 0u) << error;
}

TEST(LensModelAutoTest, PicksRationalForTheWideAngleLens) {
  ExpectAutoPicks("wide (rational truth)", WideSet(), LensModel::kRational);
}

TEST(LensModelAutoTest, PicksFisheyeForTheFisheyeLens) {
  ExpectAutoPicks("fisheye", FisheyeSet(), LensModel::kFisheye);
}

TEST(LensModelAutoTest, PicksOpencv5ForTheSeedCamera) {
  ExpectAutoPicks("seed", SeedSet(), LensModel::kOpenCv5);
}

}  // namespace
}  // namespace calibd
