#include "core/charuco_detector.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>

#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// A view of the set: the pose, the hand over the board (if any), the image.
struct View {
  Pose pose;
  std::vector<Occluder> occluders;
  cv::Mat image;
};

Eigen::Matrix3d Rotation(double tilt_deg, double tilt_dir_deg, double roll_deg) {
  return TiltRotation(tilt_deg, tilt_dir_deg, roll_deg);
}

Eigen::Vector3d BoardCentre(const CharucoBoardSpec& b) { return CharucoBoardCentre(b); }

// The seed's camera and the default 12x9 board (30 mm squares, 22 mm markers, DICT_5X5_1000):
// 20 views, the board centre aimed at the image centre, its edges and its corners, and beyond
// them, so that most views run partly out of the image; 450..900 mm, tilts up to 40 deg.
struct Set {
  CameraIntrinsics camera = MantaG201Camera();
  ImageSize size = MantaG201ImageSize();
  CharucoBoardSpec board;
  std::vector<View> views;
  Set() {
    const std::vector<Pose> poses = PartialCharucoPoses(camera, size, board);
    for (size_t k = 0; k < poses.size(); ++k) {
      View v;
      v.pose = poses[k];
      RenderOptions render;
      render.seed = ViewRenderSeed(16, static_cast<int>(k));
      v.image = RenderCharucoView(camera, size, board, v.pose, render);
      views.push_back(std::move(v));
    }
  }
};

const Set& GetSet() {
  static const Set set;
  return set;
}

bool InsideImage(const Eigen::Vector2d& p, const ImageSize& size, double margin) {
  return p.x() >= margin && p.y() >= margin && p.x() <= size.width - 1 - margin &&
         p.y() <= size.height - 1 - margin;
}

bool InsidePolygon(const std::vector<Eigen::Vector2d>& poly, const Eigen::Vector2d& p) {
  bool inside = false;
  for (size_t i = 0, j = poly.size() - 1; i < poly.size(); j = i++) {
    if ((poly[i].y() > p.y()) != (poly[j].y() > p.y()) &&
        p.x() < (poly[j].x() - poly[i].x()) * (p.y() - poly[i].y()) / (poly[j].y() - poly[i].y()) +
                    poly[i].x()) {
      inside = !inside;
    }
  }
  return inside;
}

// Distance from p to a convex polygon's outline (0 when inside).
double DistanceToPolygon(const std::vector<Eigen::Vector2d>& poly, const Eigen::Vector2d& p) {
  if (InsidePolygon(poly, p)) return 0.0;
  double best = 1e300;
  for (size_t i = 0; i < poly.size(); ++i) {
    const Eigen::Vector2d a = poly[i], b = poly[(i + 1) % poly.size()];
    const double t = std::clamp((p - a).dot(b - a) / (b - a).squaredNorm(), 0.0, 1.0);
    best = std::min(best, (a + t * (b - a) - p).norm());
  }
  return best;
}

// A corner the detector must find: its refiner window (12 px) inside the image and clear of
// the occluders, and at least one of its two markers wholly inside the image (5 px) and
// clear of the occluders (a marker cut by the image border or a hand cannot be decoded).
bool Visible(const Set& set, const View& view, int id) {
  const std::vector<Eigen::Vector2d> truth = TrueCharucoCorners(set.camera, set.board, view.pose);
  if (!InsideImage(truth[id], set.size, 12.0)) return false;
  for (const Occluder& o : view.occluders) {
    if (DistanceToPolygon(o.polygon_px, truth[id]) < 12.0) return false;
  }
  for (const int m : set.board.MarkersAtCorner(id)) {
    bool ok = true;
    // The marker's outline, sampled, plus its centre.
    const auto c = set.board.MarkerCornersInBoard(m);
    for (int e = 0; e < 4 && ok; ++e) {
      for (int t = 0; t <= 8 && ok; ++t) {
        const Eigen::Vector2d b = c[e] + (c[(e + 1) % 4] - c[e]) * (t / 8.0);
        const Eigen::Vector2d px =
            ProjectBoardPoint(set.camera, view.pose, Eigen::Vector3d(b.x(), b.y(), 0.0));
        if (!InsideImage(px, set.size, 5.0)) ok = false;
        for (const Occluder& o : view.occluders) {
          if (DistanceToPolygon(o.polygon_px, px) < 3.0) ok = false;
        }
      }
    }
    if (ok) return true;
  }
  return false;
}

