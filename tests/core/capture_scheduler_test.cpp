// The capture scheduler against ground truth: synthetic detections (true corners plus noise)
// for the decision rules. Rendered hand-held sequences, for the end-to-end properties of
// issue 4, are in capture_sequence_test.cpp.
#include "core/capture_scheduler.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <set>

#include <Eigen/Geometry>

#include "core/board_detector.h"
#include "core/calibration.h"
#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

constexpr double kDeg = M_PI / 180.0;

// The board centred on the ray through pixel (u, v) at `distance_mm`, tilted so that its right
// side is `tilt_x_deg` farther away and its bottom `tilt_y_deg` farther away.
Pose PoseAt(const CameraIntrinsics& camera, const BoardSpec& board, double u, double v,
            double distance_mm, double tilt_x_deg, double tilt_y_deg, double roll_deg = 0.0) {
  const Eigen::Matrix3d r = (Eigen::AngleAxisd(tilt_y_deg * kDeg, Eigen::Vector3d::UnitX()) *
                             Eigen::AngleAxisd(-tilt_x_deg * kDeg, Eigen::Vector3d::UnitY()) *
                             Eigen::AngleAxisd(roll_deg * kDeg, Eigen::Vector3d::UnitZ()))
                                .toRotationMatrix();
  const Eigen::Vector3d centre_in_board((board.cols - 1) * board.square_mm / 2,
                                        (board.rows - 1) * board.square_mm / 2, 0);
  const Eigen::Vector3d ray =
      Eigen::Vector3d((u - camera.cx_px) / camera.fx_px, (v - camera.cy_px) / camera.fy_px, 1)
          .normalized();
  Pose pose;
  const Eigen::AngleAxisd aa(r);
  pose.rvec = aa.axis() * aa.angle();
  pose.tvec_mm = ray * distance_mm - r * centre_in_board;
  return pose;
}

// A detection of `pose` as DetectBoard would report it: true corners plus Gaussian noise.
BoardDetection Detect(const CameraIntrinsics& camera, const BoardSpec& board, const Pose& pose,
                      double sharpness, std::mt19937* rng, double noise_px = 0.03) {
  BoardDetection d;
  d.found = true;
  d.failure = DetectionFailure::kNone;
  d.sharpness_per_px = sharpness;
  std::normal_distribution<double> n(0.0, noise_px);
  for (const auto& c : TrueCorners(camera, board, pose)) {
    d.corners_px.push_back(c + Eigen::Vector2d(n(*rng), n(*rng)));
  }
  return d;
}

BoardDetection NoBoard() { return BoardDetection(); }

// Feeds frames and remembers every decision.
struct Feeder {
  explicit Feeder(CaptureScheduler* scheduler) : s(scheduler) {}
  CaptureScheduler* s;
  double fps = 30.0;
  uint64_t next_id = 0;
  std::vector<FrameDecision> decisions;
  std::vector<CapturedView> kept;
  FrameDecision Feed(const BoardDetection& d) {
    const uint64_t id = next_id++;
    FrameDecision r = s->Feed({id, id / fps, "frame" + std::to_string(id) + ".png"}, d);
    if (r.kept) kept.push_back(*r.kept);
    decisions.push_back(r);
    return r;
  }
  // Holds `pose` still for `frames` frames, with the given sharpness per frame (cycled).
  void Hold(const CameraIntrinsics& cam, const BoardSpec& board, const Pose& pose, int frames,
            const std::vector<double>& sharpness, std::mt19937* rng) {
    for (int i = 0; i < frames; ++i)
      Feed(Detect(cam, board, pose, sharpness[i % sharpness.size()], rng));
  }
  // Moves the board away: a few frames without a board.
  void Away(int frames = 3) {
    for (int i = 0; i < frames; ++i) Feed(NoBoard());
  }
};

int TotalRejected(const CaptureScheduler& s) {
  int n = 0;
  for (const auto& [reason, count] : s.rejected()) n += count;
  return n;
}

class CaptureSchedulerTest : public ::testing::Test {
 protected:
  CameraIntrinsics camera_ = MantaG201Camera();
  ImageSize size_ = MantaG201ImageSize();
  BoardSpec board_;
  std::mt19937 rng_{42};
  double cu_ = 811.5, cv_ = 616.5;  // image centre
};

