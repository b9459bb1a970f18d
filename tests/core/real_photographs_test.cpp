// Real photographs: OpenCV's sample views left01..left14.jpg (Debian's opencv-doc; 640x480,
// 9x6 inner corners, 25 mm squares), through our whole pipeline and through OpenCV's, in the
// same run.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <map>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/board_detector.h"
#include "core/calibration.h"
#include "runtime/thread_pool.h"

namespace calibd {
namespace {

constexpr const char* kSampleDir = "/usr/share/doc/opencv-doc/examples/data";

std::vector<std::pair<std::string, cv::Mat>> SampleViews() {
  std::vector<std::pair<std::string, cv::Mat>> views;
  for (int i = 1; i <= 14; ++i) {
    char name[32];
    std::snprintf(name, sizeof(name), "left%02d.jpg", i);
    const std::string path = std::string(kSampleDir) + "/" + name;
    if (!std::filesystem::exists(path)) continue;  // left10.jpg is not shipped
    views.emplace_back(name, cv::imread(path, cv::IMREAD_GRAYSCALE));
  }
  return views;
}

struct SampleData {
  CalibrationData ours;    // DetectBoard's corners (canonical order)
  CalibrationData opencv;  // findChessboardCorners + cornerSubPix 11x11, OpenCV's order
  std::vector<std::vector<cv::Point3f>> cv_object;
  std::vector<std::vector<cv::Point2f>> cv_image;
};

// Both pipelines' corners of the sample views, detected once for every test.
const SampleData& Samples() {
  static const SampleData data = [] {
    SampleData s;
    const auto images = SampleViews();
    const BoardSpec board{9, 6, 25.0};
    for (CalibrationData* d : {&s.ours, &s.opencv}) {
      d->board = board;
      if (!images.empty()) d->image_size = {images[0].second.cols, images[0].second.rows};
    }
    std::vector<cv::Point3f> board_points;
    for (const auto& p : board.CornersInBoard()) board_points.emplace_back(p.x(), p.y(), 0.f);
    for (const auto& [name, image] : images) {
      const BoardDetection d = DetectBoard(image, board);
      EXPECT_TRUE(d.found) << name << ": " << d.BriefReport();
      if (d.found)
        s.ours.views.push_back(CalibrationData::FullBoardView(board, name, d.corners_px));
      std::vector<cv::Point2f> corners;
      if (cv::findChessboardCorners(image, cv::Size(9, 6), corners)) {
        cv::cornerSubPix(
            image, corners, cv::Size(11, 11), cv::Size(-1, -1),
            cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 30, 1e-3));
        s.cv_object.push_back(board_points);
        s.cv_image.push_back(corners);
        CalibrationView v;
        v.name = name;
        for (size_t k = 0; k < corners.size(); ++k) {
          v.p_in_board.emplace_back(board_points[k].x, board_points[k].y, 0.0);
          v.corners_px.emplace_back(corners[k].x, corners[k].y);
        }
        s.opencv.views.push_back(std::move(v));
      }
    }
    return s;
  }();
  return data;
}

void PrintViews(const char* label, const CalibrationResult& r) {
  std::printf("[ measured ] %s: per-view RMS px:", label);
  for (const auto& v : r.views) {
    std::printf(" %s %.3f%s", v.name.c_str() + 4, v.rms_px, v.used ? "" : " (rejected)");
  }
  std::printf("\n[ measured ] %s: %s\n", label, r.BriefReport().c_str());
  for (const auto& v : r.outliers.views) {
    std::printf("[ measured ] %s: view %s rejected: %s\n", label, v.image.c_str(),
                v.reason.c_str());
  }
  for (const auto& c : r.outliers.corners) {
    std::printf("[ measured ] %s: corner %d of %s rejected: %.3f px\n", label, c.corner,
                c.image.c_str(), c.residual_px);
  }
  for (const auto& c : r.verdict.Reasons()) {
    std::printf("[ measured ] %s: verdict reason: %s\n", label, c.message.c_str());
  }
}

TEST(RealPhotographs, OpenCvSampleViewsFitBetterThanOpenCvsOwnPipeline) {
  if (SampleViews().empty())
    GTEST_SKIP() << "opencv-doc is not installed (no " << kSampleDir << "/left*.jpg)";
  const SampleData& s = Samples();
  const CalibrationData& data = s.ours;
  ASSERT_EQ(data.views.size(), 13u);

  ThreadPool pool(2);
  const CalibrationResult ours = Calibrate(data, CalibrationOptions{}, &pool);
  ASSERT_TRUE(ours.usable) << ours.error;
  cv::Mat k, dist;
  std::vector<cv::Mat> rvecs, tvecs;
  const double opencv_rms =
      cv::calibrateCamera(s.cv_object, s.cv_image, cv::Size(640, 480), k, dist, rvecs, tvecs);
  std::printf(
      "[ measured ] %zu views: ours (DetectBoard + hybrid) RMS %.4f px, fx %.2f fy %.2f "
      "cx %.2f cy %.2f; OpenCV (findChessboardCorners + cornerSubPix 11x11 + "
      "calibrateCamera, %zu views) RMS %.4f px, fx %.2f fy %.2f cx %.2f cy %.2f\n",
      data.views.size(), ours.rms_px, ours.intrinsics.fx_px, ours.intrinsics.fy_px,
      ours.intrinsics.cx_px, ours.intrinsics.cy_px, s.cv_image.size(), opencv_rms,
      k.at<double>(0, 0), k.at<double>(1, 1), k.at<double>(0, 2), k.at<double>(1, 2));
  PrintViews("ours", ours);
  // With our corners no view fits much worse than the others (0.13-0.21 px) and nothing is
  // an outlier: the "one view fits several times worse" is a property of OpenCV's
  // corners (next test), not of the photographs.
  EXPECT_TRUE(ours.outliers.ok) << ours.outliers.error;
  EXPECT_TRUE(ours.outliers.views.empty());
  EXPECT_TRUE(ours.outliers.corners.empty());
  EXPECT_LT(ours.rms_px, 0.25);
  EXPECT_LT(ours.rms_px, opencv_rms);
  // The two pipelines agree on the camera to a few pixels.
  EXPECT_NEAR(ours.intrinsics.fx_px, k.at<double>(0, 0), 5.0);
  EXPECT_NEAR(ours.intrinsics.cx_px, k.at<double>(0, 2), 5.0);
}

TEST(RealPhotographs, OpenCvsCornersThroughOurOutlierHandling) {
  if (SampleViews().empty())
    GTEST_SKIP() << "opencv-doc is not installed (no " << kSampleDir << "/left*.jpg)";
  const SampleData& s = Samples();
  ASSERT_EQ(s.opencv.views.size(), 13u);
  ThreadPool pool(2);
  CalibrationOptions off;
  off.outliers.enabled = false;
  off.fixing.enabled = false;
  const CalibrationResult raw = Calibrate(s.opencv, off, &pool);
  ASSERT_TRUE(raw.usable) << raw.error;
  PrintViews("opencv corners, no outlier handling", raw);
  const CalibrationResult r = Calibrate(s.opencv, CalibrationOptions{}, &pool);
  ASSERT_TRUE(r.usable) << r.error;
  PrintViews("opencv corners, outlier handling", r);
  // With OpenCV's corners one view, left02, fits several times worse than the others...
  std::vector<double> rms;
  int worst = 0;
  for (int i = 0; i < static_cast<int>(raw.views.size()); ++i) {
    rms.push_back(raw.views[i].rms_px);
    if (raw.views[i].rms_px > raw.views[worst].rms_px) worst = i;
  }
  std::nth_element(rms.begin(), rms.begin() + rms.size() / 2, rms.end());
  const double median = rms[rms.size() / 2];
  EXPECT_EQ(raw.views[worst].name, "left02.jpg");
  EXPECT_GT(raw.views[worst].rms_px, 4.0 * median);
  // ... because of a few of its corners (one board column that cornerSubPix's 11x11 window
  // pulled off by 2-6 px), not the whole view: they are rejected as corners, left02 is the
  // view that loses the most, and the view itself then fits like the others.
  ASSERT_TRUE(r.outliers.ok) << r.outliers.error;
  EXPECT_TRUE(r.outliers.views.empty());
  std::map<std::string, int> lost;
  for (const auto& c : r.outliers.corners) ++lost[c.image];
  int most = 0;
  std::string most_name;
  for (const auto& [name, n] : lost) {
    if (n > most) most = n, most_name = name;
  }
  EXPECT_EQ(most_name, "left02.jpg");
  EXPECT_GE(most, 5);
  EXPECT_LT(r.views[worst].rms_px, 1.5 * median);
  // The fit without them improves, to within the 0.25 px (OpenCV: 0.41 px).
  EXPECT_LE(r.rms_px, 0.25);
  EXPECT_LT(r.rms_px, 0.5 * raw.rms_px);
  EXPECT_LE(r.outliers.CornerFraction(), 0.03);
}

}  // namespace
}  // namespace calibd
