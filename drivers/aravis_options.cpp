#include "drivers/aravis_options.h"

#include <algorithm>
#include <cctype>
#include <cmath>

#include "core/frame.h"
#include "core/internal/option_checks.h"

namespace calibd {
namespace {

std::string Join(const std::vector<std::string>& items) {
  std::string text;
  for (const auto& item : items) text += (text.empty() ? "" : ", ") + item;
  return text;
}

}  // namespace

const char* TriggerName(AravisSourceOptions::Trigger trigger) {
  return internal::NameOf(kTriggerNames, trigger, "free-run");
}

bool ParseTrigger(const std::string& name, AravisSourceOptions::Trigger* trigger) {
  const auto parsed = internal::ParseName(kTriggerNames, name);
  if (parsed) *trigger = *parsed;
  return parsed.has_value();
}

bool ParsePacketSize(const std::string& text, int* packet_size_bytes) {
  if (text == "auto") {
    *packet_size_bytes = 0;
    return true;
  }
  if (text.empty() || text.size() > 6 ||
      !std::all_of(text.begin(), text.end(), [](unsigned char c) { return std::isdigit(c); })) {
    return false;
  }
  *packet_size_bytes = std::stoi(text);
  return *packet_size_bytes > 0;
}

std::vector<std::string> AravisSourceOptions::Validate() const {
  // The fields carry no prefix: the daemon's configuration puts them under "camera.".
  internal::OptionChecks c("");
  if (camera.empty()) {
    c.Fail("camera", "''", "must name a camera (IPv4 address, serial number or device id)");
  }
  c.RequireInt(width >= 0, "width", width, "must be >= 0 (0 = full sensor)");
  c.RequireInt(height >= 0, "height", height, "must be >= 0 (0 = full sensor)");
  c.RequireInt(offset_x >= 0, "offset_x", offset_x, "must be >= 0");
  c.RequireInt(offset_y >= 0, "offset_y", offset_y, "must be >= 0");
  if (!pixel_format.empty()) {
    const auto parsed = ParsePixelFormat(pixel_format);
    if (!parsed || *parsed == PixelFormat::kBgr8) {
      c.Fail("pixel_format", "'" + pixel_format + "'",
             "unknown; allowed: " + Join(CameraPixelFormatNames()));
    }
  }
  if (!std::isfinite(exposure_us)) c.Add("exposure_us: must be finite");
  if (!std::isfinite(gain_db)) c.Add("gain_db: must be finite");
  if (!std::isfinite(fps)) c.Add("fps: must be finite");
  c.RequireInt(packet_size_bytes == 0 || (packet_size_bytes >= 576 && packet_size_bytes <= 16384),
               "packet_size_bytes", packet_size_bytes, "must be 0 (auto) or 576..16384");
  c.RequireInt(num_buffers >= 0, "num_buffers", num_buffers,
               "must be >= 0 (0 = one second of frames)");
  c.RequireInt(queue_depth >= 1, "queue_depth", queue_depth, "must be >= 1");
  c.RequireInt(socket_buffer_bytes >= 65536, "socket_buffer_bytes", socket_buffer_bytes,
               "must be >= 65536");
  c.Require(frame_timeout_s > 0.0, "frame_timeout_s", frame_timeout_s, "must be > 0");
  c.Require(reconnect_initial_backoff_s > 0.0, "reconnect_initial_backoff_s",
            reconnect_initial_backoff_s, "must be > 0");
  c.Require(reconnect_max_backoff_s >= reconnect_initial_backoff_s, "reconnect_max_backoff_s",
            reconnect_max_backoff_s, "must be >= reconnect_initial_backoff_s");
  return c.Take();
}

}  // namespace calibd