TEST_F(CaptureSchedulerTest, OptionsValidateNamesFieldValueAndRule) {
  EXPECT_TRUE(CaptureSchedulerOptions().Validate().empty());
  CaptureSchedulerOptions o;
  o.min_still_frames = 1;
  o.size_step = 1.0;
  o.min_coverage = 1.5;
  o.coverage_cols = 1;
  o.target_tilt_deg = 10;
  const auto errors = o.Validate();
  ASSERT_EQ(errors.size(), 5u);
  EXPECT_EQ(errors[0], "capture.min_still_frames = 1: must be >= 2");
  EXPECT_EQ(errors[1], "capture.size_step = 1: must be > 1");
  EXPECT_EQ(errors[2], "capture.coverage_cols = 1: must be in [2, 64]");
  EXPECT_EQ(errors[3], "capture.min_coverage = 1.5: must be in [0, 1]");
  EXPECT_EQ(errors[4], "capture.target_tilt_deg = 10: must be in [capture.min_tilt_deg = 20, 80]");
}

TEST_F(CaptureSchedulerTest, StillHoldKeepsItsSharpestFrameOnce) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  const Pose pose = PoseAt(camera_, board_, cu_, cv_, 900, 10, 0);
  // Frame 3 is the sharpest; frame 9 is sharper still but comes after the hold was decided.
  f.Hold(camera_, board_, pose, 12,
         {0.44, 0.45, 0.43, 0.48, 0.45, 0.44, 0.45, 0.44, 0.43, 0.6, 0.4, 0.4}, &rng_);
  ASSERT_EQ(f.kept.size(), 1u);
  EXPECT_EQ(f.kept[0].frame_id, 3u);
  EXPECT_EQ(f.kept[0].image, "frame3.png");
  EXPECT_EQ(f.kept[0].reason.rfind("first view", 0), 0u) << f.kept[0].reason;
  EXPECT_DOUBLE_EQ(f.kept[0].sharpness_per_px, 0.48);
  // Its corners are the mean of the window's frames 0..5 (noise 0.03 px / sqrt(6)).
  EXPECT_EQ(f.kept[0].num_frames_averaged, 6);
  EXPECT_EQ(f.kept[0].averaged_frame_ids, (std::vector<std::uint64_t>{0, 1, 2, 3, 4, 5}));
  const auto truth = TrueCorners(camera_, board_, pose);
  double sq = 0;
  for (size_t i = 0; i < truth.size(); ++i)
    sq += (f.kept[0].corners_px[i] - truth[i]).squaredNorm();
  EXPECT_LT(std::sqrt(sq / truth.size() / 2), 0.03 / std::sqrt(6.0) * 1.3);
  // Every frame is accounted for exactly once.
  EXPECT_EQ(s.frames_seen(), 12);
  EXPECT_EQ(TotalRejected(s) + 1, 12);
  EXPECT_EQ(s.rejected().at(RejectReason::kDuplicate), 11);
  // The pending set never exceeds two frames: every frame is settled or kept by the time two
  // later frames arrived, or it is the current best.
  std::set<uint64_t> open;
  for (uint64_t i = 0; i < f.decisions.size(); ++i) {
    if (f.decisions[i].pending) open.insert(i);
    for (const auto& [id, reason] : f.decisions[i].settled) open.erase(id);
    if (f.decisions[i].kept) open.erase(f.decisions[i].kept->frame_id);
    EXPECT_LE(open.size(), static_cast<size_t>(CaptureScheduler::MaxPendingFrames()));
  }
  EXPECT_TRUE(open.empty());
}

TEST_F(CaptureSchedulerTest, MovingBoardIsNeverKept) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  // 1 px/frame sideways, twice the default limit, for 40 frames.
  for (int i = 0; i < 40; ++i) {
    f.Feed(Detect(camera_, board_, PoseAt(camera_, board_, 500 + i, 500, 900, 0, 0), 0.45, &rng_));
  }
  f.Feed(NoBoard());
  EXPECT_TRUE(f.kept.empty());
  EXPECT_EQ(s.rejected().at(RejectReason::kMoving), 40);
  EXPECT_EQ(s.rejected().at(RejectReason::kNoBoard), 1);
  // The measured motion is the corner displacement, about 1 px/frame.
  EXPECT_NEAR(f.decisions[10].motion_px_per_frame, 1.0, 0.15);
}

