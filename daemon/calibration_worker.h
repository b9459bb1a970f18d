// The calibration worker: one calibration at a time, core's Calibrate on the service's
// ThreadPool (QPSO particles in parallel), on a thread of its own, cancelled through a
// std::stop_token (core honours it within one optimizer iteration). Its progress is kept for
// status (snapshot()) and published as a `progress` event at most every 100 ms; when it ends
// (finished, failed or cancelled) `on_finished` is called on the worker thread.
//
// Threads and locks: Start(), RequestStop(), Join() from the service's request thread (and
// Shutdown()); the worker thread calls on_finished with no lock of this class held. mu_
// guards the progress and the running flag and is a leaf lock: snapshot(), Prepare(),
// MarkFinished() and ResetProgress() may be called with the service mutex held (the service
// calls Prepare() and MarkFinished() under it, so a status never shows a state and a running
// flag that disagree).
#pragma once

#include <chrono>
#include <functional>
#include <mutex>
#include <thread>

#include "core/calibration.h"
#include "daemon/service_events.h"
#include "daemon/service_status.h"

namespace calibd {

class ThreadPool;

class CalibrationWorker {
 public:
  // `result`: what Calibrate returned (kFailed with the exception's text if it threw);
  // `stop_requested`: the run was cancelled.
  using Finished = std::function<void(const CalibrationResult& result, bool stop_requested)>;
  // Test hook: called on the worker thread after Calibrate returned, before on_finished (a
  // test blocks in it to hold a `cancel` in progress).
  using AfterCalibrate = std::function<void()>;

  // `select_model`: CalibrateSelectingModel (calibration.model "auto") instead of Calibrate.
  CalibrationWorker(const CalibrationOptions& options, bool select_model, ThreadPool* pool,
                    EventQueue* events, Finished on_finished, AfterCalibrate after_calibrate = {});
  ~CalibrationWorker();  // RequestStop + Join
  CalibrationWorker(const CalibrationWorker&) = delete;
  CalibrationWorker& operator=(const CalibrationWorker&) = delete;

  // Marks it running with fresh progress: call (under the service mutex) before the state
  // changes to calibrating, then Start().
  void Prepare();
  // Runs Calibrate on `data`; the previous run must have finished (its thread is joined).
  void Start(CalibrationData data);
  void RequestStop();
  void Join();

  OptimizerSnapshot snapshot() const;
  void MarkFinished();   // running false (on_finished, under the service mutex)
  void ResetProgress();  // `reset`

 private:
  void Run(std::stop_token stop, CalibrationData data);

  const CalibrationOptions options_;
  const bool select_model_;
  ThreadPool* const pool_;
  EventQueue* const events_;
  const Finished on_finished_;
  const AfterCalibrate after_calibrate_;

  mutable std::mutex mu_;
  OptimizerSnapshot snapshot_;
  std::chrono::steady_clock::time_point last_progress_event_{};

  std::jthread thread_;
};

}  // namespace calibd
