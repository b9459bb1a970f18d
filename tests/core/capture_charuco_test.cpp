// The capture scheduler with ChArUco partial views (issue 16, phase 3a): detections with
// corner ids, the sharpness figure of DetectCharuco against the chessboard's on rendered views
// of known blur, partial views kept, their descriptor, coverage, guidance, calibration data
// and session. Synthetic detections (true corners plus noise) for the decision rules; rendered
// views (made once per binary) for the detector's figures.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <functional>
#include <random>
#include <set>

#include "core/board_detector.h"
#include "core/capture_scheduler.h"
#include "core/charuco_detector.h"
#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

class CaptureCharucoTest : public ::testing::Test {
 protected:
  CameraIntrinsics camera_ = MantaG201Camera();
  ImageSize size_ = MantaG201ImageSize();
  CharucoBoardSpec board_;  // 12x9 squares of 30 mm, DICT_5X5_1000
  std::mt19937 rng_{7};

  // The board's centre on the ray through `target_px` at `distance_mm`, turned by `tilt_deg`.
  Pose Aimed(double u, double v, double distance_mm, double tilt_deg = 0.0,
             double tilt_dir_deg = 0.0) const {
    return PoseAimedAt(camera_, CharucoBoardCentre(board_), Eigen::Vector2d(u, v), distance_mm,
                       TiltRotation(tilt_deg, tilt_dir_deg, 0.0));
  }
  // A detection of `pose` as BoardDetectionFromCharuco gives it: the corners at least
  // `margin_px` inside the image, true positions plus noise, with their ids; `drop` left out.
  BoardDetection Detect(const Pose& pose, double sharpness = 0.45, const std::set<int>& drop = {},
                        double margin_px = 8.0) {
    BoardDetection d;
    d.found = true;
    d.failure = DetectionFailure::kNone;
    d.sharpness_per_px = sharpness;
    std::normal_distribution<double> n(0.0, 0.03);
    const auto truth = TrueCharucoCorners(camera_, board_, pose);
    for (int id = 0; id < static_cast<int>(truth.size()); ++id) {
      const Eigen::Vector2d& p = truth[id];
      if (drop.count(id) || p.x() < margin_px || p.y() < margin_px ||
          p.x() > size_.width - 1 - margin_px || p.y() > size_.height - 1 - margin_px) {
        continue;
      }
      d.corners_px.push_back(p + Eigen::Vector2d(n(rng_), n(rng_)));
      d.corner_ids.push_back(id);
    }
    return d;
  }
};

// Feeds frames at 30 fps and collects the kept views.
struct Feeder {
  explicit Feeder(CaptureScheduler* scheduler) : s(scheduler) {}
  CaptureScheduler* s;
  uint64_t next_id = 0;
  std::vector<CapturedView> kept;
  std::vector<FrameDecision> decisions;
  FrameDecision Feed(const BoardDetection& d) {
    const uint64_t id = next_id++;
    FrameDecision r = s->Feed({id, id / 30.0, "frame" + std::to_string(id) + ".png"}, d);
    if (r.kept) kept.push_back(*r.kept);
    decisions.push_back(r);
    return r;
  }
  void Away(int frames = 3) {
    for (int i = 0; i < frames; ++i) Feed(BoardDetection());
  }
};

// The pose of the rendered views.
Pose RenderedPose() {
  return PoseAimedAt(MantaG201Camera(), CharucoBoardCentre(CharucoBoardSpec()),
                     Eigen::Vector2d(812, 617), 750.0, TiltRotation(20.0, 30.0, 5.0));
}