TEST_F(CaptureSchedulerTest, DroppedFramesDoNotHideMotion) {
  // 0.4 px/frame is still at 30 fps; seen only every third frame it is 1.2 px per received
  // frame, and still scaled back to 0.4 px/frame by the timestamps.
  CaptureScheduler s(board_, size_);
  for (int i = 0; i < 30; ++i) {
    const double t = 3 * i / 30.0;
    const auto d = Detect(camera_, board_, PoseAt(camera_, board_, 500 + 1.2 * i, 500, 900, 0, 0),
                          0.45, &rng_, 0.0);
    const auto r = s.Feed({static_cast<uint64_t>(i), t, ""}, d);
    if (i > 0) {
      EXPECT_NEAR(r.motion_px_per_frame, 0.4, 0.06) << i;
    }
  }
  // Same displacements with no frames dropped: 1.2 px/frame, moving.
  CaptureScheduler fast(board_, size_);
  for (int i = 0; i < 10; ++i) {
    const auto d = Detect(camera_, board_, PoseAt(camera_, board_, 500 + 1.2 * i, 500, 900, 0, 0),
                          0.45, &rng_, 0.0);
    const auto r = fast.Feed({static_cast<uint64_t>(i), i / 30.0, ""}, d);
    if (i > 0) {
      EXPECT_EQ(r.rejected, RejectReason::kMoving);
    }
  }
}

TEST_F(CaptureSchedulerTest, BlurredHoldIsRejectedAndShakyFramesLoseToSharpOnes) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  f.Hold(camera_, board_, PoseAt(camera_, board_, cu_, cv_, 900, 0, 0), 10, {0.18}, &rng_);
  EXPECT_TRUE(f.kept.empty());
  EXPECT_EQ(s.rejected().at(RejectReason::kBlurred),
            10 - s.rejected().at(RejectReason::kDuplicate));
  EXPECT_GE(s.rejected().at(RejectReason::kBlurred), 2);
  f.Away();
  // A hold whose frames alternate sharp and smeared: the smeared ones are `blurred`.
  f.Hold(camera_, board_, PoseAt(camera_, board_, 400, 300, 900, 0, 0), 8, {0.46, 0.30}, &rng_);
  ASSERT_EQ(f.kept.size(), 1u);
  EXPECT_DOUBLE_EQ(f.kept[0].sharpness_per_px, 0.46);
  EXPECT_GE(s.rejected().at(RejectReason::kBlurred), 2 + 1);
}

TEST_F(CaptureSchedulerTest, SamePoseTwiceIsADuplicateAndLeftRightTiltAreDistinct) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  const std::vector<double> sharp = {0.45};
  f.Hold(camera_, board_, PoseAt(camera_, board_, cu_, cv_, 900, 30, 0), 8, sharp, &rng_);
  f.Away();
  f.Hold(camera_, board_, PoseAt(camera_, board_, cu_ + 20, cv_, 900, 27, 0), 8, sharp, &rng_);
  f.Away();
  ASSERT_EQ(f.kept.size(), 1u);
  EXPECT_EQ(s.rejected().at(RejectReason::kDuplicate), 15);
  // The mirror tilt at the same place is new, and so is the same tilt about the other axis.
  f.Hold(camera_, board_, PoseAt(camera_, board_, cu_, cv_, 900, -30, 0), 8, sharp, &rng_);
  f.Away();
  f.Hold(camera_, board_, PoseAt(camera_, board_, cu_, cv_, 900, 0, 30), 8, sharp, &rng_);
  ASSERT_EQ(f.kept.size(), 3u);
  EXPECT_GT(f.kept[0].descriptor.tilt_x_deg, 20);
  EXPECT_LT(f.kept[1].descriptor.tilt_x_deg, -20);
  EXPECT_GT(f.kept[2].descriptor.tilt_y_deg, 20);
  EXPECT_NE(f.kept[1].reason.find("tilt left_away"), std::string::npos) << f.kept[1].reason;
  EXPECT_NE(f.kept[2].reason.find("tilt bottom_away"), std::string::npos) << f.kept[2].reason;
}

