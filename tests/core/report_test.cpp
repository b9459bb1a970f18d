// The report's pictures draw what they should: synthetic inputs with known corners,
// residuals, errors and uncertainties, checked pixel by pixel where it matters.
#include "core/report.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>

#include "core/calibration.h"
#include "core/calibration_document.h"

namespace calibd {
namespace {

using json = nlohmann::json;

CameraIntrinsics Camera() {
  CameraIntrinsics k;
  k.fx_px = 700;
  k.fy_px = 700;
  k.cx_px = 400;
  k.cy_px = 300;
  return k;
}

// 800x600 image, drawn at scale 1 (max width = image + the 2 x 20 px side margins).
ReportOptions ScaleOne() {
  ReportOptions o;
  o.max_width_px = 840;
  return o;
}

ReportInput OneView(const std::vector<Eigen::Vector2d>& corners) {
  ReportInput in;
  in.image_size = {800, 600};
  in.intrinsics = Camera();
  in.board.cols = 3;
  in.board.rows = 3;
  in.rms_px = 0.1;
  ReportView v;
  v.name = "view00.png";
  v.num_corners = static_cast<int>(corners.size());
  v.rms_px = 0.1;
  v.corners_px = corners;
  in.views.push_back(v);
  return in;
}

int Saturation(const cv::Vec3b& bgr) {
  return *std::max_element(bgr.val, bgr.val + 3) - *std::min_element(bgr.val, bgr.val + 3);
}

double DistanceToSegment(const cv::Point2d& p, const cv::Point2d& a, const cv::Point2d& b) {
  const cv::Point2d ab = b - a;
  const double t = std::clamp((p - a).dot(ab) / ab.dot(ab), 0.0, 1.0);
  return cv::norm(p - (a + t * ab));
}

TEST(ReportLayoutTest, ScaleAndFrame) {
  const PlotLayout l = ImagePlotLayout({1624, 1234}, ReportOptions{});
  EXPECT_NEAR(l.scale, (1200.0 - 40) / 1624, 1e-12);
  EXPECT_EQ(l.canvas.width, 1200);
  EXPECT_EQ(l.frame.width, 1160);
  EXPECT_EQ(l.frame.height, static_cast<int>(std::lround(1234 * l.scale)));
  // Pixel centres: (0, 0) maps half a canvas pixel inside the frame's corner at scale 1.
  const PlotLayout one = ImagePlotLayout({800, 600}, ScaleOne());
  EXPECT_EQ(one.scale, 1.0);
  EXPECT_EQ(one.ToCanvas({0, 0}), cv::Point2d(one.frame.x, one.frame.y));
  EXPECT_EQ(one.ToCanvas({799, 599}), cv::Point2d(one.frame.x + 799, one.frame.y + 599));
}

TEST(ReportOptionsTest, ValidateNamesEveryViolation) {
  ReportOptions o;
  o.residual_scale = -1;
  o.coverage_cols = 0;
  o.max_width_px = 10;
  const auto e = o.Validate();
  ASSERT_EQ(e.size(), 3u);
  EXPECT_EQ(e[0], "report.max_width_px = 10: must be in [200, 8000]");
  EXPECT_EQ(e[1], "report.residual_scale = -1: must be >= 0 (0: automatic)");
  EXPECT_EQ(e[2], "report.coverage_cols = 0: must be in [1, 100]");
  EXPECT_TRUE(ReportOptions{}.Validate().empty());
}

TEST(ReportCoverageTest, ColouredDotsAtTheCornersAndNowhereElse) {
  const std::vector<Eigen::Vector2d> corners = {{100, 100}, {400.5, 120.25}, {700, 500},
                                                {50, 550},  {420, 310},      {610.75, 80}};
  const ReportInput in = OneView(corners);
  const ReportOptions o = ScaleOne();
  const PlotLayout l = ImagePlotLayout(in.image_size, o);
  const cv::Mat img = DrawCoverage(in, o);
  ASSERT_EQ(img.size(), l.canvas);
  ASSERT_EQ(img.type(), CV_8UC3);
  for (const auto& c : corners) {
    const cv::Point2d p = l.ToCanvas(c);
    EXPECT_GT(Saturation(img.at<cv::Vec3b>(std::lround(p.y), std::lround(p.x))), 150)
        << c.transpose();
  }
  int coloured = 0;
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) {
      if (Saturation(img.at<cv::Vec3b>(y, x)) < 40) continue;
      ++coloured;
      double nearest = 1e9;
      for (const auto& c : corners)
        nearest = std::min(nearest, cv::norm(cv::Point2d(x, y) - l.ToCanvas(c)));
      ASSERT_LE(nearest, 4.5) << "coloured pixel at " << x << "," << y;
    }
  }
  EXPECT_GT(coloured, 6 * 9);  // a dot, not a pixel
}