// The rendered views: one pose, ChArUco and chessboard, at two optical blurs.
struct RenderedPair {
  cv::Mat charuco, chessboard;
  double blur_sigma_px = 0.0;
};
const std::vector<RenderedPair>& Rendered() {
  static const std::vector<RenderedPair> views = [] {
    const CameraIntrinsics camera = MantaG201Camera();
    const ImageSize size = MantaG201ImageSize();
    const CharucoBoardSpec board;
    const Pose pose = RenderedPose();
    std::vector<RenderedPair> out;
    for (const double blur : {0.8, 2.0}) {
      RenderOptions o;
      o.blur_sigma_px = blur;
      o.seed = 11;
      RenderedPair p;
      p.blur_sigma_px = blur;
      p.charuco = RenderCharucoView(camera, size, board, pose, o);
      // The chessboard of the same inner corners at the same place: CharucoBoardCentre is the
      // centre of the squares, i.e. of the inner corner grid.
      p.chessboard = RenderBoardView(camera, size, board.ChessboardEquivalent(), pose, o);
      out.push_back(std::move(p));
    }
    return out;
  }();
  return views;
}

TEST_F(CaptureCharucoTest, CharucoIdsAreTheChessboardsCanonicalIndices) {
  // One BoardSpec grid serves both targets: corner id k of the ChArUco board is corner k of its
  // chessboard equivalent, at the same board point, seen at the same pixel.
  const BoardSpec chess = board_.ChessboardEquivalent();
  ASSERT_EQ(chess.NumCorners(), board_.NumCorners());
  const auto charuco_points = board_.CornersInBoard();
  const auto chess_points = chess.CornersInBoard();
  for (int id = 0; id < chess.NumCorners(); ++id) {
    EXPECT_LT((charuco_points[id] - chess_points[id]).norm(), 1e-9) << id;
  }
  const Pose pose = RenderedPose();
  const auto a = TrueCharucoCorners(camera_, board_, pose);
  const auto b = TrueCorners(camera_, chess, pose);
  for (int id = 0; id < chess.NumCorners(); ++id) EXPECT_LT((a[id] - b[id]).norm(), 1e-9) << id;

  // DetectCharuco's corners, converted, lie at the true position of their id.
  const CharucoDetection det = DetectCharuco(Rendered()[0].charuco, board_);
  ASSERT_TRUE(det.found) << det.BriefReport();
  const BoardDetection conv = BoardDetectionFromCharuco(det);
  ASSERT_TRUE(conv.found);
  EXPECT_EQ(conv.failure, DetectionFailure::kNone);
  ASSERT_EQ(conv.corner_ids.size(), conv.corners_px.size());
  ASSERT_GE(conv.corners_px.size(), 80u);
  for (size_t k = 0; k < conv.corners_px.size(); ++k) {
    EXPECT_LT((conv.corners_px[k] - b[conv.corner_ids[k]]).norm(), 0.1) << conv.corner_ids[k];
  }
  // And the chessboard detector's canonical order puts corner k at the same place.
  const BoardDetection chess_det = DetectBoard(Rendered()[0].chessboard, chess);
  ASSERT_TRUE(chess_det.found) << chess_det.BriefReport();
  for (int k = 0; k < chess.NumCorners(); ++k) {
    EXPECT_LT((chess_det.corners_px[k] - b[k]).norm(), 0.1) << k;
  }
}

