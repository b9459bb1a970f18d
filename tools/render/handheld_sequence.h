// Hand-held capture sequences with per-frame ground truth, for testing the capture scheduler
// (core/capture_scheduler.h) the way an operator would use it: the board is held still at a
// pose for several frames, moved to the next pose (motion blur while it moves), and now and
// then taken out of the field of view on the way.
//
// Timeline, in frame units (frame i's exposure opens at time i and lasts exposure_fraction of
// the frame interval):
//  - hold p: hold_frames frames whose exposures see pose p (exactly, or shaken by the tremor
//    below; moving = false);
//  - then move_frames frames during which the board travels to pose p + 1 along a smooth
//    ease-in/ease-out path (slerp on rotation, linear on translation, smoothstep in time). The
//    path starts when the last held exposure closes and ends when the next hold's first
//    exposure opens, so every transition frame is exposed while the board moves
//    (moving = true, rendered with RenderBoardView's motion blur from the pose at exposure
//    start to the pose at exposure end);
//  - with probability out_of_view_probability a transition leaves the image instead: the
//    board slides sideways out of view over move_frames frames, stays away for
//    out_of_view_frames frames (still, not in view), and slides from there to pose p + 1 over
//    move_frames frames.
// Hand tremor (tremor_px > 0): while a pose is held the board shakes about it, as a hand does:
// a translation parallel to the image plane, each axis a sinusoid of random phase at a random
// frequency in [0.7, 1.3] x tremor_hz, scaled so the board's image moves by tremor_px RMS.
// Each held frame is then exposed while the board moves a little (rendered with motion
// blur), so held frames differ in position and smear, and the sharpest frame of a hold is the
// one exposed when the hand was slowest. Without tremor, held frames of one pose differ only
// by their noise.
// Defocus: with probability defocus_probability a hold is out of focus (the operator held the
// board too close): its frames get the optical blur sqrt(blur^2 + defocus_sigma_px^2).
// Every frame is rendered without noise from the same RenderOptions::seed (so the background
// texture stays put between frames, as a real background does), then gets its own seeded
// Gaussian noise (RenderOptions::noise_sigma, seed ViewRenderSeed(render.seed, index)) before
// rounding; a held pose without tremor is rendered once and cached. Noise is thus added to the
// rounded noise-free image (one extra rounding, <= 0.5 grey levels).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "core/board.h"
#include "core/camera_model.h"
#include "core/charuco_board.h"
#include "tools/render/board_renderer.h"

namespace calibd {

struct HandheldSequenceOptions {
  // Poses held, in order. Empty (default): num_poses poses from GenerateViews(views).
  std::vector<Pose> poses;
  // Number of generated poses when `poses` is empty, >= 1.
  int num_poses = 8;
  // Generator settings for the poses (views.num_views is replaced by num_poses).
  ViewGeneratorOptions views;
  // Frames per held pose, >= 1.
  int hold_frames = 8;
  // Frames per transition between poses (and per slide out of / into view), >= 1.
  int move_frames = 6;
  // Probability that a transition leaves the field of view, in [0, 1].
  double out_of_view_probability = 0.25;
  // Frames with the board out of view on such a transition, >= 1.
  int out_of_view_frames = 4;
  // Frame rate, fps, > 0 (only sets the timestamps).
  double fps = 30.0;
  // Fraction of the frame interval the shutter is open, in (0, 1].
  double exposure_fraction = 0.5;
  // Hand tremor during holds: RMS image displacement of the board, px, >= 0 (0 = perfectly
  // still), and its typical frequency, Hz, > 0 (physiological tremor: 8-12 Hz).
  double tremor_px = 0.0;
  double tremor_hz = 9.0;
  // Probability that a hold is out of focus, in [0, 1], and its extra blur, px, > 0.
  double defocus_probability = 0.0;
  double defocus_sigma_px = 2.5;
  // How frames are drawn (its seed is the base seed of every frame's noise).
  RenderOptions render;
  // Set: the frames show this ChArUco board (RenderCharucoView), whose chessboard equivalent
  // must be the sequence's `board` (the corners, motion and truth are the board's); its
  // poses may run partly out of the image (in_view is then false). Empty: the chessboard.
  std::optional<CharucoBoardSpec> charuco;
  // Seeds the out-of-view choices, the exits' directions, the tremor and the defocused holds.
  std::uint64_t seed = 1;

  // Every violated rule, one line each ("handheld.hold_frames = 0: must be >= 1"); includes
  // the render and view-generator options' rules.
  std::vector<std::string> Validate() const;
};

// Ground truth of one frame.
struct HandheldFrameTruth {
  int index = 0;             // frame number, from 0
  double timestamp_s = 0.0;  // exposure start, index / fps
  // Pose at exposure start and end (equal unless moving).
  Pose pose_start;
  Pose pose_end;
  // The board travelled during the exposure (between poses, or out of / into view); a held
  // frame with tremor is not `moving`, see motion_px.
  bool moving = false;
  bool in_view =
      false;      // the whole board (squares and margin) inside the image at exposure start and end
  int hold = -1;  // index of the held pose (into HandheldSequence::poses), -1 while moving or away
  // Largest displacement of any inner corner during the exposure, px (0 when perfectly still;
  // the tremor's smear for a held frame).
  double motion_px = 0.0;
  // Optical blur sigma the frame was drawn with, px, and whether its hold is out of focus.
  double blur_sigma_px = 0.0;
  bool defocused = false;
};

class HandheldSequence {
 public:
  // Plans the sequence (no rendering). On invalid options or poses that cannot be generated,
  // frames() is empty and error() says why.
  HandheldSequence(const CameraIntrinsics& camera, const ImageSize& image_size,
                   const BoardSpec& board, const HandheldSequenceOptions& options);

  const std::string& error() const { return error_; }
  const std::vector<Pose>& poses() const { return poses_; }
  const std::vector<HandheldFrameTruth>& frames() const { return frames_; }
  int NumFrames() const { return static_cast<int>(frames_.size()); }
  const CameraIntrinsics& camera() const { return camera_; }
  const ImageSize& image_size() const { return image_size_; }
  const BoardSpec& board() const { return board_; }

  // Renders frame `index` (CV_8UC1), deterministically from the options' seeds. Rendering
  // frames in order is cheapest (a held pose's noise-free image is cached). Aborts on an
  // index out of range (programmer error).
  cv::Mat Render(int index);

 private:
  CameraIntrinsics camera_;
  ImageSize image_size_;
  BoardSpec board_;
  HandheldSequenceOptions options_;
  std::string error_;
  std::vector<Pose> poses_;
  std::vector<HandheldFrameTruth> frames_;
  std::vector<bool> defocused_;  // per hold
  int cached_hold_ = -1;
  cv::Mat cached_clean_;
};

}  // namespace calibd