int NumInImage(const Set& set, const View& view) {
  int n = 0;
  for (const Eigen::Vector2d& p : TrueCharucoCorners(set.camera, set.board, view.pose)) {
    n += InsideImage(p, set.size, 0.0);
  }
  return n;
}

TEST(CharucoDetector, FindsEveryVisibleCornerWithItsIdInPartialViews) {
  const Set& set = GetSet();
  int num_partial = 0, num_visible = 0, num_found = 0;
  for (size_t k = 0; k < set.views.size(); ++k) {
    const View& view = set.views[k];
    const int in_image = NumInImage(set, view);
    num_partial += in_image < set.board.NumCorners();
    const CharucoDetection d = DetectCharuco(view.image, set.board);
    ASSERT_TRUE(d.found) << "view " << k << ": " << d.BriefReport();
    const std::vector<Eigen::Vector2d> truth = TrueCharucoCorners(set.camera, set.board, view.pose);
    std::vector<bool> found(set.board.NumCorners(), false);
    for (const CharucoCorner& c : d.corners) {
      ASSERT_GE(c.id, 0);
      ASSERT_LT(c.id, set.board.NumCorners());
      EXPECT_FALSE(found[c.id]) << "view " << k << ": corner " << c.id << " twice";
      found[c.id] = true;
      // The right id: the corner is where that id's corner truly is.
      EXPECT_LT((c.px - truth[c.id]).norm(), 0.2) << "view " << k << " corner " << c.id;
    }
    int visible = 0, visible_found = 0;
    for (int id = 0; id < set.board.NumCorners(); ++id) {
      if (!Visible(set, view, id)) continue;
      ++visible;
      visible_found += found[id];
      EXPECT_TRUE(found[id]) << "view " << k << ": visible corner " << id << " not found ("
                             << d.BriefReport() << ")";
    }
    std::printf("view %2zu: %2d of 88 corners in the image, %2d visible, %2zu found (%d visible)\n",
                k, in_image, visible, d.corners.size(), visible_found);
    num_visible += visible;
    num_found += visible_found;
  }
  std::printf("%d of %zu views partly outside the image; %d of %d visible corners found\n",
              num_partial, set.views.size(), num_found, num_visible);
  EXPECT_GT(num_partial, static_cast<int>(set.views.size()) / 2);
}

TEST(CharucoDetector, CornerBiasIsUnderTwoHundredthsOfAPixel) {
  const Set& set = GetSet();
  Eigen::Vector2d sum = Eigen::Vector2d::Zero(), sum2 = Eigen::Vector2d::Zero();
  int n = 0;
  for (const View& view : set.views) {
    const CharucoDetection d = DetectCharuco(view.image, set.board);
    const std::vector<Eigen::Vector2d> truth = TrueCharucoCorners(set.camera, set.board, view.pose);
    for (const CharucoCorner& c : d.corners) {
      const Eigen::Vector2d e = c.px - truth[c.id];
      sum += e;
      sum2 += e.cwiseProduct(e);
      ++n;
    }
  }
  ASSERT_GT(n, 500);
  const Eigen::Vector2d bias = sum / n;
  const Eigen::Vector2d spread = (sum2 / n - bias.cwiseProduct(bias)).cwiseSqrt();
  std::printf("%d corners: bias (%+.4f, %+.4f) px, spread (std) (%.4f, %.4f) px, RMS %.4f px\n", n,
              bias.x(), bias.y(), spread.x(), spread.y(), std::sqrt((sum2.x() + sum2.y()) / n));
  EXPECT_LT(std::abs(bias.x()), 0.02);
  EXPECT_LT(std::abs(bias.y()), 0.02);
}

