// What ReplaySource is asked to play: the recording, its pacing and looping, and what to do
// with Bayer frames. Plain values with no image decoding in sight, so that the daemon's
// configuration reads and checks them without linking the codecs (as drivers/aravis_options.h
// for the camera).
#pragma once

#include <cstdint>
#include <string>
#include <type_traits>
#include <vector>

#include "core/internal/enum_names.h"
#include "drivers/pixel_conversion.h"

namespace calibd {

struct ReplaySourceOptions {
  enum class Pacing {
    kAsFastAsPossible,    // the next frame is ready as soon as it is asked for
    kFixedRate,           // one frame every 1 / fps seconds
    kRecordedTimestamps,  // the manifest's intervals (camera timestamps, else host timestamps);
                          // a folder without a manifest falls back to fps
  };

  // A folder of images, or a manifest file (JSON, see below). A folder that holds a
  // manifest.json is replayed from the manifest.
  std::string path;
  Pacing pacing = Pacing::kAsFastAsPossible;
  // Frames per second for kFixedRate (and the kRecordedTimestamps fallback); > 0.
  double fps = 30.0;
  // Start again from the first file after the last one instead of ending.
  bool loop = false;
  // What to do with Bayer recordings (the manifest's pixel_format says which files are Bayer).
  BayerOutput bayer_output = BayerOutput::kRaw;
  // A file larger than this is not read (counted unreadable), bytes; > 0. The default holds
  // any uncompressed frame of a 64-megapixel 16-bit camera.
  int64_t max_file_bytes = int64_t{256} << 20;

  // All violations, each naming the field, the value and the rule; empty when valid.
  std::vector<std::string> Validate() const;
};

// "fast", "fixed", "recorded" (the configuration's camera.pacing).
inline constexpr internal::EnumName<ReplaySourceOptions::Pacing> kPacingNames[] = {
    {ReplaySourceOptions::Pacing::kAsFastAsPossible, "fast"},
    {ReplaySourceOptions::Pacing::kFixedRate, "fixed"},
    {ReplaySourceOptions::Pacing::kRecordedTimestamps, "recorded"}};
CALIBD_ENUM_JSON(ReplaySourceOptions::Pacing, kPacingNames)

// The configuration's `camera` keys of a replay (daemon/config.h), each once. max_file_bytes
// is not configured.
template <typename Options, typename Visitor>
requires std::is_same_v<std::remove_const_t<Options>, ReplaySourceOptions>
void VisitFields(Options& o, Visitor&& visitor) {
  visitor("path", o.path);
  visitor("fps", o.fps);
  visitor("loop", o.loop);
  visitor("pacing", o.pacing);
  visitor("bayer_output", o.bayer_output);
}

}  // namespace calibd
