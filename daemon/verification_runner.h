// The verification runner: checks the active calibration against fresh views of the board
// (core/verification.h), on request (`verify`: the service is in state verifying until
// enough fresh views are kept) or on its own every verify.every_s while the service is idle,
// done or failed, from the frames in which the board is in view (no state change). Fresh
// views are chosen by a CaptureScheduler of their own; the frames come from the capture
// pipeline (FeedLocked). Each finished verification is summarised (VerificationSummary,
// daemon/service_status.h) into the `drift` event and the trend, which StateStore keeps as
// verification_trend.json (SaveVerificationTrend: atomic, bounded, checked as Load checks it).
//
// No threads of its own. Locking: all its state is guarded by the SERVICE mutex (see
// daemon/calibration_service.h); every method but the constructor is called with it held.
// Writing the trend happens on the acquisition thread, with that mutex held (a small file,
// once per verification).
#pragma once

#include <chrono>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/calibration_document.h"
#include "core/capture_scheduler.h"
#include "daemon/service_events.h"

namespace calibd {

class StateStore;

class VerificationRunner {
 public:
  struct Options {
    BoardSpec board;
    CaptureSchedulerOptions capture;
    int views = 5;         // VerifyConfig::views: fresh views per verification
    double every_s = 0.0;  // VerifyConfig::every_s: period of the daemon's own, 0 = never
  };
  VerificationRunner(const Options& options, StateStore* store, EventQueue* events);

  // The trend restored from the state directory (oldest first).
  void RestoreLocked(std::vector<nlohmann::json> trend);
  // SIGHUP: the period, in force from the next frame on.
  void SetEverySecondsLocked(double every_s) { options_.every_s = every_s; }
  int views() const { return options_.views; }

  // `verify`: starts a requested verification of `active` (the active calibration's
  // document). False with *error when the document cannot be read.
  bool BeginRequestLocked(const nlohmann::json& active, std::string* error);
  // start_capture, cancel: drops a verification in progress (requested or periodic).
  void CancelLocked();
  // A periodic verification is due: a period is set, a calibration is active, and the period
  // has passed since the last one (or none ran yet). `state_allows`: idle, done or failed.
  bool PeriodicDueLocked(bool state_allows, bool has_active) const;
  // One frame for the verification in progress (`requested`: the service is verifying),
  // starting a periodic one when none is. True when a verification finished with this frame
  // (the service then leaves state verifying).
  // `active`: the active calibration's document (null pointer when none).
  bool FeedLocked(bool requested, const nlohmann::json* active, const CaptureFrame& frame,
                  const ImageSize& size, bool moving, const BoardDetection& detection);

  // status.verification: the latest verification's summary, null when none.
  nlohmann::json SummaryLocked() const;
  // status.verification_progress while one runs: kept fresh views and the target.
  std::optional<std::pair<int, int>> ProgressLocked() const;
  const std::vector<nlohmann::json>& trend() const { return trend_; }

 private:
  void FinishLocked(const nlohmann::json& result, const std::string& error);

  Options options_;
  StateStore* const store_;
  EventQueue* const events_;

  std::optional<CaptureScheduler> scheduler_;  // fresh views of the one in progress
  CalibrationDocument active_document_;        // what the one in progress checks
  ImageSize active_size_;
  nlohmann::json latest_;  // the latest verification document, null when none
  std::string trigger_;    // "request" or "periodic" while one runs
  std::chrono::steady_clock::time_point last_{};
  std::vector<nlohmann::json> trend_;  // summaries, oldest first
};

}  // namespace calibd
