// What AravisSource is asked to do: which camera, the region, format, exposure, gain and
// rate, the transport (packet size, buffers, socket), and how a lost camera is retried.
// Plain values with no Aravis or GLib in sight, so that the daemon's configuration and the
// `calibd probe`/`record` subcommands read and check them without a camera (Validate() holds
// every rule that needs none; AravisSource::Open() checks the rest against the camera).
#pragma once

#include <string>
#include <type_traits>
#include <vector>

#include "core/internal/enum_names.h"
#include "drivers/pixel_conversion.h"

namespace calibd {

struct AravisSourceOptions {
  enum class Trigger {
    kFreeRun,   // the camera streams at `fps`
    kSoftware,  // one frame per AravisSource::SoftwareTrigger()
  };

  // Which camera: an IPv4 address ("192.168.10.20"), a serial number ("50-0503343289") or an
  // Aravis device id ("Allied Vision Technologies-50-0503343289", as `arv-tool-0.8` lists).
  std::string camera;

  // Region of interest, px. width/height 0 = the full sensor (minus the offsets). The region
  // must lie inside the sensor: offset_x + width <= sensor width, likewise for y.
  int width = 0;
  int height = 0;
  int offset_x = 0;
  int offset_y = 0;
  // PFNC name: Mono8, Mono12, Mono16, BayerRG8, BayerGB8, BayerGR8, BayerBG8, and only those
  // the camera offers. Empty = keep the camera's current format (it must be one of these).
  std::string pixel_format = "Mono8";
  // Exposure time, us; <= 0 = keep the camera's current value.
  double exposure_us = 0.0;
  // Gain, dB (the camera's raw units when it only has GainRaw, as the Manta's older firmware
  // and Aravis's fake camera); < 0 = keep the camera's current value.
  double gain_db = -1.0;
  // Frame rate, Hz, in free-run mode; <= 0 = keep the camera's current value.
  double fps = 0.0;
  Trigger trigger = Trigger::kFreeRun;
  // What to do with Bayer frames (see drivers/pixel_conversion.h).
  BayerOutput bayer_output = BayerOutput::kGray;

  // GigE Vision packet size, bytes. 0 = automatic negotiation (Aravis probes the largest
  // size the path carries); a value such as 1500 or 8228 (jumbo frames) is set as is. A Manta
  // powers up at 8228, which on a path without jumbo frames means no frame ever arrives.
  int packet_size_bytes = 0;
  // Receive buffers in the pool; 0 = enough for one second at the configured rate (at least 8).
  int num_buffers = 0;
  // Frames waiting for the consumer before the oldest is replaced (skipped); >= 1. Four
  // frames (133 ms at 30 fps, 8 MB at 1624x1234) absorb a processing thread that waits for a
  // CPU on a saturated machine: with four daemons on two cores keeping views, 2 skipped 25
  // frames of about 1040 over two runs and 4 skipped 4 (README, "Four cameras on one line PC").
  int queue_depth = 4;
  // Socket receive buffer requested for the stream socket, bytes. The kernel's default
  // (about 200 KiB) loses whole frames at 60 MB/s. Linux caps it at net.core.rmem_max without
  // saying so: AravisSettings reports what was granted (install config/99-calibd-gige.conf).
  int socket_buffer_bytes = 16 << 20;
  // Let Aravis use a raw packet socket when the process may (root or CAP_NET_RAW). false (the
  // default) makes the socket path, which an unprivileged service gets, the one that runs
  // everywhere, so buffer problems show up under test as they would in production.
  bool use_packet_socket = false;
  // Ask the camera to resend missing packets (the fake camera never answers).
  bool request_resend = true;

  // The camera is declared lost after this long without a complete frame while streaming
  // (free run), or after a software trigger that got no frame; s, > 0.
  double frame_timeout_s = 2.0;
  // Reconnection backoff: first retry after initial, doubling up to max; s, > 0.
  double reconnect_initial_backoff_s = 0.25;
  double reconnect_max_backoff_s = 4.0;

  // All violations of rules that need no camera, each naming the field, the value and the
  // rule; empty when valid. Open() checks the rest against the camera.
  std::vector<std::string> Validate() const;
};

// "free-run", "software" (the configuration's camera.trigger).
inline constexpr internal::EnumName<AravisSourceOptions::Trigger> kTriggerNames[] = {
    {AravisSourceOptions::Trigger::kFreeRun, "free-run"},
    {AravisSourceOptions::Trigger::kSoftware, "software"}};
CALIBD_ENUM_JSON(AravisSourceOptions::Trigger, kTriggerNames)
// The configuration's `camera` keys of an Aravis camera (daemon/config.h), each once, in the
// order config/README.md lists them; `camera` is written "id".
template <typename Options, typename Visitor>
requires std::is_same_v<std::remove_const_t<Options>, AravisSourceOptions>
void VisitFields(Options& o, Visitor&& visitor) {
  visitor("id", o.camera);
  visitor("width", o.width);
  visitor("height", o.height);
  visitor("offset_x", o.offset_x);
  visitor("offset_y", o.offset_y);
  visitor("pixel_format", o.pixel_format);
  visitor("exposure_us", o.exposure_us);
  visitor("gain_db", o.gain_db);
  visitor("fps", o.fps);
  visitor("trigger", o.trigger);
  visitor("bayer_output", o.bayer_output);
  visitor("packet_size_bytes", o.packet_size_bytes);
  visitor("num_buffers", o.num_buffers);
  visitor("queue_depth", o.queue_depth);
  visitor("socket_buffer_bytes", o.socket_buffer_bytes);
  visitor("use_packet_socket", o.use_packet_socket);
  visitor("request_resend", o.request_resend);
  visitor("frame_timeout_s", o.frame_timeout_s);
  visitor("reconnect_initial_backoff_s", o.reconnect_initial_backoff_s);
  visitor("reconnect_max_backoff_s", o.reconnect_max_backoff_s);
}

const char* TriggerName(AravisSourceOptions::Trigger trigger);
// "free-run" / "software"; false if unknown.
bool ParseTrigger(const std::string& name, AravisSourceOptions::Trigger* trigger);
// "auto" -> 0, a positive integer -> that number; false otherwise.
bool ParsePacketSize(const std::string& text, int* packet_size_bytes);

}  // namespace calibd