TEST_F(CaptureSchedulerTest, DescriptorMatchesThePose) {
  CaptureSchedulerOptions o;
  o.nominal_focal_px = camera_.fx_px;
  CaptureScheduler s(board_, size_, o);
  CaptureScheduler nominal(board_, size_);  // focal = image width, 14% short
  for (const auto& [u, v, tx, ty, roll] :
       std::vector<std::array<double, 5>>{{811.5, 616.5, 35, 0, 0},
                                          {400, 300, -25, 0, 40},
                                          {1200, 900, 0, -30, -20},
                                          {811.5, 616.5, 20, 20, 90}}) {
    const Pose pose = PoseAt(camera_, board_, u, v, 1000, tx, ty, roll);
    const auto corners = TrueCorners(camera_, board_, pose);
    const ViewDescriptor d = s.Describe(corners);
    // The board centre is the mean of its corners: where the ray was aimed, up to perspective.
    EXPECT_NEAR(d.center_u * size_.width - 0.5, u, 25);
    EXPECT_NEAR(d.center_v * size_.height - 0.5, v, 25);
    // Tilt about one axis at a time is exact up to the lens distortion (not modelled by the
    // nominal pinhole, it bends the homography off-centre by a degree or two).
    const Eigen::Matrix3d r =
        Eigen::AngleAxisd(pose.rvec.norm(), pose.rvec.normalized()).toRotationMatrix();
    const Eigen::Vector3d n = r.col(2);
    EXPECT_NEAR(d.tilt_x_deg, std::atan2(-n.x(), n.z()) / kDeg, 3.0);
    EXPECT_NEAR(d.tilt_y_deg, std::atan2(-n.y(), n.z()) / kDeg, 3.0);
    const ViewDescriptor dn = nominal.Describe(corners);
    EXPECT_NEAR(dn.tilt_x_deg, d.tilt_x_deg, 6);
    EXPECT_NEAR(dn.tilt_y_deg, d.tilt_y_deg, 6);
    if (tx != 0) {
      EXPECT_EQ(dn.tilt_x_deg > 0, tx > 0);
    }
    if (ty != 0) {
      EXPECT_EQ(dn.tilt_y_deg > 0, ty > 0);
    }
  }
}

TEST_F(CaptureSchedulerTest, BorderAndNoBoardAreCounted) {
  CaptureScheduler s(board_, size_);
  BoardDetection border;
  border.failure = DetectionFailure::kTouchesBorder;
  BoardDetection failed;
  failed.failure = DetectionFailure::kRefinementFailed;
  EXPECT_EQ(s.Feed({0, 0.0, ""}, border).rejected, RejectReason::kBorder);
  EXPECT_EQ(s.Feed({1, 0.033, ""}, NoBoard()).rejected, RejectReason::kNoBoard);
  EXPECT_EQ(s.Feed({2, 0.066, ""}, failed).rejected, RejectReason::kDetectionFailed);
  // A timestamp going backwards is refused.
  EXPECT_EQ(s.Feed({3, 0.01, ""}, NoBoard()).rejected, RejectReason::kDetectionFailed);
  const auto g = s.Guidance();
  EXPECT_EQ(g.rejected.at("border"), 1);
  EXPECT_EQ(g.rejected.at("no_board"), 1);
  EXPECT_EQ(g.rejected.at("detection_failed"), 2);
  EXPECT_EQ(g.rejected.at("moving"), 0);
  EXPECT_EQ(g.frames_seen, 4);
}

