#include "daemon/verification_runner.h"

#include <spdlog/spdlog.h>

#include "core/verification.h"
#include "daemon/service_status.h"
#include "daemon/state_store.h"

namespace calibd {

using nlohmann::json;

VerificationRunner::VerificationRunner(const Options& options, StateStore* store,
                                       EventQueue* events)
    : options_(options), store_(store), events_(events) {}

void VerificationRunner::RestoreLocked(std::vector<protocol::VerificationSummary> trend) {
  trend_ = std::move(trend);
  if (!trend_.empty()) latest_ = trend_.back();
}

void VerificationRunner::BeginRequestLocked(std::shared_ptr<const CalibrationDocument> active) {
  active_ = std::move(active);
  scheduler_.reset();
  trigger_ = "request";
}

void VerificationRunner::CancelLocked() {
  scheduler_.reset();
  active_.reset();
  trigger_.clear();
}

bool VerificationRunner::PeriodicDueLocked(bool state_allows, bool has_active) const {
  if (options_.every_s <= 0.0 || !has_active || !state_allows) return false;
  return last_ == std::chrono::steady_clock::time_point{} ||
         std::chrono::steady_clock::now() - last_ >=
             std::chrono::duration<double>(options_.every_s);
}

bool VerificationRunner::FeedLocked(bool requested,
                                    std::shared_ptr<const CalibrationDocument> active,
                                    const CaptureFrame& frame, const ImageSize& size, bool moving,
                                    const BoardDetection& detection) {
  if (!requested && trigger_ != "periodic") {
    // A periodic verification starts, on the active calibration as `verify` does.
    if (!active) {
      spdlog::error("periodic verification: no calibration is active");
      last_ = std::chrono::steady_clock::now();
      return false;
    }
    active_ = std::move(active);
    scheduler_.reset();
    trigger_ = "periodic";
  }
  if (!active_) {  // not expected: a verification runs only with a calibration
    FinishLocked(FailedVerificationSummary("no calibration is active", UtcNowIso()));
    return true;
  }
  const ImageSize active_size = active_->image_size;
  if (!scheduler_) {
    if (!(size == active_size)) {
      FinishLocked(FailedVerificationSummary(
          "frames are " + std::to_string(size.width) + "x" + std::to_string(size.height) +
              " but the active calibration is for " + std::to_string(active_size.width) + "x" +
              std::to_string(active_size.height),
          UtcNowIso()));
      return true;
    }
    if (options_.charuco) {
      scheduler_.emplace(*options_.charuco, size, options_.capture);
    } else {
      scheduler_.emplace(options_.board, size, options_.capture);
    }
  }
  const FrameDecision d =
      moving ? scheduler_->FeedMoving(frame) : scheduler_->Feed(frame, detection);
  if (!d.kept) return false;
  const int kept = static_cast<int>(scheduler_->kept().size());
  spdlog::info("verification: kept fresh view {} of {}", kept, options_.views);
  events_->Queue("view", VerificationViewEventData(*d.kept, kept));
  if (kept < options_.views) return false;
  const CalibrationData fresh = scheduler_->ToCalibrationData();
  const VerificationResult r = VerifyCalibration(*active_, fresh, VerificationOptions{});
  FinishLocked(VerificationSummaryOf(r, UtcNowIso(), kept, trigger_));
  return true;
}

void VerificationRunner::FinishLocked(protocol::VerificationSummary summary) {
  scheduler_.reset();
  active_.reset();
  trigger_.clear();
  last_ = std::chrono::steady_clock::now();
  ++counts_[summary.verdict.value_or(kUndecidedVerification)];
  if (!summary.verdict) {  // it could not decide
    spdlog::error("verification failed: {}", summary.error.value_or(""));
  } else {
    spdlog::info("verification: {} ({} fresh views)", *summary.verdict, summary.views.value_or(0));
    // The trend: every verification's summary, newest last, kept by the state store.
    trend_.push_back(summary);
    if (trend_.size() > kMaxVerificationTrendEntries) {
      trend_.erase(
          trend_.begin(),
          trend_.begin() + static_cast<long>(trend_.size() - kMaxVerificationTrendEntries));
    }
    std::vector<json> entries(trend_.begin(), trend_.end());  // the file's codec
    std::string write_error;
    if (!store_->SaveVerificationTrend(entries, &write_error)) {
      spdlog::error("cannot save the verification trend: {}", write_error);
    }
  }
  events_->Queue("drift", summary);
  latest_ = std::move(summary);
}

std::optional<std::pair<int, int>> VerificationRunner::ProgressLocked() const {
  if (!scheduler_) return std::nullopt;
  return std::make_pair(static_cast<int>(scheduler_->kept().size()), options_.views);
}

}  // namespace calibd
