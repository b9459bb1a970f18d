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
  cv::Mat reduced;
  if (r > 1) {
    cv::resize(eight, reduced, cv::Size(std::max(1, image.cols / r), std::max(1, image.rows / r)),
               0, 0, cv::INTER_AREA);
  } else {
    reduced = eight.clone();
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