TEST_F(CaptureCharucoTest, SharpnessMatchesTheChessboardsOnRenderedBlur) {
  for (const RenderedPair& p : Rendered()) {
    const CharucoDetection c = DetectCharuco(p.charuco, board_);
    const BoardDetection b = DetectBoard(p.chessboard, board_.ChessboardEquivalent());
    ASSERT_TRUE(c.found) << p.blur_sigma_px << ": " << c.BriefReport();
    ASSERT_TRUE(b.found) << p.blur_sigma_px << ": " << b.BriefReport();
    std::printf(
        "blur %.1f px: ChArUco sharpness %.3f/px (edge sigma %.3f px, %zu corners), "
        "chessboard %.3f/px (edge sigma %.3f px)\n",
        p.blur_sigma_px, c.sharpness_per_px, c.edge_sigma_px, c.corners.size(), b.sharpness_per_px,
        b.edge_sigma_px);
    // The fitted edge sigma is the optical blur and the pixel area (box variance 1/12 px^2).
    const double expected_sigma = std::sqrt(p.blur_sigma_px * p.blur_sigma_px + 1.0 / 12.0);
    EXPECT_NEAR(c.edge_sigma_px, expected_sigma, 0.1 * expected_sigma) << p.blur_sigma_px;
    EXPECT_NEAR(c.sharpness_per_px, b.sharpness_per_px, 0.1 * b.sharpness_per_px)
        << "blur " << p.blur_sigma_px << " px";
    EXPECT_NEAR(c.sharpness_per_px, 1.0 / (std::sqrt(2.0 * M_PI) * c.edge_sigma_px), 1e-12);
    const BoardDetection conv = BoardDetectionFromCharuco(c);
    EXPECT_EQ(conv.sharpness_per_px, c.sharpness_per_px);
    EXPECT_EQ(conv.edge_sigma_px, c.edge_sigma_px);
  }
  // The blur gate with its default works on ChArUco: 0.8 px passes, 2 px does not.
  const CaptureSchedulerOptions o;
  EXPECT_GT(DetectCharuco(Rendered()[0].charuco, board_).sharpness_per_px, o.min_sharpness_per_px);
  EXPECT_LT(DetectCharuco(Rendered()[1].charuco, board_).sharpness_per_px, o.min_sharpness_per_px);
}

TEST_F(CaptureCharucoTest, RenderedBlurredHoldIsRejectedAndSharpOneKept) {
  for (const RenderedPair& p : Rendered()) {
    CaptureScheduler s(board_, size_);
    Feeder f(&s);
    for (int i = 0; i < 8; ++i) {
      f.Feed(s.DetectFor({f.next_id, f.next_id / 30.0, ""}, p.charuco, CharucoDetectorOptions()));
    }
    f.Away();
    if (p.blur_sigma_px < 1.0) {
      ASSERT_EQ(f.kept.size(), 1u);
      EXPECT_EQ(f.kept[0].corner_ids.size(), f.kept[0].corners_px.size());
      EXPECT_GE(f.kept[0].corner_ids.size(), 80u);
    } else {
      EXPECT_TRUE(f.kept.empty());
      EXPECT_GT(s.rejected().at(RejectReason::kBlurred), 0);
    }
  }
}

TEST_F(CaptureCharucoTest, FailuresMapToTheSchedulersReasons) {
  CharucoDetection none;  // default: too few markers
  EXPECT_EQ(BoardDetectionFromCharuco(none).failure, DetectionFailure::kNoBoard);
  CharucoDetection foreign;
  foreign.failure = CharucoFailure::kForeignMarker;
  foreign.reason = "marker id 700 does not belong to the board";
  const BoardDetection f = BoardDetectionFromCharuco(foreign);
  EXPECT_FALSE(f.found);
  EXPECT_EQ(f.failure, DetectionFailure::kRefinementFailed);
  EXPECT_NE(f.message.find("marker id 700"), std::string::npos) << f.message;
  CharucoDetection bad;
  bad.failure = CharucoFailure::kInvalidInput;
  EXPECT_EQ(BoardDetectionFromCharuco(bad).failure, DetectionFailure::kInvalidInput);
}