TEST(CharucoDetector, AHandOverAThirdOfTheBoardLeavesItsVisibleCorners) {
  const Set& set = GetSet();
  // A fronto-parallel view of the whole board, then a dark hand (a convex polygon) over its
  // left third.
  View view;
  view.pose = PoseAimedAt(set.camera, BoardCentre(set.board),
                          Eigen::Vector2d(set.size.width / 2.0, set.size.height / 2.0), 650.0,
                          Rotation(15.0, 30.0, 5.0));
  const std::vector<Eigen::Vector2d> truth = TrueCharucoCorners(set.camera, set.board, view.pose);
  double u_min = 1e300, u_max = -1e300;
  for (const Eigen::Vector2d& p : truth) {
    u_min = std::min(u_min, p.x());
    u_max = std::max(u_max, p.x());
  }
  const double third = u_min + (u_max - u_min) / 3.0;
  view.occluders.push_back(
      {{{u_min - 200.0, -50.0}, {third + 40.0, 150.0}, {third - 30.0, 1300.0}, {u_min - 250, 1300}},
       40.0});
  RenderOptions render;
  render.seed = 77;
  view.image =
      RenderCharucoView(set.camera, set.size, set.board, view.pose, render, view.occluders);
  const CharucoDetection d = DetectCharuco(view.image, set.board);
  ASSERT_TRUE(d.found) << d.BriefReport();
  int covered = 0, visible = 0;
  std::vector<bool> found(set.board.NumCorners(), false);
  for (const CharucoCorner& c : d.corners) {
    found[c.id] = true;
    EXPECT_LT((c.px - truth[c.id]).norm(), 0.1) << "corner " << c.id;
    EXPECT_GT(DistanceToPolygon(view.occluders[0].polygon_px, c.px), 2.0) << "corner " << c.id;
  }
  for (int id = 0; id < set.board.NumCorners(); ++id) {
    if (InsidePolygon(view.occluders[0].polygon_px, truth[id])) ++covered;
    if (!Visible(set, view, id)) continue;
    ++visible;
    EXPECT_TRUE(found[id]) << "visible corner " << id;
  }
  std::printf("hand: %d of 88 corners covered, %d visible, %zu found\n", covered, visible,
              d.corners.size());
  EXPECT_GE(covered, 88 / 4);
}

Pose FrontalPose(const Set& set, const CharucoBoardSpec& board) {
  return PoseAimedAt(set.camera, BoardCentre(board),
                     Eigen::Vector2d(set.size.width / 2.0, set.size.height / 2.0), 700.0,
                     Rotation(20.0, 60.0, -8.0));
}

TEST(CharucoDetector, RefusesABoardOfAnotherDictionary) {
  const Set& set = GetSet();
  for (const char* other : {"DICT_4X4_1000", "DICT_6X6_250", "DICT_APRILTAG_36h11"}) {
    CharucoBoardSpec shown = set.board;
    shown.dictionary = other;
    RenderOptions render;
    const cv::Mat image =
        RenderCharucoView(set.camera, set.size, shown, FrontalPose(set, shown), render);
    const CharucoDetection d = DetectCharuco(image, set.board);
    EXPECT_FALSE(d.found) << other << ": " << d.BriefReport();
    EXPECT_FALSE(d.reason.empty());
    std::printf("%s shown: %s\n", other, d.BriefReport().c_str());
  }
}

TEST(CharucoDetector, RefusesABoardOfAnotherSize) {
  const Set& set = GetSet();
  for (const auto& [sx, sy] : {std::pair{10, 7}, std::pair{12, 8}, std::pair{14, 10}}) {
    CharucoBoardSpec shown = set.board;
    shown.squares_x = sx;
    shown.squares_y = sy;
    RenderOptions render;
    const cv::Mat image =
        RenderCharucoView(set.camera, set.size, shown, FrontalPose(set, shown), render);
    const CharucoDetection d = DetectCharuco(image, set.board);
    EXPECT_FALSE(d.found) << sx << "x" << sy << ": " << d.BriefReport();
    EXPECT_TRUE(d.failure == CharucoFailure::kInconsistentMarkers ||
                d.failure == CharucoFailure::kInconsistentCorners ||
                d.failure == CharucoFailure::kForeignMarker)
        << d.BriefReport();
    std::printf("%dx%d shown: %s\n", sx, sy, d.BriefReport().c_str());
  }
}

