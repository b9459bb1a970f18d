// Runs a rendered hand-held sequence (tools/render/handheld_sequence.h) through the capture
// path exactly as the daemon does live (core/capture_scheduler.h: motion prefilter, detection
// with the default DetectorOptions for the frames that pass, the scheduler), and collects,
// for comparison, the view sets a person or a naive tool would have calibrated on:
//  - every: every frame in which the board is detected, moving and out-of-focus ones
//    included (frames the prefilter skipped are detected here too, by a search at about
//    400 px width, which costs 2-5x less on a blurred frame);
//  - hand-picked, stillest: for every in-focus hold, the one frame whose exposure the board
//    moved least in (from the ground truth: the best single frame a person could pick);
//  - hand-picked, middle: for every in-focus hold, its middle frame (what a person scrubbing
//    through the recording would pick).
// Shared by tests/core/capture_scheduler_test.cpp and bench/capture_accuracy_bench.cpp.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "core/calibration_data.h"
#include "core/capture_scheduler.h"
#include "tools/render/handheld_sequence.h"

namespace calibd {

struct CaptureExperiment {
  std::optional<CaptureScheduler> scheduler;  // after the last frame and Flush()
  CalibrationData every;
  CalibrationData hand_stillest;
  CalibrationData hand_middle;
  // hand_stillest restricted to the holds the scheduler kept a view of: the same poses, so
  // the two differ only by which frames (and how many, averaged) stand for each pose.
  CalibrationData hand_stillest_same_holds;
  int num_every_moving = 0;     // frames in `every` that were moving (between poses)
  int num_every_defocused = 0;  // frames in `every` from an out-of-focus hold
  int num_every_smeared = 0;    // held frames in `every` smeared by more than 0.25 px
  int num_prefiltered = 0;      // frames the motion prefilter flagged
  // Flagged frames of a hold whose predecessor was of the same hold (and in view): a held
  // frame the prefilter should not have flagged.
  int num_held_prefiltered = 0;
  int num_in_focus_holds = 0;
  // Corner accuracy against the truth at mid-exposure, RMS px over every corner of the set's
  // views: the scheduler's kept views (each against the mean truth of the frames it
  // averaged) and the two hand-picked sets.
  double kept_corner_rms_px = 0.0;
  double stillest_corner_rms_px = 0.0;
  double middle_corner_rms_px = 0.0;
  // Per frame, the scheduler's final word: kept, or why it was rejected.
  std::vector<bool> frame_kept;
  std::vector<RejectReason> frame_reason;
};

// `count` poses from GenerateViews(views) (drawing more as needed) of which no two are
// within `margin` x the scheduler's novelty steps of each other on every axis at once
// (position_step, size_step, tilt_step_deg; ground-truth descriptors): the distinct poses an
// operator following the guidance shows. margin >= 1 keeps them clear of the thresholds, so
// corner noise cannot make one a duplicate. Empty, with *error set, when they cannot be found.
std::vector<Pose> DistinctPoses(const CameraIntrinsics& camera, const ImageSize& image_size,
                                const BoardSpec& board, ViewGeneratorOptions views, int count,
                                const CaptureSchedulerOptions& scheduler_options, double margin,
                                double margin_squares, std::string* error);

// Renders every frame of `seq` in order. The view names are the frame indices.
CaptureExperiment RunCaptureExperiment(HandheldSequence& seq,
                                       const CaptureSchedulerOptions& scheduler_options = {},
                                       const MotionPrefilterOptions& prefilter_options = {});

}  // namespace calibd