TEST_F(CaptureSchedulerTest, CentreOnlySequenceIsNotReadyAndNamesTheMissingRegions) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  // Twelve distinct poses, all centred: tilts in every direction, several distances.
  int n = 0;
  for (double dist : {800.0, 1100.0, 1400.0}) {
    for (const auto& [tx, ty] :
         std::vector<std::pair<double, double>>{{0, 0}, {30, 0}, {-30, 0}, {0, 30}, {0, -30}}) {
      f.Hold(camera_, board_, PoseAt(camera_, board_, cu_, cv_, dist, tx, ty), 8, {0.45}, &rng_);
      f.Away();
      ++n;
    }
  }
  const CaptureGuidance g = s.Guidance();
  EXPECT_GE(g.num_kept, 12);
  EXPECT_FALSE(g.ready);
  EXPECT_FALSE(s.IsReady());
  EXPECT_TRUE(g.missing_tilts.empty());  // tilts were shown, what is missing is the periphery
  EXPECT_LT(g.coverage, 0.5);
  EXPECT_LT(g.border_coverage, 0.2);
  // All four image corners and every edge are listed as missing; the centre is not.
  std::set<std::string> names;
  for (const auto& r : g.missing_regions) {
    names.insert(r.name);
    EXPECT_FALSE(r.row >= 2 && r.row <= 3 && r.col >= 3 && r.col <= 4) << r.name;
  }
  for (const char* name :
       {"top-left corner", "top-right corner", "bottom-left corner", "bottom-right corner",
        "top edge", "bottom edge", "left edge", "right edge"}) {
    EXPECT_TRUE(names.count(name)) << name;
  }
  bool listed = false;
  for (const auto& m : g.missing) listed = listed || m == "region r0c0 (top-left corner)";
  EXPECT_TRUE(listed);
  // The suggestion points at a missing image corner.
  ASSERT_TRUE(g.next_pose.valid);
  const bool near_corner = (g.next_pose.center_u_px < size_.width / 8.0 ||
                            g.next_pose.center_u_px > size_.width * 7 / 8.0) &&
                           (g.next_pose.center_v_px < size_.height / 6.0 ||
                            g.next_pose.center_v_px > size_.height * 5 / 6.0);
  EXPECT_TRUE(near_corner) << g.next_pose.text;
  EXPECT_NE(g.next_pose.text.find("corner"), std::string::npos) << g.next_pose.text;
  const nlohmann::json j = g;
  EXPECT_FALSE(j["ready"].get<bool>());
  EXPECT_EQ(j["missing_regions"].size(), g.missing_regions.size());
}

// Poses that cover the image: 3 x 3 positions, near and far, tilted four ways.
std::vector<Pose> CoveringPoses(const CameraIntrinsics& camera, const ImageSize& size,
                                const BoardSpec& board) {
  std::vector<Pose> poses;
  const double us[] = {0.2, 0.5, 0.8}, vs[] = {0.2, 0.5, 0.8};
  const double tilts[][2] = {{30, 0}, {-30, 0}, {0, 30}, {0, -30}, {0, 0}};
  int k = 0;
  for (double v : vs) {
    for (double u : us) {
      const double* t = tilts[k % 5];
      const double dist = (k % 2) ? 1300.0 : 850.0;
      // As far towards the corner as the board fits (15 px margin), else nearer the centre.
      Pose p;
      for (double s = 1.6; s >= 0.0; s -= 0.05) {
        p = PoseAt(camera, board, (0.5 + (u - 0.5) * s) * size.width,
                   (0.5 + (v - 0.5) * s) * size.height, dist, t[0], t[1]);
        if (BoardInsideImage(camera, size, board, p, 1.0, 15.0)) break;
      }
      poses.push_back(p);
      ++k;
    }
  }
  // The four image corners with a far, untilted board (small enough to reach into them).
  for (double v : {0.0, 1.0}) {
    for (double u : {0.0, 1.0}) {
      for (double s = 1.0; s >= 0.0; s -= 0.02) {
        const Pose p = PoseAt(camera, board, (0.5 + (u - 0.5) * s) * size.width,
                              (0.5 + (v - 0.5) * s) * size.height, 1300, 0, 0);
        if (!BoardInsideImage(camera, size, board, p, 1.0, 15.0)) continue;
        poses.push_back(p);
        break;
      }
    }
  }
  return poses;
}

