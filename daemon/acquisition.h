// The acquisition thread: waits for frames from the FrameSource (100 ms at a time), keeps the
// camera figures, and hands each frame to its Listener (the service, which runs the capture
// pipeline on it). A camera that cannot be opened, or that disappears, is a state
// (Figures().connected false, with the error), retried every second, never a failure of the
// daemon. A frame that arrives while one is being processed waits in the source's one-slot
// hand-over queue and is replaced by newer ones (counted as skipped by the source):
// acquisition never queues without bound.
//
// Threads and locks: Start() spawns the thread, Stop() (idempotent, the destructor calls it)
// stops and joins it and stops the source. figures_mu_ guards the camera figures; it is a
// leaf lock (never held while the Listener is called), so Figures() may be called with the
// service mutex held. The Listener is called on the acquisition thread only, with no lock of
// this class held.
#pragma once

#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>
#include <thread>

#include "daemon/config.h"
#include "daemon/service_status.h"
#include "drivers/frame_source.h"

namespace calibd {

class Acquisition {
 public:
  class Listener {
   public:
    virtual ~Listener() = default;
    // The source is open; a replay's length in frames (0 for a live camera).
    virtual void OnOpened(int64_t recording_frames) = 0;
    // One frame. Returns "" or why it was refused (counted in Figures().invalid and logged
    // once per reason); an exception thrown is counted the same way ("processing it failed").
    virtual std::string OnFrame(const Frame& frame) = 0;
    // A replay without looping has delivered its last frame (called once).
    virtual void OnEnded(uint64_t frames) = 0;
    // Once a second while frames can arrive (the periodic status event, retries).
    virtual void OnSecond() = 0;
    // After every wait for a frame, and whenever the camera figures changed (the service
    // flushes its events and wakes its waiters).
    virtual void OnCycle() = 0;
  };

  // `source` may be null (tests that never Start()); it and `listener` must outlive this.
  Acquisition(FrameSource* source, CameraConfig::Source kind, Listener* listener)
      : source_(source), kind_(kind), listener_(listener) {}
  ~Acquisition() { Stop(); }
  Acquisition(const Acquisition&) = delete;
  Acquisition& operator=(const Acquisition&) = delete;

  void Start();
  void Stop();

  CameraFigures Figures() const;

 private:
  void Loop(std::stop_token stop);
  // Under figures_mu_: a refused frame.
  void CountInvalidLocked(uint64_t frame_id, const std::string& why);
  void SetErrorLocked(const std::string& error);

  FrameSource* const source_;
  const CameraConfig::Source kind_;
  Listener* const listener_;

  mutable std::mutex figures_mu_;
  CameraFigures figures_;
  std::string logged_invalid_;  // the last invalid reason logged (each kind is logged once)
  int64_t last_frame_ns_ = 0;   // the acquisition thread only

  std::jthread thread_;
};

}  // namespace calibd