TEST_F(CaptureCharucoTest, PartialViewPastTheImageCornerIsKeptWithItsIds) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  // The board centre aimed near the top-left image corner: about a quarter of it in view.
  const Pose pose = Aimed(60, 50, 650.0, 15.0, 45.0);
  const BoardDetection probe = Detect(pose);
  ASSERT_GE(probe.corners_px.size(), 10u);
  ASSERT_LT(probe.corners_px.size(), 50u);
  for (int i = 0; i < 8; ++i) f.Feed(Detect(pose));
  f.Away();
  ASSERT_EQ(f.kept.size(), 1u);
  const CapturedView& v = f.kept[0];
  EXPECT_EQ(v.corner_ids.size(), v.corners_px.size());
  EXPECT_LT(v.corner_ids.size(), static_cast<size_t>(board_.NumCorners()));
  EXPECT_TRUE(std::is_sorted(v.corner_ids.begin(), v.corner_ids.end()));
  EXPECT_GT(v.num_frames_averaged, 1);
  // Its corners are the window mean of the true corners of its ids.
  const auto truth = TrueCharucoCorners(camera_, board_, pose);
  for (size_t k = 0; k < v.corners_px.size(); ++k) {
    EXPECT_LT((v.corners_px[k] - truth[v.corner_ids[k]]).norm(), 0.1);
  }
  // It covers the image's top-left corner cell.
  const CaptureGuidance g = s.Guidance();
  for (const auto& r : g.missing_regions) EXPECT_NE(r.name, "top-left corner");
  EXPECT_GT(g.border_coverage, 0.0);

  // The chessboard scheduler of the same grid takes whole views only.
  CaptureScheduler chess(board_.ChessboardEquivalent(), size_);
  Feeder c(&chess);
  for (int i = 0; i < 8; ++i) c.Feed(Detect(pose));
  EXPECT_TRUE(c.kept.empty());
  EXPECT_EQ(chess.rejected().at(RejectReason::kDetectionFailed), 8);
}

TEST_F(CaptureCharucoTest, UnusableCornerSetsAreRefused) {
  CaptureScheduler s(board_, size_);
  const Pose pose = Aimed(812, 617, 700.0);
  // Too few corners.
  BoardDetection few = Detect(pose);
  few.corners_px.resize(5);
  few.corner_ids.resize(5);
  EXPECT_EQ(s.Feed({0, 0.0, ""}, few).rejected, RejectReason::kDetectionFailed);
  // One row of the board: no pose.
  BoardDetection row = Detect(pose);
  BoardDetection line;
  line.found = true;
  line.failure = DetectionFailure::kNone;
  for (size_t k = 0; k < row.corner_ids.size(); ++k) {
    if (row.corner_ids[k] / board_.CornerCols() == 3) {
      line.corner_ids.push_back(row.corner_ids[k]);
      line.corners_px.push_back(row.corners_px[k]);
    }
  }
  ASSERT_EQ(line.corner_ids.size(), 11u);
  EXPECT_EQ(s.Feed({1, 0.1, ""}, line).rejected, RejectReason::kDetectionFailed);
  // An id twice, an id out of range, ids not one per corner.
  BoardDetection dup = Detect(pose);
  dup.corner_ids[1] = dup.corner_ids[0];
  EXPECT_EQ(s.Feed({2, 0.2, ""}, dup).rejected, RejectReason::kDetectionFailed);
  BoardDetection out = Detect(pose);
  out.corner_ids.back() = board_.NumCorners();
  EXPECT_EQ(s.Feed({3, 0.3, ""}, out).rejected, RejectReason::kDetectionFailed);
  BoardDetection count = Detect(pose);
  count.corner_ids.pop_back();
  EXPECT_EQ(s.Feed({4, 0.4, ""}, count).rejected, RejectReason::kDetectionFailed);
  EXPECT_EQ(s.rejected().at(RejectReason::kDetectionFailed), 5);
  // Ids in any order are taken, sorted.
  Feeder f(&s);
  f.next_id = 10;
  for (int i = 0; i < 8; ++i) {
    BoardDetection d = Detect(pose);
    std::reverse(d.corner_ids.begin(), d.corner_ids.end());
    std::reverse(d.corners_px.begin(), d.corners_px.end());
    f.Feed(d);
  }
  f.Away();
  ASSERT_EQ(f.kept.size(), 1u);
  EXPECT_TRUE(std::is_sorted(f.kept[0].corner_ids.begin(), f.kept[0].corner_ids.end()));
  const auto truth = TrueCharucoCorners(camera_, board_, pose);
  for (size_t k = 0; k < f.kept[0].corners_px.size(); ++k) {
    EXPECT_LT((f.kept[0].corners_px[k] - truth[f.kept[0].corner_ids[k]]).norm(), 0.1);
  }
}