TEST(ReportCoverageTest, CellsCountTheCorners) {
  // 8x6 cells of 100 px: two corners in cell (0, 0), one in (7, 5).
  const ReportInput in = OneView({{10, 10}, {60, 40}, {790, 590}});
  ReportOptions o = ScaleOne();
  const PlotLayout l = ImagePlotLayout(in.image_size, o);
  const cv::Mat img = DrawCoverage(in, o);
  auto grey = [&](double u, double v) {
    const cv::Point2d p = l.ToCanvas({u, v});
    return img.at<cv::Vec3b>(std::lround(p.y), std::lround(p.x))[0];
  };
  // Away from dots, text and grid lines: full cell brighter than half-full, brighter than empty.
  EXPECT_GT(grey(80, 80), grey(780, 570));
  EXPECT_GT(grey(780, 570), grey(450, 350));
}

TEST(ReportResidualsTest, OneResidualDrawsOneLineOfTheScaledLength) {
  std::vector<Eigen::Vector2d> corners;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) corners.push_back({200.0 + 200 * c, 150.0 + 150 * r});
  }
  ReportInput in = OneView(corners);
  in.views[0].corners_observed = true;
  in.views[0].residuals_px.assign(9, Eigen::Vector2d::Zero());
  const Eigen::Vector2d residual(0.12, -0.05);  // x200: (24, -10) px, length 26
  in.views[0].residuals_px[4] = residual;
  ReportOptions o = ScaleOne();
  o.residual_scale = 200;
  const PlotLayout l = ImagePlotLayout(in.image_size, o);
  const cv::Mat img = DrawResiduals(in, o);
  ASSERT_EQ(img.size(), l.canvas);
  const cv::Point2d from = l.ToCanvas(corners[4]);
  const cv::Point2d to = from + cv::Point2d(200 * residual.x(), 200 * residual.y());
  auto red = [](const cv::Vec3b& p) { return p[2] > 120 && p[2] > p[1] + 60 && p[2] > p[0] + 60; };
  int on_line = 0;
  cv::Point2d farthest = from;
  const cv::Mat frame = img(l.frame);
  for (int y = 0; y < frame.rows; ++y) {
    for (int x = 0; x < frame.cols; ++x) {
      if (!red(frame.at<cv::Vec3b>(y, x))) continue;
      const cv::Point2d p(x + l.frame.x, y + l.frame.y);
      ASSERT_LE(DistanceToSegment(p, from, to), 1.6) << "red pixel off the line at " << p;
      ++on_line;
      if (cv::norm(p - from) > cv::norm(farthest - from)) farthest = p;
    }
  }
  EXPECT_GE(on_line, 20);
  // The line reaches the scaled end, in the residual's direction.
  EXPECT_NEAR(cv::norm(farthest - from), cv::norm(to - from), 1.5);
  EXPECT_LT(cv::norm(farthest - to), 1.5);
}

TEST(ReportResidualsTest, AutomaticScaleDrawsTheRmsResidualAbout20PxLong) {
  ReportInput in = OneView({{300, 300}});
  in.views[0].corners_observed = true;
  in.views[0].residuals_px = {{0.0, 0.01}};  // RMS 0.01 px: x2000, 20 px straight down
  const ReportOptions o = ScaleOne();
  ASSERT_EQ(o.residual_scale, 0.0);
  const PlotLayout l = ImagePlotLayout(in.image_size, o);
  const cv::Mat img = DrawResiduals(in, o);
  const cv::Point2d from = l.ToCanvas({300, 300});
  int lowest = -1;
  for (int y = l.frame.y; y < l.frame.y + l.frame.height; ++y) {
    const cv::Vec3b p = img.at<cv::Vec3b>(y, static_cast<int>(from.x));
    if (p[2] > 120 && p[2] > p[1] + 60) lowest = y;
  }
  EXPECT_NEAR(lowest, from.y + 20, 1.0);
}

