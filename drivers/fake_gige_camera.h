// Aravis's in-process GigE Vision fake camera, for tests and benchmarks without hardware.
// It speaks the real GVCP/GVSP protocol on a local address (loopback by default), so an
// AravisSource connects to it exactly as to a camera on the network.
//
// Only one fake camera can listen on an address at a time (GVCP port 3956), and a test that
// expects nobody to answer there is disturbed by any. So a FakeGigeCamera holds an exclusive
// lock (flock) on its address's lock file from construction to destruction, which serialises
// fake-camera users of one address across processes (several build trees running their suites
// at once); construction waits for the lock. On 127.0.0.1 (the tests' address) that file is
// /tmp/calibd-fakecam.lock; another address (a benchmark's cameras on 127.0.0.2, ...: the
// address must be on an interface, see `address`) has /tmp/calibd-fakecam-ADDRESS.lock and
// also holds /tmp/calibd-fakecam.lock shared, so several such cameras run at once while a test
// on 127.0.0.1 waits for them (and they for it): they answer the tests' discovery too. Within
// one CTest run, RESOURCE_LOCK fakecam keeps those tests apart as well. Hold at most one
// FakeGigeCamera per process. Unplug() and Plug() simulate
// a pulled cable or a power cycle: the camera comes back at its power-up defaults (512x512
// region, 25 Hz), with the sensor size of the options. The fake never answers packet resend
// requests, so with packet loss many frames stay incomplete.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "drivers/frame_source.h"

namespace calibd {

struct FakeGigeCameraOptions {
  // Local IPv4 address to listen on. Aravis looks the interface up by this address, so it must
  // be one an interface has: 127.0.0.1, or an alias such as `ip addr add 127.0.0.2/8 dev lo`
  // (Linux routes all of 127/8 to lo, but only the addresses configured count here).
  std::string address = "127.0.0.1";
  std::string serial = "CALIBD-FAKE-0";
  // Sensor size reported, px (a Manta G-201: 1624x1234).
  int sensor_width = 1624;
  int sensor_height = 1234;
  // A GenICam description to use instead of Aravis's built-in one (e.g. one renaming
  // ExposureTimeAbs to ExposureTime); empty = built in.
  std::string genicam_xml_path;
};

// The fake camera's registers, read back (what a client configured).
struct FakeGigeCameraRegisters {
  int width = 0, height = 0, offset_x = 0, offset_y = 0;  // px
  uint32_t pixel_format = 0;                              // PFNC code
  uint32_t frame_period_us = 0;
  uint32_t exposure_us = 0;
  uint32_t gain_raw = 0;
  uint32_t trigger_mode = 0;  // 1 = on
};

class FakeGigeCamera {
 public:
  // Waits for the cross-process lock; does not start the camera (Plug() does).
  explicit FakeGigeCamera(FakeGigeCameraOptions options = {});
  ~FakeGigeCamera();  // unplugs
  FakeGigeCamera(const FakeGigeCamera&) = delete;
  FakeGigeCamera& operator=(const FakeGigeCamera&) = delete;

  // Starts the fake camera (power on, cable in). Error when the address is taken.
  Status Plug();
  // Destroys it (power off or cable out); clients see no answer and no frames.
  void Unplug();
  bool IsPlugged() const;

  // Frames are filled with these images in turn (frame k gets images[k % n]), byte for byte,
  // when the image's byte size equals the frame's payload; other frames, or all when the list
  // is empty, get a pattern (pixel = (frame + x + y) mod 256). Images must be continuous.
  // Kept across Unplug()/Plug().
  void SetImages(std::vector<cv::Mat> images);
  // Fraction of GVSP packets the fake drops, 0..1. Kept across Unplug()/Plug().
  void SetPacketLossRatio(double ratio);
  // Frames filled since construction (all plugs), and how many got one of the images.
  uint64_t NumFramesFilled() const;
  uint64_t NumImageFramesFilled() const;
  FakeGigeCameraRegisters Registers() const;

  // Aravis's built-in GenICam description of the fake camera.
  static std::string BuiltInGenicamXml();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace calibd
