// The one interface every frame source implements: the live GigE Vision camera
// (drivers/aravis_source.h) and recorded images (drivers/replay_source.h). Everything above
// the drivers (capture scheduler, daemon) talks to a FrameSource and cannot tell which one it
// has.
//
// Life cycle: Open() (validates the settings, connects; the only call that may take seconds),
// Start(), any number of WaitForFrame(), Stop(). Start() after Stop() resumes. All calls are
// made from one consumer thread; Statistics() and State() may be called from any thread.
#pragma once

#include <chrono>
#include <cstdint>
#include <string>

#include <nlohmann/json.hpp>

#include "core/frame.h"
#include "core/internal/enum_names.h"

namespace calibd {

// The outcome of an operation that can fail on bad input or an unreachable device. `error`
// names the setting, the value and the rule (or what could not be reached); empty on success.
struct Status {
  enum class Code {
    kOk,
    kInvalid,      // bad configuration: fix the settings
    kUnavailable,  // the device (or file) could not be reached: may work later
  };
  Code code = Code::kOk;
  std::string error;
  bool ok() const { return code == Code::kOk; }
  static Status Ok() { return {}; }
  static Status Error(std::string message) { return {Code::kInvalid, std::move(message)}; }
  static Status Unavailable(std::string message) {
    return {Code::kUnavailable, std::move(message)};
  }
};

enum class SourceState {
  kClosed,        // not opened, or Open() failed
  kOpen,          // opened (connected), not streaming
  kStreaming,     // frames are being received
  kDisconnected,  // streaming was requested but the device is gone; the source keeps retrying
  kEnded,         // a replay without looping has delivered its last frame
};
inline constexpr internal::EnumName<SourceState> kSourceStateNames[] = {
    {SourceState::kClosed, "closed"},
    {SourceState::kOpen, "open"},
    {SourceState::kStreaming, "streaming"},
    {SourceState::kDisconnected, "disconnected"},
    {SourceState::kEnded, "ended"}};
CALIBD_ENUM_JSON(SourceState, kSourceStateNames)
const char* SourceStateName(SourceState state);

enum class WaitStatus {
  kFrame,         // *frame holds the next frame
  kTimeout,       // no frame within the timeout; State() says whether the device is gone
  kEnded,         // the source has no more frames (replay without looping)
  kNotStreaming,  // Start() was not called (or Stop() was)
};
inline constexpr internal::EnumName<WaitStatus> kWaitStatusNames[] = {
    {WaitStatus::kFrame, "frame"},
    {WaitStatus::kTimeout, "timeout"},
    {WaitStatus::kEnded, "ended"},
    {WaitStatus::kNotStreaming, "not streaming"}};
const char* WaitStatusName(WaitStatus status);

// Counters since Open(); a source fills what applies to it and leaves the rest 0.
struct SourceStatistics {
  // Frames the device delivered completely (every packet arrived).
  uint64_t num_completed = 0;
  // Frames with missing packets (or another transfer error): counted and dropped, never
  // handed on as images.
  uint64_t num_incomplete = 0;
  // Frames the device sent while no receive buffer was free (the pool was exhausted).
  uint64_t num_underruns = 0;
  // Packets received again after a resend request, and packets never received.
  uint64_t num_resent_packets = 0;
  uint64_t num_missing_packets = 0;
  // Complete frames handed to the consumer by WaitForFrame().
  uint64_t num_delivered = 0;
  // Complete frames the consumer did not take in time: replaced by a newer frame while waiting
  // in the hand-over queue, or received while the consumer held every delivery slot.
  // num_completed = num_delivered + num_skipped + (frames still queued).
  uint64_t num_skipped = 0;
  // Replay: files that could not be read as images (skipped), and the latest of them with
  // its reason ("b.png: not a regular file (a FIFO)"; the name escaped and at most 64 bytes),
  // empty while there is none.
  uint64_t num_unreadable = 0;
  std::string last_unreadable;
  // Times the device was declared lost, and times it was brought back and streaming again.
  uint64_t num_disconnects = 0;
  uint64_t num_reconnects = 0;
  // Rate of completed frames over the last (up to) 32 frames, Hz; 0 before two frames.
  double frame_rate_hz = 0.0;

  // One line: "completed 300, incomplete 2, underruns 0, ...".
  std::string BriefReport() const;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(SourceStatistics, num_completed, num_incomplete, num_underruns,
                                   num_resent_packets, num_missing_packets, num_delivered,
                                   num_skipped, num_unreadable, last_unreadable, num_disconnects,
                                   num_reconnects, frame_rate_hz)

class FrameSource {
 public:
  virtual ~FrameSource() = default;

  // Validates the settings and connects (camera) or lists the files (replay). On failure the
  // error names the setting, its value and what is allowed, and the source stays kClosed.
  virtual Status Open() = 0;
  // Begins producing frames. Requires a successful Open().
  virtual Status Start() = 0;
  // Stops producing frames; frames already queued are discarded. Returns within the device's
  // command timeout (a camera that died unnoticed: about 2.5 s); releasing a dead device
  // happens elsewhere.
  virtual void Stop() = 0;
  // Waits up to `timeout` for the next frame. Returns kFrame with *frame filled, or says why
  // not. Never waits longer than `timeout` (plus scheduling noise).
  virtual WaitStatus WaitForFrame(std::chrono::milliseconds timeout, Frame* frame) = 0;

  virtual SourceStatistics Statistics() const = 0;
  virtual SourceState State() const = 0;
};

// steady_clock::now() as Frame::host_timestamp_ns counts it.
int64_t SteadyNowNs();

}  // namespace calibd
