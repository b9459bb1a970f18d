#include "daemon/calibration_worker.h"

#include <pthread.h>

#include <spdlog/spdlog.h>

#include "runtime/thread_pool.h"
#include "runtime/thread_priority.h"

namespace calibd {

CalibrationWorker::CalibrationWorker(const CalibrationOptions& options, bool select_model,
                                     ThreadPool* pool, EventQueue* events, Finished on_finished,
                                     AfterCalibrate after_calibrate)
    : options_(options),
      select_model_(select_model),
      pool_(pool),
      events_(events),
      on_finished_(std::move(on_finished)),
      after_calibrate_(std::move(after_calibrate)) {}

CalibrationWorker::~CalibrationWorker() {
  RequestStop();
  Join();
}

void CalibrationWorker::Prepare() {
  std::lock_guard lock(mu_);
  snapshot_.progress = CalibrationProgress{};
  snapshot_.running = true;
}

void CalibrationWorker::Start(CalibrationData data) {
  Join();  // the previous run has finished: the service is no longer calibrating
  thread_ = std::jthread([this, data = std::move(data)](std::stop_token stop) {
    pthread_setname_np(pthread_self(), "calibd-calib");
    // The line's frames come first (a unit whose SystemCallFilter= denies setpriority keeps
    // the normal priority).
    if (!LowerCurrentThreadPriority()) spdlog::debug("the calibration thread keeps its priority");
    Run(stop, data);
  });
}

void CalibrationWorker::RequestStop() { thread_.request_stop(); }

void CalibrationWorker::Join() {
  if (thread_.joinable()) thread_.join();
}

OptimizerSnapshot CalibrationWorker::snapshot() const {
  std::lock_guard lock(mu_);
  return snapshot_;
}

void CalibrationWorker::MarkFinished() {
  std::lock_guard lock(mu_);
  snapshot_.running = false;
}

void CalibrationWorker::ResetProgress() {
  std::lock_guard lock(mu_);
  snapshot_.progress = CalibrationProgress{};
}

void CalibrationWorker::Run(std::stop_token stop, CalibrationData data) {
  spdlog::info("calibrating: {} views, method {}", data.views.size(),
               CalibrationMethodName(options_.method));
  auto callback = [&](const CalibrationProgress& p) {
    const auto now = std::chrono::steady_clock::now();
    bool publish = false;
    {
      std::lock_guard lock(mu_);
      snapshot_.progress = p;
      if (now - last_progress_event_ >= std::chrono::milliseconds(100)) {
        last_progress_event_ = now;
        publish = true;
      }
    }
    if (publish) {
      events_->Queue("progress", ProgressEventData(p));
      events_->Flush();
    }
  };
  CalibrationResult result;
  try {
    result = select_model_ ? CalibrateSelectingModel(data, options_, {}, pool_, callback, stop)
                           : Calibrate(data, options_, pool_, callback, stop);
  } catch (const std::exception& e) {
    // A bug in core, but the daemon goes on: the calibration failed, and says so.
    std::string what = e.what();
    if (what.size() > 200) what = what.substr(0, 200) + "...";
    result = CalibrationResult{};
    result.termination = CalibrationTermination::kFailed;
    result.error = "the calibration failed unexpectedly: " + what;
  }
  if (after_calibrate_) after_calibrate_();
  on_finished_(result, stop.stop_requested());
}

}  // namespace calibd