TEST(CharucoDetector, RefusesTwoBoardsInView) {
  const Set& set = GetSet();
  // Two copies of the board, one in each half of the frame.
  cv::Mat halves[2];
  for (int k = 0; k < 2; ++k) {
    const Pose pose =
        PoseAimedAt(set.camera, BoardCentre(set.board),
                    Eigen::Vector2d(set.size.width * (k == 0 ? 0.25 : 0.75), set.size.height / 2.0),
                    1000.0, Rotation(10.0, 90.0 * k, 3.0));
    halves[k] = RenderCharucoView(set.camera, set.size, set.board, pose, RenderOptions());
  }
  cv::Mat both = halves[0].clone();
  halves[1](cv::Rect(812, 0, 812, 1234)).copyTo(both(cv::Rect(812, 0, 812, 1234)));
  const CharucoDetection one = DetectCharuco(halves[0], set.board);
  ASSERT_TRUE(one.found) << one.BriefReport();
  const CharucoDetection d = DetectCharuco(both, set.board);
  EXPECT_FALSE(d.found);
  EXPECT_EQ(d.failure, CharucoFailure::kDuplicateMarker) << d.BriefReport();
  EXPECT_NE(d.reason.find("seen twice"), std::string::npos) << d.reason;
}

TEST(CharucoDetector, FindsNothingWithoutABoard) {
  const Set& set = GetSet();
  Pose behind;
  behind.tvec_mm = Eigen::Vector3d(0, 0, -1000);
  const cv::Mat image = RenderCharucoView(set.camera, set.size, set.board, behind, RenderOptions());
  const CharucoDetection d = DetectCharuco(image, set.board);
  EXPECT_FALSE(d.found);
  EXPECT_EQ(d.failure, CharucoFailure::kTooFewMarkers) << d.BriefReport();
}

TEST(CharucoDetector, InvalidInputNamesWhatIsWrong) {
  const CharucoBoardSpec board;
  CharucoDetection d = DetectCharuco(cv::Mat(), board);
  EXPECT_EQ(d.failure, CharucoFailure::kInvalidInput);
  EXPECT_NE(d.reason.find("image: empty"), std::string::npos) << d.reason;
  d = DetectCharuco(cv::Mat(100, 100, CV_8UC3), board);
  EXPECT_NE(d.reason.find("CV_8UC3"), std::string::npos) << d.reason;
  CharucoBoardSpec bad = board;
  bad.dictionary = "DICT_9X9";
  d = DetectCharuco(cv::Mat(100, 100, CV_8UC1, cv::Scalar(0)), bad);
  EXPECT_EQ(d.failure, CharucoFailure::kInvalidInput);
  EXPECT_NE(d.reason.find("board.dictionary = \"DICT_9X9\": unknown"), std::string::npos)
      << d.reason;
  CharucoDetectorOptions options;
  options.min_markers = 0;
  options.refiner.num_passes = 0;
  d = DetectCharuco(cv::Mat(100, 100, CV_8UC1, cv::Scalar(0)), board, options);
  EXPECT_NE(d.reason.find("charuco.min_markers = 0: must be >= 1"), std::string::npos) << d.reason;
  EXPECT_NE(d.reason.find("charuco.refiner."), std::string::npos) << d.reason;
}

TEST(CharucoDetector, SixteenBitFramesAreScaled) {
  const Set& set = GetSet();
  cv::Mat wide;
  set.views[0].image.convertTo(wide, CV_16U, 16.0);
  const CharucoDetection a = DetectCharuco(set.views[0].image, set.board);
  const CharucoDetection b = DetectCharuco(wide, set.board);
  ASSERT_TRUE(b.found) << b.BriefReport();
  EXPECT_NEAR(static_cast<double>(b.corners.size()), static_cast<double>(a.corners.size()), 2.0);
}

}  // namespace
}  // namespace calibd
