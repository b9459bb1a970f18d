#include "core/motion_prefilter.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>

#include <opencv2/imgproc.hpp>

#include "core/internal/option_checks.h"

namespace calibd {
namespace {

[[noreturn]] void Die(const std::string& what) {
  std::fprintf(stderr, "%s:%d: MotionPrefilter: %s\n", __FILE__, __LINE__, what.c_str());
  std::abort();
}

}  // namespace

std::vector<std::string> MotionPrefilterOptions::Validate() const {
  internal::OptionChecks c("prefilter.");
  c.Require(reduction >= 1 && reduction <= 64, "reduction", reduction, "must be in [1, 64]");
  c.Require(threshold > 0 && std::isfinite(threshold), "threshold", threshold, "must be > 0");
  c.Require(changed_fraction > 0 && changed_fraction < 1, "changed_fraction", changed_fraction,
            "must be in (0, 1)");
  return c.Take();
}

MotionPrefilter::MotionPrefilter(const MotionPrefilterOptions& options) : options_(options) {
  const auto errors = options.Validate();
  if (!errors.empty()) Die("invalid prefilter options: " + errors.front());
}

bool MotionPrefilter::Changed(const cv::Mat& image, double* changed_fraction_out) {
  if (changed_fraction_out) *changed_fraction_out = 0.0;
  if (image.empty() || image.channels() != 1 ||
      (image.depth() != CV_8U && image.depth() != CV_16U)) {
    previous_.release();
    return false;
  }
  cv::Mat eight = image;
  if (image.depth() == CV_16U) {
    double max_value = 0;
    cv::minMaxLoc(image, nullptr, &max_value);
    image.convertTo(eight, CV_8U, max_value > 0 ? 255.0 / max_value : 1.0);
  }
  const int r = options_.reduction;
  const int out_w = image.cols / r, out_h = image.rows / r;
  cv::Mat reduced;
  if (r == 1) {
    reduced = eight.clone();
  } else if (out_w == 0 || out_h == 0) {  // smaller than one block: one mean per axis
    cv::resize(eight, reduced, cv::Size(std::max(1, out_w), std::max(1, out_h)), 0, 0,
               cv::INTER_AREA);
  } else {
    // The last image.cols % r columns and image.rows % r rows are left out, so that every
    // reduced pixel is the mean of an exact r x r block: OpenCV's INTER_AREA then takes its
    // fast path for integer factors (1234 rows / 8 is not one: its general area weights took
    // 5.1 ms per 1624 x 1234 frame, the block means 1.1 ms), and a power of two is reduced by
    // halving (2 x 2 means, each rounded to 8 bits: 0.23 ms for r = 8).
    cv::Mat block = eight(cv::Rect(0, 0, out_w * r, out_h * r));
    if ((r & (r - 1)) == 0) {
      for (int f = r; f > 1; f /= 2) {
        cv::Mat half;
        cv::resize(block, half, cv::Size(block.cols / 2, block.rows / 2), 0, 0, cv::INTER_AREA);
        block = half;
      }
      reduced = block;
    } else {
      cv::resize(block, reduced, cv::Size(out_w, out_h), 0, 0, cv::INTER_AREA);
    }
  }
  bool changed = false;
  if (!previous_.empty() && previous_.size() == reduced.size()) {
    const double fraction = ChangedFraction(reduced, previous_);
    if (changed_fraction_out) *changed_fraction_out = fraction;
    changed = fraction > options_.changed_fraction;
  }
  previous_ = reduced;
  return changed;
}

double MotionPrefilter::ChangedFraction(const cv::Mat& a, const cv::Mat& b) const {
  cv::Mat diff;
  cv::absdiff(a, b, diff);
  return static_cast<double>(cv::countNonZero(diff > options_.threshold)) / diff.total();
}

bool MotionPrefilter::LastDiffersFrom(const cv::Mat& reference) const {
  if (previous_.empty() || reference.empty() || reference.size() != previous_.size() ||
      reference.type() != previous_.type()) {
    return true;
  }
  return ChangedFraction(previous_, reference) > options_.changed_fraction;
}

}  // namespace calibd
