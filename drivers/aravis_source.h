// The live camera: a GigE Vision camera (AVT Manta G-201 class) through Aravis 0.8.
//
// What it does, in the order a frame meets it:
//  - Open() finds the camera by IP address, serial number or Aravis device id, reads its
//    identity, checks every setting against what the camera allows, configures it through
//    Aravis's camera API (which picks the camera's own feature names: a Manta's
//    ExposureTimeAbs and a newer camera's ExposureTime both work), negotiates or fixes the
//    packet size, asks for a large socket receive buffer and reports what the kernel granted.
//  - Start() starts an acquisition thread. Aravis receives packets into a pool of buffers
//    allocated once (num_buffers, default one second of frames); the acquisition thread takes
//    each filled buffer, drops and counts incomplete ones, copies (or demosaics) complete ones
//    into one of a few preallocated delivery slots in a single pass, and returns the buffer to
//    Aravis at once. It never waits for the consumer: when the consumer is slow, the oldest
//    waiting frame is replaced and counted as skipped. Nothing is allocated per frame.
//  - A lost camera (Aravis's control-lost signal, which only sets a flag, or no good frame
//    for frame_timeout_s, which also catches 100% packet loss where control-lost never fires)
//    makes the state kDisconnected. The dead camera is handed to a release thread (releasing
//    it can block for seconds: never on the acquisition or the consumer thread), and the
//    acquisition thread reconnects with exponential backoff, applies the settings that were in
//    effect before (a power-cycled camera is back at its power-up defaults) and resumes.
//
// Threads: the consumer calls WaitForFrame(), which only waits on a condition variable;
// Aravis's own receive and heartbeat threads; the acquisition thread ("calibd-acq"); one
// release thread per process ("calibd-release").
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "drivers/aravis_camera.h"
#include "drivers/aravis_options.h"
#include "drivers/frame_source.h"
#include "drivers/pixel_conversion.h"

namespace calibd {

// Waits until every camera handed to the release thread (by reconnection, Stop() after a
// loss, or ~AravisSource) is released: for a process about to exit, so that live cameras are
// told to stop streaming and their control channel is freed. False on timeout.
bool WaitForCameraReleases(std::chrono::milliseconds timeout);

class AravisSource final : public FrameSource {
 public:
  explicit AravisSource(AravisSourceOptions options);
  // Stops streaming and hands the camera to the release thread without waiting for it (a
  // dead camera takes seconds to release). See WaitForCameraReleases().
  ~AravisSource() override;
  AravisSource(const AravisSource&) = delete;
  AravisSource& operator=(const AravisSource&) = delete;

  // Connects and configures, on the calling thread; bounded by Aravis's discovery and GVCP
  // timeouts (about 1-3 s when the camera does not answer). Errors: invalid options, a camera
  // that does not exist (the error lists the cameras found), one that does not answer, an
  // unknown or unavailable pixel format, a region outside the sensor, rejected values.
  Status Open() override;
  Status Start() override;
  void Stop() override;
  WaitStatus WaitForFrame(std::chrono::milliseconds timeout, Frame* frame) override;
  SourceStatistics Statistics() const override;
  SourceState State() const override;

  // Requests one frame in software-trigger mode. Returns at once (the trigger is sent by the
  // acquisition thread); false when not streaming in kSoftware mode.
  bool SoftwareTrigger();

  // After Open(): who the camera is, and what is in effect (refreshed on reconnection).
  CameraIdentity Identity() const;
  AravisSettings Settings() const;
  // The last runtime problem (a failed reconnection attempt, a lost camera); empty if none.
  std::string LastError() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace calibd