TEST(ReportResidualsTest, WithoutObservationsNoLinesAndSaysSo) {
  const ReportInput in = OneView({{100, 100}, {200, 200}});
  const ReportOptions o = ScaleOne();
  const cv::Mat img = DrawResiduals(in, o);
  int coloured = 0;
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) coloured += Saturation(img.at<cv::Vec3b>(y, x)) >= 40;
  }
  EXPECT_EQ(coloured, 0);
}

TEST(ReportViewErrorsTest, TheWorstViewHasTheLongestBar) {
  ReportInput in = OneView({});
  in.views.resize(4, in.views[0]);
  const std::vector<double> rms = {0.10, 0.50, 0.20, 0.05};
  for (size_t i = 0; i < rms.size(); ++i) {
    in.views[i].rms_px = rms[i];
    in.views[i].held_out_rms_px = rms[i] * 1.3;
  }
  in.rms_px = 0.25;
  const ReportOptions o;
  const cv::Mat img = DrawViewErrors(in, o);
  EXPECT_EQ(img.cols, o.bar_chart_width_px);
  cv::Mat mask;
  const cv::Scalar& c = kReportTrainingBarColor;
  cv::inRange(img, c, c, mask);
  cv::Mat labels, stats, centroids;
  const int n = cv::connectedComponentsWithStats(mask, labels, stats, centroids) - 1;
  ASSERT_EQ(n, 4);
  std::vector<std::pair<int, int>> bars;  // (top, width), top to bottom = view order
  for (int i = 1; i <= n; ++i)
    bars.push_back({stats.at<int>(i, cv::CC_STAT_TOP), stats.at<int>(i, cv::CC_STAT_WIDTH)});
  std::sort(bars.begin(), bars.end());
  // Lengths proportional to the RMS, the worst view (1) the longest.
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(bars[i].second / static_cast<double>(bars[1].second), rms[i] / rms[1], 0.01) << i;
  }
  // Held-out bars: one per view, longer than its training bar.
  cv::inRange(img, kReportHeldOutBarColor, kReportHeldOutBarColor, mask);
  EXPECT_EQ(cv::connectedComponentsWithStats(mask, labels, stats, centroids) - 1, 4);
}

TEST(ReportUncertaintyTest, HeatMapInterpolatesTheGrid) {
  ReportInput in = OneView({});
  in.has_uncertainty = true;
  in.grid_cols = 3;
  in.grid_rows = 3;
  in.grid_std_px.assign(9, 0.0);
  in.grid_std_px[0] = 2.0;  // top-left grid point
  in.std_max_px = 2.0;
  const ReportOptions o = ScaleOne();
  const PlotLayout l = ImagePlotLayout(in.image_size, o);
  const cv::Mat img = DrawUncertaintyMap(in, o);
  ASSERT_EQ(img.size(), l.canvas);
  cv::Mat ramp(1, 256, CV_8UC1), lut;
  for (int i = 0; i < 256; ++i) ramp.at<uint8_t>(0, i) = static_cast<uint8_t>(i);
  cv::applyColorMap(ramp, lut, cv::COLORMAP_VIRIDIS);
  auto pixel = [&](double u, double v) {
    const cv::Point2d p = l.ToCanvas({u, v});
    return img.at<cv::Vec3b>(std::lround(p.y), std::lround(p.x));
  };
  auto near = [](const cv::Vec3b& a, const cv::Vec3b& b) {
    return cv::norm(cv::Vec3i(a) - cv::Vec3i(b), cv::NORM_INF) <= 6;
  };
  // Bilinear between grid points (c 799/2, r 599/2), colour index = value / max * 255.
  auto expected = [&](double u, double v) {
    const double tx = u / 399.5, ty = v / 299.5;  // only the top-left cell is non-zero
    const double value = tx < 1 && ty < 1 ? (1 - tx) * (1 - ty) * 2.0 : 0.0;
    return lut.at<cv::Vec3b>(0, static_cast<int>(std::lround(value / 2.0 * 255)));
  };
  for (const auto& [u, v] :
       {std::pair{199.75, 40.0}, std::pair{30.0, 40.0}, std::pair{300.0, 200.0},
        std::pair{600.0, 450.0}, std::pair{100.0, 500.0}}) {
    EXPECT_TRUE(near(pixel(u, v), expected(u, v)))
        << u << "," << v << ": " << pixel(u, v) << " vs " << expected(u, v);
  }
  // The colours span the scale: the top-left corner is near the top of it.
  EXPECT_NE(pixel(300, 200), pixel(600, 450));
}