TEST_F(CaptureSchedulerTest, CoveringSequenceBecomesReady) {
  CaptureSchedulerOptions o;
  CaptureScheduler s(board_, size_, o);
  Feeder f(&s);
  for (const Pose& p : CoveringPoses(camera_, size_, board_)) {
    ASSERT_TRUE(BoardInsideImage(camera_, size_, board_, p, 1.0, 10.0));
    f.Hold(camera_, board_, p, 8, {0.45}, &rng_);
    f.Away();
  }
  const auto g = s.Guidance();
  EXPECT_EQ(g.num_kept, 13);
  EXPECT_TRUE(g.ready) << nlohmann::json(g).dump(1);
  EXPECT_TRUE(g.missing.empty());
  EXPECT_FALSE(g.next_pose.valid);
  // Readiness waits for an intermediate calibration's uncertainty when asked to.
  o.max_focal_std_fraction = 0.001;
  o.max_principal_std_px = 1.0;
  std::string error;
  nlohmann::json doc = s.SessionToJson();
  doc["options"] = o;
  auto strict = CaptureScheduler::FromSessionJson(doc, &error);
  ASSERT_TRUE(strict) << error;
  EXPECT_FALSE(strict->IsReady());
  strict->SetCalibrationUncertainty(0.002, 0.5);
  EXPECT_FALSE(strict->IsReady());
  strict->SetCalibrationUncertainty(0.0005, 0.5);
  EXPECT_TRUE(strict->IsReady());

  // From an intermediate calibration of the kept views (what the daemon runs): 13 views of
  // 88 corners with 0.03 px noise pin fx to well under 0.1% and the principal point to a
  // fraction of a pixel.
  auto fresh = CaptureScheduler::FromSessionJson(doc, &error);
  ASSERT_TRUE(fresh) << error;
  EXPECT_TRUE(fresh->NeedsCalibrationUncertainty());
  EXPECT_LT(fresh->focal_std_fraction(), 0.0);  // nothing reported yet
  const CalibrationResult r =
      Calibrate(fresh->ToCalibrationData(), CaptureScheduler::IntermediateCalibrationOptions());
  ASSERT_TRUE(r.usable) << r.error;
  ASSERT_TRUE(fresh->SetCalibrationUncertainty(r));
  EXPECT_NEAR(fresh->focal_std_fraction(),
              std::max(r.uncertainty.StdOf("fx") / r.intrinsics.fx_px,
                       r.uncertainty.StdOf("fy") / r.intrinsics.fy_px),
              1e-15);
  EXPECT_GT(fresh->focal_std_fraction(), 0.0);
  EXPECT_LT(fresh->focal_std_fraction(), 0.001);
  EXPECT_GT(fresh->principal_std_px(), 0.0);
  EXPECT_LT(fresh->principal_std_px(), 1.0);
  EXPECT_TRUE(fresh->IsReady()) << nlohmann::json(fresh->Guidance()).dump(1);
  // A result without uncertainty changes nothing.
  CalibrationResult unusable;
  EXPECT_FALSE(fresh->SetCalibrationUncertainty(unusable));
  EXPECT_TRUE(fresh->IsReady());
  EXPECT_TRUE(CaptureScheduler(board_, size_, o).NeedsCalibrationUncertainty());
  EXPECT_FALSE(CaptureScheduler(board_, size_).NeedsCalibrationUncertainty());
}

// What LocateBoard gives for the same frame: the corners without the fit or a sharpness.
BoardDetection LocatedOnly(BoardDetection d) {
  d.located_only = true;
  d.sharpness_per_px = 0.0;
  return d;
}

