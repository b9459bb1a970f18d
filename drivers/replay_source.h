// Frames from recorded images: a folder read in file-name order, or the manifest that
// `calibd record` writes (manifest.json: the files and their timestamps). For tests and
// offline work; behaves like a camera behind the FrameSource interface.
//
// Pacing: as fast as the consumer takes frames, at a fixed rate, or at the recorded intervals
// of the manifest's camera (or host) timestamps. Files that cannot be read as images are
// skipped and counted (SourceStatistics::num_unreadable, last_unreadable names the latest and
// why), never fatal. A frame is read only when its path (symbolic links followed) names a
// regular file of at most max_file_bytes, checked again on the descriptor it was opened with
// (non-blocking): a FIFO, a device or a folder put in a frame's place, even after Open(), is
// an unreadable frame and never blocks the reader. The bytes are decoded with cv::imdecode
// (cv::IMREAD_UNCHANGED), so 16-bit recordings stay 16-bit.
#pragma once

#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include "drivers/frame_source.h"
#include "drivers/pixel_conversion.h"
#include "drivers/replay_options.h"

namespace calibd {

// The manifest format (written by `calibd record`, read here):
//   {"frames": [{"file": "frame000000.png", "frame_id": 7, "camera_timestamp_ns": 123,
//                "host_timestamp_ns": 456, "pixel_format": "Mono8",
//                "exposure_us": 10000.0, "gain_db": 0.0}, ...], ...}
// Only "file" is required; file names are relative to the manifest's folder.
class ReplaySource final : public FrameSource {
 public:
  explicit ReplaySource(ReplaySourceOptions options);
  ~ReplaySource() override;

  // Lists the files (or parses the manifest). Errors: invalid options, a path that does not
  // exist, a malformed manifest, no image files at all.
  Status Open() override;
  Status Start() override;
  void Stop() override;
  // Reads the next file, after waiting for its due time when paced. Unreadable files are
  // skipped (counted) without waiting. Returns kEnded after the last file unless looping (and
  // also when looping over files none of which can be read).
  WaitStatus WaitForFrame(std::chrono::milliseconds timeout, Frame* frame) override;
  SourceStatistics Statistics() const override;
  SourceState State() const override;

  // The files in replay order (after Open()).
  std::vector<std::string> Files() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace calibd