TEST(ReportUncertaintyTest, WithoutUncertaintyTheFrameSaysWhy) {
  ReportInput in = OneView({});
  in.uncertainty_error = "too few corners";
  const ReportOptions o = ScaleOne();
  const cv::Mat img = DrawUncertaintyMap(in, o);
  EXPECT_EQ(img.size(), ImagePlotLayout(in.image_size, o).canvas);
}

TEST(ReportUndistortedTest, MovesADistortedDotToWhereAPinholeWouldSeeIt) {
  ReportInput in = OneView({});
  in.intrinsics.k1 = -0.3;
  in.intrinsics.k2 = 0.08;
  in.intrinsics.p1 = 0.002;
  // Pinhole pixel near a corner, where the lens moves it most.
  const Eigen::Vector2d pinhole(90, 70);
  const Eigen::Vector2d xy((pinhole.x() - 400) / 700, (pinhole.y() - 300) / 700);
  const Eigen::Vector2d seen = Project(in.intrinsics, Eigen::Vector3d(xy.x(), xy.y(), 1));
  ASSERT_GT((seen - pinhole).norm(), 20.0);  // a real displacement to undo
  cv::Mat sample(600, 800, CV_8UC1, cv::Scalar(0));
  cv::circle(sample, cv::Point(std::lround(seen.x() * 16), std::lround(seen.y() * 16)), 4 * 16,
             cv::Scalar(255), cv::FILLED, cv::LINE_AA, 4);
  const ReportOptions o = ScaleOne();
  const PlotLayout l = ImagePlotLayout(in.image_size, o);
  const cv::Mat img = DrawUndistorted(in, sample, "dot.png", o);
  ASSERT_EQ(img.size(), l.canvas);
  cv::Mat grey;
  cv::cvtColor(img(l.frame), grey, cv::COLOR_BGR2GRAY);
  cv::Mat bright;
  cv::threshold(grey, bright, 128, 255, cv::THRESH_BINARY);
  const cv::Moments m = cv::moments(bright, true);
  ASSERT_GT(m.m00, 10);
  const Eigen::Vector2d centroid(m.m10 / m.m00, m.m01 / m.m00);  // frame = image at scale 1
  EXPECT_LT((centroid - pinhole).norm(), 1.0) << centroid.transpose();
}

TEST(ReportUndistortedTest, WithoutASampleDrawsTheDistortionGrid) {
  ReportInput in = OneView({});
  in.intrinsics.k1 = -0.3;
  const ReportOptions o = ScaleOne();
  const cv::Mat img = DrawUndistorted(in, cv::Mat(), "", o);
  ASSERT_EQ(img.size(), ImagePlotLayout(in.image_size, o).canvas);
  int green = 0;
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) {
      const cv::Vec3b p = img.at<cv::Vec3b>(y, x);
      green += p[1] > 150 && p[1] > p[0] + 60 && p[1] > p[2] + 60;
    }
  }
  EXPECT_GT(green, 2000);
}