TEST_F(CaptureCharucoTest, AChangeInTheVisibleCornersEndsTheStillRun) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  const Pose pose = Aimed(812, 617, 700.0, 25.0, 0.0);
  // An occluder that covers corner 40 on every other frame: the still board is never one set of
  // corners for the window, so no view is kept (and none averages two sets).
  for (int i = 0; i < 12; ++i) {
    f.Feed(i % 2 ? Detect(pose, 0.45, {40}) : Detect(pose));
  }
  EXPECT_TRUE(f.kept.empty());
  for (const auto& d : f.decisions) EXPECT_LE(d.motion_px_per_frame, 0.5);
  // Once it stays away, the board held still with the rest of its corners is kept.
  for (int i = 0; i < 8; ++i) f.Feed(Detect(pose, 0.45, {40}));
  ASSERT_EQ(f.kept.size(), 1u);
  EXPECT_EQ(std::count(f.kept[0].corner_ids.begin(), f.kept[0].corner_ids.end(), 40), 0);

  // Motion is measured over the common ids: the board moving 2 px/frame with a corner coming
  // and going is `moving`.
  CaptureScheduler m(board_, size_);
  Feeder g(&m);
  for (int i = 0; i < 12; ++i) {
    g.Feed(Detect(Aimed(700 + 2.0 * i, 617, 700.0), 0.45,
                  i % 2 ? std::set<int>{40} : std::set<int>{}));
  }
  EXPECT_TRUE(g.kept.empty());
  EXPECT_GE(m.rejected().at(RejectReason::kMoving), 10);
  for (size_t i = 1; i < g.decisions.size(); ++i) {
    EXPECT_NEAR(g.decisions[i].motion_px_per_frame, 2.0, 0.5) << i;
  }
}

TEST_F(CaptureCharucoTest, CornersComingAndGoingAtTheImageBorderDoNotEndTheRun) {
  // The board pushed past the top-left image corner and held still: the corner nearest the
  // image border is found in every other frame (its marker cut by the border).
  const Pose pose = Aimed(60, 50, 650.0);
  const BoardDetection all = Detect(pose);
  int edge_id = -1;
  double nearest = 1e9;
  for (size_t k = 0; k < all.corners_px.size(); ++k) {
    const double to_border = std::min(all.corners_px[k].x(), all.corners_px[k].y());
    if (to_border < nearest) {
      nearest = to_border;
      edge_id = all.corner_ids[k];
    }
  }
  ASSERT_GE(edge_id, 0);
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  for (int i = 0; i < 8; ++i) f.Feed(i % 2 ? Detect(pose, 0.45, {edge_id}) : Detect(pose));
  f.Away();
  ASSERT_EQ(f.kept.size(), 1u);
  // The kept view holds the corners seen in every frame of the window.
  EXPECT_EQ(std::count(f.kept[0].corner_ids.begin(), f.kept[0].corner_ids.end(), edge_id), 0);
  EXPECT_EQ(f.kept[0].corner_ids.size(), all.corner_ids.size() - 1);
  EXPECT_GT(f.kept[0].num_frames_averaged, 2);
  const auto truth = TrueCharucoCorners(camera_, board_, pose);
  for (size_t k = 0; k < f.kept[0].corners_px.size(); ++k) {
    EXPECT_LT((f.kept[0].corners_px[k] - truth[f.kept[0].corner_ids[k]]).norm(), 0.1);
  }
}

