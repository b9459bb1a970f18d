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

void VerificationRunner::RestoreLocked(std::vector<json> trend) {
  trend_ = std::move(trend);
  if (!trend_.empty()) latest_ = trend_.back();
}

bool VerificationRunner::BeginRequestLocked(const json& active, std::string* error) {
  if (!CalibrationDocumentFromJson(active, &active_document_, error)) return false;
  active_size_ = active_document_.image_size;
  scheduler_.reset();
  trigger_ = "request";
  return true;
}

void VerificationRunner::CancelLocked() {
  scheduler_.reset();
  trigger_.clear();
}

bool VerificationRunner::PeriodicDueLocked(bool state_allows, bool has_active) const {
  if (options_.every_s <= 0.0 || !has_active || !state_allows) return false;
  return last_ == std::chrono::steady_clock::time_point{} ||
         std::chrono::steady_clock::now() - last_ >=
             std::chrono::duration<double>(options_.every_s);
}

bool VerificationRunner::FeedLocked(bool requested, const json* active, const CaptureFrame& frame,
                                    const ImageSize& size, bool moving,
                                    const BoardDetection& detection) {
  if (!requested && trigger_ != "periodic") {
    // A periodic verification starts: it reads the active calibration as `verify` does.
    std::string error;
    if (active == nullptr || !CalibrationDocumentFromJson(*active, &active_document_, &error)) {
      if (error.empty()) error = "no calibration is active";
      spdlog::error("periodic verification: the active calibration cannot be read: {}", error);
      last_ = std::chrono::steady_clock::now();
      return false;
    }
    active_size_ = active_document_.image_size;
    scheduler_.reset();
    trigger_ = "periodic";
  }
  if (!scheduler_) {
    if (!(size == active_size_)) {
      FinishLocked(nullptr,
                   "frames are " + std::to_string(size.width) + "x" + std::to_string(size.height) +
                       " but the active calibration is for " + std::to_string(active_size_.width) +
                       "x" + std::to_string(active_size_.height));
      return true;
    }
    scheduler_.emplace(options_.board, size, options_.capture);
  }
  const FrameDecision d =
      moving ? scheduler_->FeedMoving(frame) : scheduler_->Feed(frame, detection);
  if (!d.kept) return false;
  const int kept = static_cast<int>(scheduler_->kept().size());
  spdlog::info("verification: kept fresh view {} of {}", kept, options_.views);
  events_->Queue("view", VerificationViewEventData(*d.kept, kept));
  if (kept < options_.views) return false;
  const CalibrationData fresh = scheduler_->ToCalibrationData();
  const VerificationResult r = VerifyCalibration(active_document_, fresh, VerificationOptions{});
  json doc = r;
  doc["verified_at"] = UtcNowIso();
  doc["views"] = kept;
  doc["trigger"] = trigger_;
  FinishLocked(doc, r.usable ? "" : r.error);
  return true;
}

void VerificationRunner::FinishLocked(const json& result, const std::string& error) {
  scheduler_.reset();
  trigger_.clear();
  last_ = std::chrono::steady_clock::now();
  if (!error.empty() || result.is_null()) {
    latest_ = {{"verdict", nullptr}, {"error", error}, {"verified_at", UtcNowIso()}};
    spdlog::error("verification failed: {}", error);
  } else {
    latest_ = result;
    spdlog::info("verification: {} ({} fresh views)", StringOr(result, "verdict", "?"),
                 static_cast<int>(NumberOr(result, "views", 0)));
    // The trend: every verification's summary, newest last, kept by the state store.
    trend_.push_back(VerificationSummary(result));
    if (trend_.size() > kMaxVerificationTrendEntries) {
      trend_.erase(
          trend_.begin(),
          trend_.begin() + static_cast<long>(trend_.size() - kMaxVerificationTrendEntries));
    }
    std::string write_error;
    if (!store_->SaveVerificationTrend(trend_, &write_error)) {
      spdlog::error("cannot save the verification trend: {}", write_error);
    }
  }
  events_->Queue("drift", VerificationSummary(latest_));
}

json VerificationRunner::SummaryLocked() const { return VerificationSummary(latest_); }

std::optional<std::pair<int, int>> VerificationRunner::ProgressLocked() const {
  if (!scheduler_) return std::nullopt;
  return std::make_pair(static_cast<int>(scheduler_->kept().size()), options_.views);
}

}  // namespace calibd