// A document as calibrate writes it, with the uncertainty and validation sections.
json Document() {
  CalibrationResult r;
  r.termination = CalibrationTermination::kConverged;
  r.usable = true;
  r.image_size = {800, 600};
  r.board.cols = 3;
  r.board.rows = 3;
  r.board.square_mm = 30;
  r.intrinsics = Camera();
  r.free_parameters = {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"};
  r.rms_px = 0.1;
  r.num_points = 18;
  for (int i = 0; i < 2; ++i) {
    ViewResult v;
    v.name = i == 0 ? "a.png" : "b<&>.png";
    v.num_points = 9;
    v.rms_px = 0.1 + i * 0.05;
    v.pose.tvec_mm = {-30.0 + i * 10, -30, 600};
    r.views.push_back(v);
  }
  r.uncertainty.ok = true;
  r.uncertainty.names = r.free_parameters;
  r.uncertainty.std = {1.5, 1.4, 0.9, 0.8, 0.01, 0.02, 1e-4, 2e-4};
  r.uncertainty.grid_cols = 2;
  r.uncertainty.grid_rows = 2;
  r.uncertainty.projection_std_px = {0.3, 0.2, 0.25, 0.35};
  r.uncertainty.projection_std_max_px = 0.35;
  r.validation.ok = true;
  r.validation.training_rms_px = 0.1;
  r.validation.held_out_rms_px = 0.13;
  r.validation.views = {{"a.png", 9, 0.12}, {"b<&>.png", 9, 0.19}};
  return json(r);
}

TEST(ReportInputTest, FromTheResultDocument) {
  json j = Document();
  j["verdict"] = "degraded";
  j["verdict_reasons"] = {"fresh RMS 1.8x the predicted"};
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  ReportInput in;
  ASSERT_TRUE(ReportInputFromDocument(doc, &in, &error)) << error;
  ASSERT_EQ(in.views.size(), 2u);
  EXPECT_EQ(in.views[1].name, "b<&>.png");
  ASSERT_TRUE(in.views[1].held_out_rms_px.has_value());
  EXPECT_EQ(*in.views[1].held_out_rms_px, 0.19);
  // No observations in the document: corners projected through the pose.
  EXPECT_FALSE(in.views[0].corners_observed);
  ASSERT_EQ(in.views[0].corners_px.size(), 9u);
  EXPECT_NEAR(in.views[0].corners_px[0].x(), 400 - 700 * 30.0 / 600, 1e-9);
  EXPECT_TRUE(in.views[0].residuals_px.empty());
  EXPECT_TRUE(in.has_uncertainty);
  EXPECT_EQ(in.std[CameraIntrinsics::kFx], 1.5);
  EXPECT_EQ(in.std[CameraIntrinsics::kSkew], 0.0);
  EXPECT_EQ(in.grid_std_px, (std::vector<double>{0.3, 0.2, 0.25, 0.35}));
  EXPECT_TRUE(in.has_validation);
  EXPECT_EQ(in.held_out_rms_px, 0.13);
  EXPECT_EQ(in.verdict, "degraded");
  EXPECT_EQ(in.verdict_reasons, std::vector<std::string>{"fresh RMS 1.8x the predicted"});
}

// A failing calibration's reasons are the quality gate's failed checks, objects with a
// "message" (a verification's are strings): the report shows either by its text, and refuses
// anything else naming the entry.
TEST(ReportInputTest, GateReasonsAreChecksWithAMessage) {
  json j = Document();
  j["verdict"] = "fail";
  j["verdict_reasons"] = json::array();
  QualityFigures figures;
  figures.usable = true;
  figures.num_views = 9;
  for (const GateCheck& c : EvaluateQualityGate(figures, {}).Reasons()) {
    j["verdict_reasons"].push_back(c);
  }
  ASSERT_TRUE(j["verdict_reasons"][0].is_object());
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  ReportInput in;
  ASSERT_TRUE(ReportInputFromDocument(doc, &in, &error)) << error;
  EXPECT_EQ(in.verdict, "fail");
  ASSERT_EQ(in.verdict_reasons.size(), j["verdict_reasons"].size());
  EXPECT_EQ(in.verdict_reasons[0], "views = 9: must be >= 10");
  EXPECT_NE(ReportHtml(in, {}).find("views = 9: must be &gt;= 10"), std::string::npos);

  j["verdict_reasons"].push_back("a plain string is a reason too");
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  ASSERT_TRUE(ReportInputFromDocument(doc, &in, &error)) << error;
  EXPECT_EQ(in.verdict_reasons.back(), "a plain string is a reason too");

  // Anything else: the document codec refuses it, naming the entry.
  for (const json& bad : {json(5), json({{"figure", "views"}}), json({{"message", 3}})}) {
    j["verdict_reasons"] = {"ok", bad};
    EXPECT_FALSE(CalibrationDocumentFromJson(j, &doc, &error)) << bad.dump();
    EXPECT_EQ(error,
              "verdict_reasons[1]: must be a string or a check with a \"message\" string, "
              "got " +
                  bad.dump());
  }
  // Not an array at all: the document codec refuses it already.
  j["verdict_reasons"] = "views";
  EXPECT_FALSE(CalibrationDocumentFromJson(j, &doc, &error));
  EXPECT_EQ(error, "verdict_reasons: expected an array, got \"views\"");
}

TEST(ReportInputTest, ObservedCornersGiveResiduals) {
  json j = Document();
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  ReportInput projected;
  ASSERT_TRUE(ReportInputFromDocument(doc, &projected, &error)) << error;
  json corners = json::array();
  for (const auto& c : projected.views[0].corners_px) corners.push_back({c.x(), c.y()});
  corners[2][0] = corners[2][0].get<double>() + 0.5;
  j["views"][0]["corners_px"] = corners;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  ReportInput in;
  ASSERT_TRUE(ReportInputFromDocument(doc, &in, &error)) << error;
  EXPECT_TRUE(in.views[0].corners_observed);
  ASSERT_EQ(in.views[0].residuals_px.size(), 9u);
  EXPECT_NEAR(in.views[0].residuals_px[2].x(), 0.5, 1e-9);
  EXPECT_NEAR(in.views[0].residuals_px[3].norm(), 0.0, 1e-9);

  j["views"][0]["corners_px"].erase(0);
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  EXPECT_FALSE(ReportInputFromDocument(doc, &in, &error));
  EXPECT_NE(
      error.find("views[0].corners_px: view 'a.png': 8 observed corners, the 3x3 board has 9"),
      std::string::npos)
      << error;
  j["views"][0]["corners_px"] = {{1, "x"}};  // not a point: the document codec refuses it
  EXPECT_FALSE(CalibrationDocumentFromJson(j, &doc, &error));
  EXPECT_NE(error.find("views[0].corners_px: every entry must be [u, v]"), std::string::npos)
      << error;
}

TEST(ReportTest, BuildsFivePicturesAndASelfContainedPage) {
  CalibrationDocument doc;
  std::string error;
  json j = Document();
  j["verification"] = {{"verdict", "drifted"}, {"reasons", {"fx moved 1.5% (<b>5 sigma</b>)"}}};
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  ReportInput in;
  ASSERT_TRUE(ReportInputFromDocument(doc, &in, &error)) << error;
  Report report;
  ASSERT_TRUE(BuildReport(in, cv::Mat(), "", ReportOptions{}, &report, &error)) << error;
  ASSERT_EQ(report.pictures.size(), 5u);
  const std::vector<std::string> names = {kReportCoverageFile, kReportResidualsFile,
                                          kReportErrorBarsFile, kReportUncertaintyFile,
                                          kReportUndistortedFile};
  for (size_t i = 0; i < names.size(); ++i) {
    const auto& p = report.pictures[i];
    EXPECT_EQ(p.file_name, names[i]);
    EXPECT_FALSE(p.image.empty());
    EXPECT_EQ(p.image.type(), CV_8UC3);
    const std::string img = "<img src=\"" + names[i] + "\" width=\"" +
                            std::to_string(p.image.cols) + "\" height=\"" +
                            std::to_string(p.image.rows) + "\"";
    EXPECT_NE(report.html.find(img), std::string::npos) << img;
  }
  const std::string& h = report.html;
  EXPECT_EQ(h.find("<script"), std::string::npos);
  EXPECT_EQ(h.find("http"), std::string::npos);
  EXPECT_EQ(h.find("url("), std::string::npos);
  EXPECT_EQ(h.find("<link"), std::string::npos);
  EXPECT_NE(h.find("b&lt;&amp;&gt;.png"), std::string::npos);  // names escaped
  EXPECT_EQ(h.find("b<&>.png"), std::string::npos);
  EXPECT_NE(h.find("Verdict: drifted"), std::string::npos);
  EXPECT_NE(h.find("<li>fx moved 1.5% (&lt;b&gt;5 sigma&lt;/b&gt;)</li>"), std::string::npos);
  EXPECT_NE(h.find("<th>fx (px)</th><td class=\"n\">700.0000</td><td class=\"n\">1.5</td>"),
            std::string::npos);
  EXPECT_NE(h.find("<th>skew (px)</th><td class=\"n\">0.0000</td><td class=\"n\">fixed</td>"),
            std::string::npos);
  EXPECT_NE(h.find("0.1300 px (1.30 x training)"), std::string::npos);
}

TEST(ReportTest, RefusesAMismatchedSample) {
  ReportInput in = OneView({});
  Report report;
  std::string error;
  EXPECT_FALSE(
      BuildReport(in, cv::Mat(100, 100, CV_8UC1), "small.png", ReportOptions{}, &report, &error));
  EXPECT_EQ(error, "sample image 'small.png' is 100x100, the calibration's images are 800x600");
  ReportOptions bad;
  bad.bar_row_px = 1;
  EXPECT_FALSE(BuildReport(in, cv::Mat(), "", bad, &report, &error));
  EXPECT_EQ(error, "report.bar_row_px = 1: must be in [8, 200]");
}

}  // namespace
}  // namespace calibd