TEST_F(CaptureCharucoTest, PartialViewDescribesTheWholeBoardsPose) {
  CaptureScheduler s(board_, size_);
  const Pose pose = Aimed(812, 617, 800.0, 25.0, 0.0);
  const BoardDetection whole = Detect(pose);
  ASSERT_EQ(whole.corners_px.size(), static_cast<size_t>(board_.NumCorners()));
  const ViewDescriptor a = s.Describe(whole.corners_px, whole.corner_ids);
  const ViewDescriptor canonical = s.Describe(whole.corners_px);
  // The same pose with a third of the board covered (its right columns).
  std::set<int> right;
  for (int id = 0; id < board_.NumCorners(); ++id) {
    if (id % board_.CornerCols() >= 7) right.insert(id);
  }
  const BoardDetection part = Detect(pose, 0.45, right);
  ASSERT_LT(part.corners_px.size(), 60u);
  const ViewDescriptor b = s.Describe(part.corners_px, part.corner_ids);
  for (const ViewDescriptor* d : {&a, &b}) {
    EXPECT_NEAR(d->center_u, canonical.center_u, 0.01);
    EXPECT_NEAR(d->center_v, canonical.center_v, 0.01);
    EXPECT_NEAR(d->size, canonical.size, 0.01);
    EXPECT_NEAR(d->tilt_x_deg, canonical.tilt_x_deg, 2.0);
    EXPECT_NEAR(d->tilt_y_deg, canonical.tilt_y_deg, 2.0);
  }
  EXPECT_GT(std::max(std::abs(canonical.tilt_x_deg), std::abs(canonical.tilt_y_deg)), 15.0);
  EXPECT_TRUE(CaptureScheduler::SamePose(a, b, CaptureSchedulerOptions()));
  // So the covered view of a kept pose is a duplicate.
  Feeder f(&s);
  for (int i = 0; i < 8; ++i) f.Feed(Detect(pose));
  f.Away();
  for (int i = 0; i < 8; ++i) f.Feed(Detect(pose, 0.45, right));
  f.Away();
  EXPECT_EQ(f.kept.size(), 1u);
  // A partial view's descriptor places the board where it is: past the top-left corner.
  const ViewDescriptor corner =
      s.Describe(Detect(Aimed(60, 50, 650.0)).corners_px, Detect(Aimed(60, 50, 650.0)).corner_ids);
  EXPECT_LT(corner.center_u, 0.06);
  EXPECT_LT(corner.center_v, 0.06);
  EXPECT_GT(corner.size, 0.4);
}

TEST_F(CaptureCharucoTest, GuidanceAsksToPushTheBoardPastTheImageCorners) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  const CaptureGuidance first = s.Guidance();
  EXPECT_NE(first.next_pose.text.find("push the board past the top-left corner of the image"),
            std::string::npos)
      << first.next_pose.text;
  // The four image corners, one at a time: the guidance names the next uncovered one.
  const std::vector<std::pair<std::string, Eigen::Vector2d>> corners = {
      {"top-left", {60, 50}},
      {"top-right", {1564, 50}},
      {"bottom-left", {60, 1184}},
      {"bottom-right", {1564, 1184}}};
  for (size_t i = 0; i < corners.size(); ++i) {
    const CaptureGuidance g = s.Guidance();
    bool named = false;
    for (const auto& m : g.missing)
      named = named || m.find(corners[i].first + " corner") != std::string::npos;
    EXPECT_TRUE(named) << corners[i].first;
    EXPECT_NE(g.next_pose.text.find("push the board past the " + corners[i].first + " corner"),
              std::string::npos)
        << g.next_pose.text;
    const Pose pose = Aimed(corners[i].second.x(), corners[i].second.y(), 650.0);
    for (int k = 0; k < 8; ++k) f.Feed(Detect(pose));
    f.Away();
    ASSERT_EQ(f.kept.size(), i + 1) << corners[i].first;
  }
  const CaptureGuidance done = s.Guidance();
  for (const auto& m : done.missing) EXPECT_EQ(m.find(" corner)"), std::string::npos) << m;
  EXPECT_EQ(done.next_pose.text.find("corner"), std::string::npos) << done.next_pose.text;

  // A chessboard must stay whole in view: its guidance moves the board towards the corner.
  CaptureScheduler chess(board_.ChessboardEquivalent(), size_);
  const CaptureGuidance c = chess.Guidance();
  EXPECT_EQ(c.next_pose.text.find("push"), std::string::npos) << c.next_pose.text;
  EXPECT_NE(c.next_pose.text.find("move the board towards the top-left corner"), std::string::npos)
      << c.next_pose.text;
}

