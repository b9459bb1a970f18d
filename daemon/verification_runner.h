// The verification runner: checks the active calibration against fresh views of the board
// (core/verification.h), on request (`verify`: the service is in state verifying until
// enough fresh views are kept) or on its own every verify.every_s while the service is idle,
// done or failed, from the frames in which the board is in view (no state change). Fresh
// views are chosen by a CaptureScheduler of their own; the frames come from the capture
// pipeline (FeedLocked). Each finished verification is summarised (VerificationSummaryOf,
// daemon/service_status.h: from the VerificationResult's members, typed) into the `drift`
// event and the trend, which StateStore keeps as verification_trend.json
// (SaveVerificationTrend: atomic, bounded, checked as Load checks it). The calibration checked
// is the store's typed document, shared: no JSON between it and VerifyCalibration.
//
// No threads of its own. Locking: all its state is guarded by the SERVICE mutex (see
// daemon/calibration_service.h); every method but the constructor is called with it held.
// Writing the trend happens on the acquisition thread, with that mutex held (a small file,
// once per verification).
#pragma once

#include <chrono>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "core/calibration_document.h"
#include "core/capture_scheduler.h"
#include "daemon/service_events.h"
#include "protocol/status.h"

namespace calibd {

class StateStore;

class VerificationRunner {
 public:
  struct Options {
    // The board the fresh views show: a chessboard, or (charuco set; `board` its
    // ChessboardEquivalent()) a ChArUco board, whose fresh views may show any part of it.
    BoardSpec board;
    std::optional<CharucoBoardSpec> charuco;
    CaptureSchedulerOptions capture;
    int views = 5;         // VerifyConfig::views: fresh views per verification
    double every_s = 0.0;  // VerifyConfig::every_s: period of the daemon's own, 0 = never
  };
  VerificationRunner(const Options& options, StateStore* store, EventQueue* events);

  // The trend restored from the state directory (oldest first).
  void RestoreLocked(std::vector<protocol::VerificationSummary> trend);
  // SIGHUP: the period, in force from the next frame on.
  void SetEverySecondsLocked(double every_s) { options_.every_s = every_s; }
  int views() const { return options_.views; }

  // `verify`: starts a requested verification of `active`, the active calibration (typed:
  // the state store parsed it once; kept, not copied, while the verification runs).
  void BeginRequestLocked(std::shared_ptr<const CalibrationDocument> active);
  // start_capture, cancel: drops a verification in progress (requested or periodic).
  void CancelLocked();
  // A periodic verification is due: a period is set, a calibration is active, and the period
  // has passed since the last one (or none ran yet). `state_allows`: idle, done or failed.
  bool PeriodicDueLocked(bool state_allows, bool has_active) const;
  // One frame for the verification in progress (`requested`: the service is verifying),
  // starting a periodic one when none is. True when a verification finished with this frame
  // (the service then leaves state verifying).
  // `active`: the active calibration (null when none).
  bool FeedLocked(bool requested, std::shared_ptr<const CalibrationDocument> active,
                  const CaptureFrame& frame, const ImageSize& size, bool moving,
                  const BoardDetection& detection);

  // status.verification: the latest verification's summary, none before the first.
  const std::optional<protocol::VerificationSummary>& SummaryLocked() const { return latest_; }
  // status.verification_progress while one runs: kept fresh views and the target.
  std::optional<std::pair<int, int>> ProgressLocked() const;
  const std::vector<protocol::VerificationSummary>& trend() const { return trend_; }
  // status.counters.verifications: the verifications that ended since the daemon started, by
  // verdict ("undecided" when it could not decide); the restored trend is not counted.
  const std::map<std::string, uint64_t>& CountsLocked() const { return counts_; }

 private:
  // Ends the one in progress: `summary` becomes the latest (and, when it decided, a trend
  // entry), and the `drift` event carries it.
  void FinishLocked(protocol::VerificationSummary summary);

  Options options_;
  StateStore* const store_;
  EventQueue* const events_;

  std::optional<CaptureScheduler> scheduler_;            // fresh views of the one in progress
  std::shared_ptr<const CalibrationDocument> active_;    // what the one in progress checks
  std::optional<protocol::VerificationSummary> latest_;  // none before the first
  std::string trigger_;                                  // "request" or "periodic" while one runs
  std::chrono::steady_clock::time_point last_{};
  std::vector<protocol::VerificationSummary> trend_;  // summaries, oldest first
  std::map<std::string, uint64_t> counts_;            // see CountsLocked
};

}  // namespace calibd