TEST_F(CaptureSchedulerTest, NeedsRefinementOnlyWhereTheFrameCanBeKept) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  const Pose pose = PoseAt(camera_, board_, cu_, cv_, 900, 25, 0);
  auto frame = [&](uint64_t id) { return CaptureFrame{id, id / f.fps, ""}; };
  // Nothing kept yet: every still frame can be.
  const BoardDetection first = Detect(camera_, board_, pose, 0.45, &rng_);
  EXPECT_TRUE(s.NeedsRefinement(frame(0), first.corners_px));
  f.Hold(camera_, board_, pose, 8, {0.45}, &rng_);
  ASSERT_EQ(f.kept.size(), 1u);
  // The rest of a decided hold cannot be kept.
  const BoardDetection more = Detect(camera_, board_, pose, 0.45, &rng_);
  EXPECT_FALSE(s.NeedsRefinement(frame(f.next_id), more.corners_px));
  f.Away();
  // A new hold at the kept pose: not from its first frame on; fed located-only, every frame
  // is a duplicate and none is pending.
  const int duplicates_before = s.rejected().at(RejectReason::kDuplicate);
  for (int i = 0; i < 6; ++i) {
    const BoardDetection d = Detect(camera_, board_, pose, 0.45, &rng_);
    ASSERT_FALSE(s.NeedsRefinement(frame(f.next_id), d.corners_px)) << "frame " << i;
    const FrameDecision decision = f.Feed(LocatedOnly(d));
    EXPECT_EQ(decision.rejected, RejectReason::kDuplicate);
    EXPECT_FALSE(decision.pending);
  }
  EXPECT_EQ(s.rejected().at(RejectReason::kDuplicate), duplicates_before + 6);
  // Moving 3 px since the previous frame, located-only like it: moving, the hold ends.
  BoardDetection moved = LocatedOnly(Detect(camera_, board_, pose, 0.45, &rng_));
  for (auto& c : moved.corners_px) c += Eigen::Vector2d(3.0, 0.0);
  EXPECT_FALSE(s.NeedsRefinement(frame(f.next_id), moved.corners_px)) << "the hold is decided";
  EXPECT_EQ(f.Feed(moved).rejected, RejectReason::kMoving);
  // Out of order.
  EXPECT_FALSE(s.NeedsRefinement(frame(0), more.corners_px));
  // A wrong corner count: Feed's to reject.
  EXPECT_TRUE(s.NeedsRefinement(frame(f.next_id), {Eigen::Vector2d(1, 1)}));
  f.Away();
  // Another pose is new again, and once its run has a pending frame the run needs the fit
  // even if it drifts towards a kept pose.
  const Pose other = PoseAt(camera_, board_, cu_, cv_, 900, -25, 0);
  const BoardDetection o = Detect(camera_, board_, other, 0.45, &rng_);
  EXPECT_TRUE(s.NeedsRefinement(frame(f.next_id), o.corners_px));
  f.Feed(o);
  EXPECT_TRUE(
      s.NeedsRefinement(frame(f.next_id), Detect(camera_, board_, other, 0.45, &rng_).corners_px));
  // A gap longer than max_gap_s ends the run and the last corners: judged afresh.
  f.Away();
  EXPECT_FALSE(s.NeedsRefinement(frame(f.next_id + 100), more.corners_px));
}

TEST_F(CaptureSchedulerTest, FittingOnlyWhereNeededKeepsTheSameViews) {
  // Two schedulers see the same frames: one gets every detection fitted, the other the fit
  // only where NeedsRefinement asks for it (the daemon's capture path). The covering poses,
  // each held twice (the second hold is at a kept pose), with moves between.
  CaptureScheduler all(board_, size_), asked(board_, size_);
  Feeder fa(&all), fb(&asked);
  int fits = 0, frames = 0;
  auto feed_both = [&](const BoardDetection& d) {
    fa.Feed(d);
    ++frames;
    const CaptureFrame next{fb.next_id, fb.next_id / fb.fps, ""};
    if (!d.found || asked.NeedsRefinement(next, d.corners_px)) {
      fits += d.found ? 1 : 0;
      fb.Feed(d);
    } else {
      fb.Feed(LocatedOnly(d));
    }
  };
  for (const Pose& p : CoveringPoses(camera_, size_, board_)) {
    for (int hold = 0; hold < 2; ++hold) {
      for (int i = 0; i < 8; ++i) feed_both(Detect(camera_, board_, p, 0.45, &rng_));
      for (int i = 0; i < 3; ++i) feed_both(NoBoard());
    }
  }
  ASSERT_EQ(fa.kept.size(), 13u);
  ASSERT_EQ(fb.kept.size(), fa.kept.size());
  for (size_t i = 0; i < fa.kept.size(); ++i) {
    EXPECT_EQ(fb.kept[i].frame_id, fa.kept[i].frame_id);
    EXPECT_EQ(fb.kept[i].averaged_frame_ids, fa.kept[i].averaged_frame_ids);
    EXPECT_EQ(fb.kept[i].corners_px, fa.kept[i].corners_px);
  }
  EXPECT_EQ(asked.rejected(), all.rejected());
  EXPECT_EQ(all.IsReady(), asked.IsReady());
  // The fit ran for the first hold of each pose (up to its decision) only.
  const int board_frames = 13 * 2 * 8;
  EXPECT_LT(fits, board_frames / 2 + 1) << fits << " fits for " << board_frames << " frames";
  EXPECT_GE(fits, 13 * CaptureSchedulerOptions().min_still_frames);
}