TEST_F(CaptureCharucoTest, CalibrationDataCarriesTheIdsAndTheDefinition) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  for (const Eigen::Vector2d& at : {Eigen::Vector2d(60, 50), Eigen::Vector2d(812, 617)}) {
    for (int k = 0; k < 8; ++k) f.Feed(Detect(Aimed(at.x(), at.y(), 650.0, 20.0, 60.0)));
    f.Away();
  }
  ASSERT_EQ(s.kept().size(), 2u);
  const CalibrationData data = s.ToCalibrationData();
  ASSERT_TRUE(data.charuco.has_value());
  EXPECT_EQ(data.charuco->squares_x, board_.squares_x);
  EXPECT_EQ(data.board.NumCorners(), board_.NumCorners());
  ASSERT_EQ(data.views.size(), 2u);
  for (size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(data.views[i].corner_ids, s.kept()[i].corner_ids);
    EXPECT_EQ(data.views[i].corners_px, s.kept()[i].corners_px);
  }
  EXPECT_LT(data.views[0].NumPoints(), board_.NumCorners());
  EXPECT_TRUE(data.Validate().empty());
  // ChArUco corners are fitted by DetectCharuco: nothing to save by skipping a fit.
  EXPECT_TRUE(s.NeedsRefinement({100, 100.0, ""}, s.kept()[1].corners_px));
  // The chessboard scheduler's data has no ChArUco definition and whole views.
  CaptureScheduler chess(board_.ChessboardEquivalent(), size_);
  EXPECT_FALSE(chess.ToCalibrationData().charuco.has_value());
}

