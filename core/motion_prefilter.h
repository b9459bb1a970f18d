// The motion prefilter: frames whose image changed since the previous one skip detection.
#pragma once

#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace calibd {

// A cheap test for "the image changed since the previous frame", run before detection so
// that frames with a moving board cost well under a ms (see BM_PrefilterOnly in
// bench/capture_scheduler_bench.cpp) instead of a detection (cv::findChessboardCorners takes
// up to 0.2-2 s on a motion-blurred board it does not find). Both frames are reduced by `reduction`
// (means of reduction x reduction blocks, which average the noise away; the last
// cols % reduction columns and rows % reduction rows are left out) and compared pixel by pixel:
// the frame is
// `changed` when more than changed_fraction of the reduced pixels differ by more than threshold
// grey levels (8-bit scale; 16-bit frames are scaled by their maximum, as the detector does). The
// defaults never flag a held (still) frame of the rendered test sequences and flag the fast part of
// every move; slow motion that passes gets the scheduler's precise corner-motion test.
struct MotionPrefilterOptions {
  int reduction = 8;                // in [1, 64]
  double threshold = 16.0;          // grey levels, > 0
  double changed_fraction = 0.005;  // in (0, 1)
  std::vector<std::string> Validate() const;
};

class MotionPrefilter {
 public:
  explicit MotionPrefilter(const MotionPrefilterOptions& options = MotionPrefilterOptions());
  // True when `image` (CV_8UC1 or CV_16UC1) differs from the previous image given by more
  // than the options allow; false for the first image, after a size change, or after Reset().
  // *changed_fraction_out, when given, receives the measured fraction.
  bool Changed(const cv::Mat& image, double* changed_fraction_out = nullptr);
  void Reset() { previous_.release(); }

  // The reduced image of the last frame given to Changed() (empty before the first), to keep
  // as a reference; and whether that frame differs from such a reference by the same test.
  // A frame is compared with a fixed reference rather than with its predecessor when a slow
  // drift, each step under the threshold, must still count: frames unchanged since the one
  // last detected need no new detection (daemon/capture_pipeline.cpp).
  const cv::Mat& LastReduced() const { return previous_; }
  bool LastDiffersFrom(const cv::Mat& reference) const;

 private:
  double ChangedFraction(const cv::Mat& a, const cv::Mat& b) const;

  MotionPrefilterOptions options_;
  cv::Mat previous_;  // reduced, CV_8UC1
};

}  // namespace calibd