TEST_F(CaptureSchedulerTest, SessionRoundTripsThroughJson) {
  CaptureScheduler s(board_, size_);
  Feeder f(&s);
  const auto poses = CoveringPoses(camera_, size_, board_);
  for (int i = 0; i < 4; ++i) {
    f.Hold(camera_, board_, poses[i], 8, {0.45}, &rng_);
    f.Away();
  }
  ASSERT_EQ(s.kept().size(), 4u);
  const std::string text = s.SessionToJson().dump();
  std::string error;
  auto loaded = CaptureScheduler::FromSessionJson(nlohmann::json::parse(text), &error);
  ASSERT_TRUE(loaded) << error;
  ASSERT_EQ(loaded->kept().size(), 4u);
  for (size_t i = 0; i < 4; ++i) {
    EXPECT_EQ(loaded->kept()[i].frame_id, s.kept()[i].frame_id);
    EXPECT_EQ(loaded->kept()[i].image, s.kept()[i].image);
    EXPECT_EQ(loaded->kept()[i].reason, s.kept()[i].reason);
    EXPECT_EQ(loaded->kept()[i].corners_px, s.kept()[i].corners_px);
    EXPECT_EQ(loaded->kept()[i].averaged_frame_ids, s.kept()[i].averaged_frame_ids);
    EXPECT_DOUBLE_EQ(loaded->kept()[i].descriptor.tilt_x_deg, s.kept()[i].descriptor.tilt_x_deg);
  }
  EXPECT_EQ(nlohmann::json(loaded->Guidance()), nlohmann::json(s.Guidance()));
  // The restored session goes on where it stopped: the same pose again is a duplicate.
  Feeder g(&*loaded);
  g.next_id = 1000;
  g.Hold(camera_, board_, poses[0], 8, {0.45}, &rng_);
  EXPECT_TRUE(g.kept.empty());

  // Malformed documents name what is wrong.
  nlohmann::json bad = nlohmann::json::parse(text);
  bad["schema"] = "x";
  EXPECT_FALSE(CaptureScheduler::FromSessionJson(bad, &error));
  EXPECT_EQ(error, "capture session: schema: must be \"calibd.capture_session/1\", got \"x\"");
  bad = nlohmann::json::parse(text);
  bad["views"][1]["corners_px"].erase(0);
  EXPECT_FALSE(CaptureScheduler::FromSessionJson(bad, &error));
  EXPECT_EQ(error, "capture session: views[1].corners_px: 87 corners, the board has 88");
  bad = nlohmann::json::parse(text);
  bad["options"]["min_views"] = 0;
  EXPECT_FALSE(CaptureScheduler::FromSessionJson(bad, &error));
  EXPECT_EQ(error, "capture session: options: capture.min_views = 0: must be >= 1");
  bad = nlohmann::json::parse(text);
  bad["views"][0]["averaged_frame_ids"].erase(0);
  EXPECT_FALSE(CaptureScheduler::FromSessionJson(bad, &error));
  EXPECT_EQ(error.rfind("capture session: views[0].averaged_frame_ids: ", 0), 0u) << error;
  bad = nlohmann::json::parse(text);  // a session from before the ids were kept
  for (auto& v : bad["views"]) v.erase("averaged_frame_ids");
  const auto old = CaptureScheduler::FromSessionJson(bad, &error);
  ASSERT_TRUE(old) << error;
  EXPECT_EQ(old->kept()[0].averaged_frame_ids, std::vector<std::uint64_t>{old->kept()[0].frame_id});
}

}  // namespace
}  // namespace calibd