TEST_F(CaptureCharucoTest, SessionKeepsTheIdsAndTheDefinitionAndReadsStrictly) {
  CaptureScheduler s(board_, size_, CaptureSchedulerOptions(), 8);
  Feeder f(&s);
  for (const Eigen::Vector2d& at : {Eigen::Vector2d(60, 50), Eigen::Vector2d(812, 617)}) {
    for (int k = 0; k < 8; ++k) f.Feed(Detect(Aimed(at.x(), at.y(), 650.0, 20.0, 60.0)));
    f.Away();
  }
  ASSERT_EQ(s.kept().size(), 2u);
  const nlohmann::json j = s.SessionToJson();
  ASSERT_TRUE(j.contains("charuco"));
  EXPECT_EQ(j["min_corners"], 8);
  EXPECT_EQ(j["views"][0]["corner_ids"].get<std::vector<int>>(), s.kept()[0].corner_ids);
  std::string error;
  auto loaded = CaptureScheduler::FromSessionJson(nlohmann::json::parse(j.dump()), &error);
  ASSERT_TRUE(loaded) << error;
  ASSERT_TRUE(loaded->charuco().has_value());
  EXPECT_EQ(nlohmann::json(*loaded->charuco()), nlohmann::json(board_));
  EXPECT_EQ(loaded->min_corners(), 8);
  ASSERT_EQ(loaded->kept().size(), 2u);
  for (size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(loaded->kept()[i].corner_ids, s.kept()[i].corner_ids);
    EXPECT_EQ(loaded->kept()[i].corners_px, s.kept()[i].corners_px);
    EXPECT_DOUBLE_EQ(loaded->kept()[i].descriptor.center_u, s.kept()[i].descriptor.center_u);
  }
  EXPECT_EQ(nlohmann::json(loaded->Guidance()), nlohmann::json(s.Guidance()));

  auto refused = [&](const std::function<void(nlohmann::json&)>& edit) {
    nlohmann::json bad = j;
    edit(bad);
    std::string e;
    EXPECT_FALSE(CaptureScheduler::FromSessionJson(bad, &e));
    return e;
  };
  EXPECT_EQ(
      refused([](nlohmann::json& b) { b["views"][0]["corner_ids"].erase(0); }),
      "capture session: views[0].corner_ids: " + std::to_string(s.kept()[0].corner_ids.size() - 1) +
          " ids for " + std::to_string(s.kept()[0].corner_ids.size()) + " corners");
  EXPECT_EQ(refused([](nlohmann::json& b) { b["views"][1]["corner_ids"][3] = 88; }),
            "capture session: views[1].corner_ids[3]: 88: must be in [0, 87]");
  EXPECT_EQ(refused([](nlohmann::json& b) {
              b["views"][1]["corner_ids"][3] = b["views"][1]["corner_ids"][2];
            }).rfind("capture session: views[1].corner_ids[3]: ", 0),
            0u);
  EXPECT_EQ(refused([](nlohmann::json& b) { b["views"][1]["corner_ids"][0] = "x"; }),
            "capture session: views[1].corner_ids[0]: expected an integer, got \"x\"");
  EXPECT_EQ(refused([](nlohmann::json& b) { b.erase("charuco"); }),
            "capture session: min_corners: only in a ChArUco session");
  EXPECT_EQ(refused([](nlohmann::json& b) {
              b.erase("charuco");
              b.erase("min_corners");
            }),
            "capture session: views[0].corner_ids: a view with corner ids needs the session's "
            "\"charuco\" definition (a chessboard view holds every corner)");
  EXPECT_EQ(refused([](nlohmann::json& b) { b.erase("min_corners"); }),
            "capture session: min_corners: missing");
  EXPECT_EQ(refused([](nlohmann::json& b) { b["charuco"]["dictionary"] = "DICT_9X9"; }),
            "capture session: charuco.dictionary: 'DICT_9X9': not one of OpenCV 4.6's "
            "dictionaries");
  EXPECT_EQ(refused([](nlohmann::json& b) { b["charuco"]["squares_x"] = 13; }),
            "capture session: charuco: its chessboard equivalent (12x8 corners) is not the "
            "session's board");
  EXPECT_EQ(refused([](nlohmann::json& b) {
              b["charuco"]["marker_mm"] = 40.0;
            }).rfind("capture session: charuco: ", 0),
            0u);
  EXPECT_EQ(refused([](nlohmann::json& b) { b["min_corners"] = 3; }),
            "capture session: min_corners: 3: must be in [4, 88]");
  EXPECT_EQ(refused([](nlohmann::json& b) {
              b["views"][0]["corner_ids"] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9};
              b["views"][0]["corners_px"] = nlohmann::json::array();
              for (int k = 0; k < 10; ++k)
                b["views"][0]["corners_px"].push_back({100 + 50 * k, 100});
            }),
            "capture session: views[0].corner_ids: its 10 corners lie on one line of the board: "
            "no pose");
  EXPECT_EQ(refused([](nlohmann::json& b) {
              b["views"][0]["corner_ids"] = {0, 1, 2, 12, 13, 14, 24};
              b["views"][0]["corners_px"] = nlohmann::json::array();
              for (int k = 0; k < 7; ++k)
                b["views"][0]["corners_px"].push_back({100 + 50 * k, 100 + k});
            }),
            "capture session: views[0].corner_ids: 7 corners, min_corners is 8");
}

}  // namespace
}  // namespace calibd
