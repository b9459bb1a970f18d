// The intermediate-uncertainty ("assess") worker: readiness by uncertainty
// (capture.max_focal_std_fraction / max_principal_std_px) needs an intermediate LM
// calibration of the kept views (CaptureScheduler::IntermediateCalibrationOptions), run on a
// thread of its own whenever the kept views changed and none is running
// (CapturePipeline::TakeAssessmentLocked decides). Its result goes back through `on_done`,
// called on the assess thread with no lock held (the service applies it to the pipeline under
// its mutex).
//
// Threads: Start() from the acquisition thread (with the service mutex held: the previous run
// has already called on_done, so joining it only waits for its return); Stop() from
// Shutdown(), after the acquisition thread has ended (nothing can start a run then).
#pragma once

#include <cstdint>
#include <functional>
#include <thread>

#include "core/calibration.h"

namespace calibd {

class AssessWorker {
 public:
  using Done = std::function<void(const CalibrationResult& result, uint64_t serial, int views,
                                  bool stop_requested)>;
  explicit AssessWorker(Done on_done) : on_done_(std::move(on_done)) {}
  ~AssessWorker() { Stop(); }
  AssessWorker(const AssessWorker&) = delete;
  AssessWorker& operator=(const AssessWorker&) = delete;

  void Start(CalibrationData data, uint64_t serial, int views);
  void Stop();

 private:
  const Done on_done_;
  std::jthread thread_;
};

}  // namespace calibd
