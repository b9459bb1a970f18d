#include "daemon/assess_worker.h"

#include <pthread.h>

#include <spdlog/spdlog.h>

#include "core/capture_scheduler.h"
#include "runtime/thread_priority.h"

namespace calibd {

void AssessWorker::Start(CalibrationData data, uint64_t serial, int views) {
  if (thread_.joinable()) thread_.join();
  thread_ = std::jthread([this, data = std::move(data), serial, views](std::stop_token stop) {
    pthread_setname_np(pthread_self(), "calibd-assess");
    if (!LowerCurrentThreadPriority()) spdlog::debug("the assessment thread keeps its priority");
    CalibrationResult r;
    try {
      r = Calibrate(data, CaptureScheduler::IntermediateCalibrationOptions(), nullptr, {}, stop);
    } catch (const std::exception& e) {
      r = CalibrationResult{};  // not usable: no uncertainty this time
      std::string what = e.what();
      if (what.size() > 200) what = what.substr(0, 200) + "...";
      r.error = "the intermediate calibration failed unexpectedly: " + what;
    }
    on_done_(r, serial, views, stop.stop_requested());
  });
}

void AssessWorker::Stop() {
  thread_.request_stop();
  if (thread_.joinable()) thread_.join();
}

}  // namespace calibd
