// The camera outside streaming: who it is (CameraIdentity), what is in effect after
// configuring (AravisSettings), a read-only probe (`calibd probe`), discovery, and what the
// kernel grants a stream socket. No Aravis or GLib in this header; the functions that take
// Aravis's types live in drivers/internal/aravis_camera_config.h, for the drivers' .cpp files.
#pragma once

#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "drivers/frame_source.h"

namespace calibd {

// Who the camera is.
struct CameraIdentity {
  std::string vendor;
  std::string model;
  std::string serial;
  std::string device_id;                   // Aravis's id (vendor-serial style)
  std::string address;                     // IPv4 address
  int sensor_width = 0;                    // px
  int sensor_height = 0;                   // px
  std::vector<std::string> pixel_formats;  // every format the camera offers, PFNC names
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(CameraIdentity, vendor, model, serial, device_id, address,
                                   sensor_width, sensor_height, pixel_formats)

// What is in effect on the camera and the host, read back after configuring. The camera may
// round what was requested (requested values are in AravisSourceOptions).
struct AravisSettings {
  int offset_x = 0, offset_y = 0, width = 0, height = 0;  // px
  std::string pixel_format;
  double exposure_us = 0.0;
  double gain_db = 0.0;
  bool gain_is_raw = false;  // the camera has no Gain in dB, gain_db is its GainRaw value
  double fps = 0.0;
  std::string trigger;
  int packet_size_bytes = 0;  // negotiated or set
  bool packet_size_negotiated = false;
  int payload_bytes = 0;
  int num_buffers = 0;
  int socket_buffer_requested_bytes = 0;
  // What the kernel grants a socket asking for the requested size, and its cap.
  int socket_buffer_granted_bytes = 0;
  int rmem_max_bytes = 0;  // net.core.rmem_max; 0 if unreadable
  bool packet_socket_allowed = false;
  // Non-empty when something will likely lose frames, e.g. the receive buffer was cut.
  std::vector<std::string> warnings;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(AravisSettings, offset_x, offset_y, width, height, pixel_format,
                                   exposure_us, gain_db, gain_is_raw, fps, trigger,
                                   packet_size_bytes, packet_size_negotiated, payload_bytes,
                                   num_buffers, socket_buffer_requested_bytes,
                                   socket_buffer_granted_bytes, rmem_max_bytes,
                                   packet_socket_allowed, warnings)

// The result of ProbeCamera(): identity plus the camera's current settings, unchanged.
struct CameraProbe {
  CameraIdentity identity;
  int offset_x = 0, offset_y = 0, width = 0, height = 0;  // px
  std::string pixel_format;
  double exposure_us = 0.0;
  double gain = 0.0;
  bool gain_is_raw = false;
  double fps = 0.0;
  int packet_size_bytes = 0;       // as configured on the camera now
  int auto_packet_size_bytes = 0;  // what automatic negotiation finds (0 if not asked)
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(CameraProbe, identity, offset_x, offset_y, width, height,
                                   pixel_format, exposure_us, gain, gain_is_raw, fps,
                                   packet_size_bytes, auto_packet_size_bytes)

// Cameras that answer discovery now (address, serial, device id, vendor, model filled).
std::vector<CameraIdentity> ListCameras();

// Connects to `camera` (as AravisSourceOptions::camera), reads identity and settings without
// changing them (except: negotiate_packet_size runs Aravis's negotiation, which sets it), and
// disconnects.
Status ProbeCamera(const std::string& camera, bool negotiate_packet_size, CameraProbe* probe);

// What the kernel gives a UDP socket that asks for `requested_bytes` of receive buffer (the
// same request Aravis makes), bytes; and net.core.rmem_max (0 if unreadable).
int GrantedSocketBufferBytes(int requested_bytes);
int ReadRmemMaxBytes();

}  // namespace calibd
