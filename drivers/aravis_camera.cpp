#include "drivers/aravis_camera.h"

#include <arpa/inet.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>

#include "drivers/internal/aravis_camera_config.h"

namespace calibd {
namespace internal {
namespace {

std::string OrEmpty(const char* text) { return text ? text : ""; }

std::string Join(const std::vector<std::string>& items, const char* separator = ", ") {
  std::string text;
  for (const auto& item : items) text += (text.empty() ? "" : separator) + item;
  return text;
}

bool IsIpv4Address(const std::string& text) {
  in_addr address;
  return inet_pton(AF_INET, text.c_str(), &address) == 1;
}

std::string DescribeCameras(const std::vector<CameraIdentity>& cameras) {
  if (cameras.empty()) return "no GigE Vision camera answered discovery";
  std::vector<std::string> items;
  for (const auto& c : cameras) {
    items.push_back("'" + c.device_id + "' (serial '" + c.serial + "', address " + c.address + ")");
  }
  return "cameras found: " + Join(items);
}

}  // namespace

std::mutex& DiscoveryMutex() {
  static std::mutex mutex;
  return mutex;
}

std::string TakeError(GError** error) {
  if (*error == nullptr) return {};
  std::string message = (*error)->message ? (*error)->message : "unknown Aravis error";
  g_clear_error(error);
  return message;
}

std::string FormatDouble(double value) {
  char text[64];
  std::snprintf(text, sizeof(text), "%g", value);
  return text;
}

PixelFormat FromArvPixelFormat(ArvPixelFormat format) {
  switch (format) {
    case ARV_PIXEL_FORMAT_MONO_8:
      return PixelFormat::kMono8;
    case ARV_PIXEL_FORMAT_MONO_12:
      return PixelFormat::kMono12;
    case ARV_PIXEL_FORMAT_MONO_16:
      return PixelFormat::kMono16;
    case ARV_PIXEL_FORMAT_BAYER_RG_8:
      return PixelFormat::kBayerRG8;
    case ARV_PIXEL_FORMAT_BAYER_GB_8:
      return PixelFormat::kBayerGB8;
    case ARV_PIXEL_FORMAT_BAYER_GR_8:
      return PixelFormat::kBayerGR8;
    case ARV_PIXEL_FORMAT_BAYER_BG_8:
      return PixelFormat::kBayerBG8;
    default:
      return PixelFormat::kUnknown;
  }
}

// Opens the camera named `id` (IPv4 address, serial, or device id). `list_on_failure` adds
// the cameras that answer discovery to the error (one more second of discovery).
Status OpenCamera(const std::string& id, ArvCamera** camera, bool list_on_failure) {
  GError* error = nullptr;
  if (IsIpv4Address(id)) {
    *camera = arv_camera_new(id.c_str(), &error);
    if (*camera == nullptr) {
      std::string message = "camera = '" + id +
                            "': no GigE Vision camera answers at this address (" +
                            TakeError(&error) + ")";
      if (list_on_failure) message += "; " + DescribeCameras(ListCameras());
      return Status::Unavailable(message);
    }
    return Status::Ok();
  }
  std::string device_id;
  std::vector<CameraIdentity> cameras = ListCameras();
  for (const auto& c : cameras) {
    // vendor-serial is the id older Aravis versions listed.
    if (id == c.device_id || id == c.serial || id == c.vendor + "-" + c.serial) {
      device_id = c.device_id;
      break;
    }
  }
  if (device_id.empty()) {
    return Status::Unavailable(
        "camera = '" + id +
        "': no such camera; give an IPv4 address, a serial number or a device "
        "id; " +
        DescribeCameras(cameras));
  }
  *camera = arv_camera_new(device_id.c_str(), &error);
  if (*camera == nullptr) {
    return Status::Unavailable("camera = '" + id + "': found as '" + device_id +
                               "' but it does not answer (" + TakeError(&error) + ")");
  }
  return Status::Ok();
}

Status ReadIdentity(ArvCamera* camera, CameraIdentity* identity) {
  GError* error = nullptr;
  identity->vendor = OrEmpty(arv_camera_get_vendor_name(camera, &error));
  identity->model = OrEmpty(arv_camera_get_model_name(camera, &error));
  identity->serial = OrEmpty(arv_camera_get_device_serial_number(camera, &error));
  g_clear_error(&error);
  identity->device_id = OrEmpty(arv_camera_get_device_id(camera, &error));
  g_clear_error(&error);
  if (arv_camera_is_gv_device(camera)) {
    GSocketAddress* socket_address =
        arv_gv_device_get_device_address(ARV_GV_DEVICE(arv_camera_get_device(camera)));
    if (socket_address && G_IS_INET_SOCKET_ADDRESS(socket_address)) {
      GInetAddress* address =
          g_inet_socket_address_get_address(G_INET_SOCKET_ADDRESS(socket_address));
      gchar* text = g_inet_address_to_string(address);
      identity->address = text;
      g_free(text);
    }
  }
  if (!identity->vendor.empty() && !identity->serial.empty()) {
    // Aravis 0.8 lists a GigE device as vendor-model-serial; the DeviceID feature differs.
    identity->device_id = identity->vendor + "-" + identity->model + "-" + identity->serial;
  }
  arv_camera_get_sensor_size(camera, &identity->sensor_width, &identity->sensor_height, &error);
  if (std::string e = TakeError(&error); !e.empty()) {
    return Status::Unavailable("camera: cannot read the sensor size (" + e + ")");
  }
  guint n = 0;
  const char** formats = arv_camera_dup_available_pixel_formats_as_strings(camera, &n, &error);
  identity->pixel_formats.clear();
  for (guint i = 0; formats && i < n; ++i) identity->pixel_formats.push_back(OrEmpty(formats[i]));
  g_free(formats);
  g_clear_error(&error);
  return Status::Ok();
}

bool GainIsRaw(ArvCamera* camera) {
  GError* error = nullptr;
  const bool has_gain = arv_camera_is_feature_available(camera, "Gain", &error);
  g_clear_error(&error);
  return !has_gain;
}

// Checks `options` against the camera and applies them. Fills *settings with what is in
// effect afterwards.
Status Configure(ArvCamera* camera, const AravisSourceOptions& options,
                 const CameraIdentity& identity, AravisSettings* settings) {
  GError* error = nullptr;
  // A camera left streaming by another program locks its transport-layer parameters.
  arv_camera_stop_acquisition(camera, &error);
  g_clear_error(&error);

  // Pixel format.
  std::vector<std::string> usable;
  for (const auto& name : identity.pixel_formats) {
    const auto parsed = ParsePixelFormat(name);
    if (parsed && *parsed != PixelFormat::kBgr8) usable.push_back(name);
  }
  if (!options.pixel_format.empty()) {
    const auto parsed = ParsePixelFormat(options.pixel_format);
    if (!parsed || *parsed == PixelFormat::kBgr8) {
      return Status::Error("pixel_format = '" + options.pixel_format +
                           "': unknown; allowed: " + Join(CameraPixelFormatNames()) +
                           " (this camera offers: " + Join(usable) + ")");
    }
    if (std::find(identity.pixel_formats.begin(), identity.pixel_formats.end(),
                  options.pixel_format) == identity.pixel_formats.end()) {
      return Status::Error("pixel_format = '" + options.pixel_format +
                           "': not offered by this camera; allowed: " + Join(usable));
    }
    arv_camera_set_pixel_format_from_string(camera, options.pixel_format.c_str(), &error);
    if (std::string e = TakeError(&error); !e.empty()) {
      return Status::Error("pixel_format = '" + options.pixel_format + "': camera refused (" + e +
                           ")");
    }
  }

  // Region.
  const int sensor_w = identity.sensor_width, sensor_h = identity.sensor_height;
  const int width = options.width > 0 ? options.width : sensor_w - options.offset_x;
  const int height = options.height > 0 ? options.height : sensor_h - options.offset_y;
  std::vector<std::string> region_errors;
  if (options.offset_x < 0 || options.offset_x + width > sensor_w || width < 1) {
    region_errors.push_back("offset_x + width = " + std::to_string(options.offset_x) + " + " +
                            std::to_string(width) + ": must be within the sensor width " +
                            std::to_string(sensor_w) + " (allowed: width 1.." +
                            std::to_string(std::max(0, sensor_w - std::max(0, options.offset_x))) +
                            ", offset_x 0.." + std::to_string(sensor_w - 1) + ")");
  }
  if (options.offset_y < 0 || options.offset_y + height > sensor_h || height < 1) {
    region_errors.push_back("offset_y + height = " + std::to_string(options.offset_y) + " + " +
                            std::to_string(height) + ": must be within the sensor height " +
                            std::to_string(sensor_h) + " (allowed: height 1.." +
                            std::to_string(std::max(0, sensor_h - std::max(0, options.offset_y))) +
                            ", offset_y 0.." + std::to_string(sensor_h - 1) + ")");
  }
  if (!region_errors.empty()) {
    return Status::Error("region: " + Join(region_errors, "; ") + " (sensor " +
                         std::to_string(sensor_w) + "x" + std::to_string(sensor_h) + ")");
  }
  arv_camera_set_region(camera, options.offset_x, options.offset_y, width, height, &error);
  if (std::string e = TakeError(&error); !e.empty()) {
    return Status::Error("region " + std::to_string(width) + "x" + std::to_string(height) + "+" +
                         std::to_string(options.offset_x) + "+" + std::to_string(options.offset_y) +
                         ": camera refused (" + e + ")");
  }

  // Exposure, gain, rate, trigger. Aravis's camera API maps each to the camera's own feature
  // (ExposureTime or ExposureTimeAbs, Gain or GainRaw, AcquisitionFrameRate[Abs]...).
  double min = 0.0, max = 0.0;
  if (options.exposure_us > 0.0) {
    arv_camera_get_exposure_time_bounds(camera, &min, &max, &error);
    g_clear_error(&error);
    if (max > min && (options.exposure_us < min || options.exposure_us > max)) {
      return Status::Error("exposure_us = " + FormatDouble(options.exposure_us) + ": allowed " +
                           FormatDouble(min) + ".." + FormatDouble(max) + " for this camera");
    }
    arv_camera_set_exposure_time(camera, options.exposure_us, &error);
    if (std::string e = TakeError(&error); !e.empty()) {
      return Status::Error("exposure_us = " + FormatDouble(options.exposure_us) +
                           ": camera refused (" + e + ")");
    }
  }
  if (options.gain_db >= 0.0) {
    arv_camera_get_gain_bounds(camera, &min, &max, &error);
    g_clear_error(&error);
    if (max > min && (options.gain_db < min || options.gain_db > max)) {
      return Status::Error("gain_db = " + FormatDouble(options.gain_db) + ": allowed " +
                           FormatDouble(min) + ".." + FormatDouble(max) + " for this camera" +
                           (GainIsRaw(camera) ? " (raw gain units: no Gain feature)" : ""));
    }
    arv_camera_set_gain(camera, options.gain_db, &error);
    if (std::string e = TakeError(&error); !e.empty()) {
      return Status::Error("gain_db = " + FormatDouble(options.gain_db) + ": camera refused (" + e +
                           ")");
    }
  }
  arv_camera_set_acquisition_mode(camera, ARV_ACQUISITION_MODE_CONTINUOUS, &error);
  g_clear_error(&error);
  if (options.fps > 0.0) {
    arv_camera_get_frame_rate_bounds(camera, &min, &max, &error);
    g_clear_error(&error);
    if (max > min && (options.fps < min || options.fps > max)) {
      return Status::Error("fps = " + FormatDouble(options.fps) + ": allowed " + FormatDouble(min) +
                           ".." + FormatDouble(max) + " for this camera");
    }
    arv_camera_set_frame_rate(camera, options.fps, &error);
    if (std::string e = TakeError(&error); !e.empty()) {
      return Status::Error("fps = " + FormatDouble(options.fps) + ": camera refused (" + e + ")");
    }
  }
  if (options.trigger == AravisSourceOptions::Trigger::kSoftware) {
    const bool supported = arv_camera_is_software_trigger_supported(camera, &error);
    g_clear_error(&error);
    if (!supported) {
      return Status::Error(
          "trigger = 'software': this camera has no software trigger; allowed: "
          "free-run");
    }
    arv_camera_set_trigger(camera, "Software", &error);
  } else {
    arv_camera_clear_triggers(camera, &error);
  }
  if (std::string e = TakeError(&error); !e.empty()) {
    return Status::Error(std::string("trigger = '") + TriggerName(options.trigger) +
                         "': camera refused (" + e + ")");
  }

  // Packet size.
  if (arv_camera_is_gv_device(camera)) {
    if (options.packet_size_bytes == 0) {
      arv_camera_gv_auto_packet_size(camera, &error);
      settings->packet_size_negotiated = true;
    } else {
      arv_camera_gv_set_packet_size(camera, options.packet_size_bytes, &error);
      settings->packet_size_negotiated = false;
    }
    if (std::string e = TakeError(&error); !e.empty()) {
      return Status::Error("packet_size = " +
                           (options.packet_size_bytes == 0
                                ? std::string("auto")
                                : std::to_string(options.packet_size_bytes)) +
                           ": camera refused (" + e + ")");
    }
    settings->packet_size_bytes = static_cast<int>(arv_camera_gv_get_packet_size(camera, &error));
    g_clear_error(&error);
  }

  // Read back what is in effect.
  arv_camera_get_region(camera, &settings->offset_x, &settings->offset_y, &settings->width,
                        &settings->height, &error);
  g_clear_error(&error);
  settings->pixel_format = OrEmpty(arv_camera_get_pixel_format_as_string(camera, &error));
  g_clear_error(&error);
  if (!ParsePixelFormat(settings->pixel_format) ||
      *ParsePixelFormat(settings->pixel_format) == PixelFormat::kBgr8) {
    return Status::Error("pixel_format = '' (keep the camera's): the camera is set to '" +
                         settings->pixel_format +
                         "', which calibd does not read; allowed: " + Join(usable));
  }
  settings->exposure_us = arv_camera_get_exposure_time(camera, &error);
  g_clear_error(&error);
  settings->gain_db = arv_camera_get_gain(camera, &error);
  g_clear_error(&error);
  settings->gain_is_raw = GainIsRaw(camera);
  settings->fps = arv_camera_get_frame_rate(camera, &error);
  g_clear_error(&error);
  settings->trigger = TriggerName(options.trigger);
  settings->payload_bytes = static_cast<int>(arv_camera_get_payload(camera, &error));
  g_clear_error(&error);
  return Status::Ok();
}

// Creates the stream with its buffer pool and the socket settings.
Status CreateStream(ArvCamera* camera, const AravisSourceOptions& options, AravisSettings* settings,
                    ArvStream** stream) {
  GError* error = nullptr;
  if (arv_camera_is_gv_device(camera)) {
    arv_camera_gv_set_stream_options(camera, options.use_packet_socket
                                                 ? ARV_GV_STREAM_OPTION_NONE
                                                 : ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED);
  }
  *stream = arv_camera_create_stream(camera, nullptr, nullptr, &error);
  if (*stream == nullptr) {
    return Status::Unavailable("camera: cannot create the stream (" + TakeError(&error) + ")");
  }
  if (ARV_IS_GV_STREAM(*stream)) {
    g_object_set(*stream, "socket-buffer", ARV_GV_STREAM_SOCKET_BUFFER_FIXED, "socket-buffer-size",
                 options.socket_buffer_bytes, "packet-resend",
                 options.request_resend ? ARV_GV_STREAM_PACKET_RESEND_ALWAYS
                                        : ARV_GV_STREAM_PACKET_RESEND_NEVER,
                 nullptr);
  }
  const double rate = settings->fps > 0.0 ? settings->fps : 30.0;
  settings->num_buffers = options.num_buffers > 0
                              ? options.num_buffers
                              : std::max(8, static_cast<int>(std::ceil(rate - 0.01)));
  for (int i = 0; i < settings->num_buffers; ++i) {
    arv_stream_push_buffer(*stream, arv_buffer_new_allocate(settings->payload_bytes));
  }
  settings->socket_buffer_requested_bytes = options.socket_buffer_bytes;
  settings->socket_buffer_granted_bytes = GrantedSocketBufferBytes(options.socket_buffer_bytes);
  settings->rmem_max_bytes = ReadRmemMaxBytes();
  settings->packet_socket_allowed = options.use_packet_socket;
  settings->warnings.clear();
  if (settings->socket_buffer_granted_bytes < options.socket_buffer_bytes) {
    settings->warnings.push_back(
        "socket_buffer_bytes = " + std::to_string(options.socket_buffer_bytes) +
        ": the kernel granted only " + std::to_string(settings->socket_buffer_granted_bytes) +
        " (net.core.rmem_max = " + std::to_string(settings->rmem_max_bytes) +
        "); whole frames will be lost at high data rates. Install config/99-calibd-gige.conf "
        "into /etc/sysctl.d/ and run 'sysctl --system'");
  }
  return Status::Ok();
}

}  // namespace internal

using internal::DescribeCameras;
using internal::DiscoveryMutex;
using internal::GainIsRaw;
using internal::OpenCamera;
using internal::OrEmpty;
using internal::ReadIdentity;
using internal::TakeError;

std::vector<CameraIdentity> ListCameras() {
  std::lock_guard lock(DiscoveryMutex());
  arv_update_device_list();
  std::vector<CameraIdentity> cameras;
  const unsigned n = arv_get_n_devices();
  for (unsigned i = 0; i < n; ++i) {
    if (OrEmpty(arv_get_device_protocol(i)) != "GigEVision") continue;
    CameraIdentity c;
    c.device_id = OrEmpty(arv_get_device_id(i));
    c.serial = OrEmpty(arv_get_device_serial_nbr(i));
    c.address = OrEmpty(arv_get_device_address(i));
    c.vendor = OrEmpty(arv_get_device_vendor(i));
    c.model = OrEmpty(arv_get_device_model(i));
    cameras.push_back(std::move(c));
  }
  return cameras;
}

int GrantedSocketBufferBytes(int requested_bytes) {
  const int fd = socket(AF_INET, SOCK_DGRAM, 0);
  if (fd < 0) return 0;
  setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &requested_bytes, sizeof(requested_bytes));
  int granted = 0;
  socklen_t length = sizeof(granted);
  getsockopt(fd, SOL_SOCKET, SO_RCVBUF, &granted, &length);
  close(fd);
  // Linux reports twice the usable size (it counts its bookkeeping overhead).
  return granted / 2;
}

int ReadRmemMaxBytes() {
  std::ifstream in("/proc/sys/net/core/rmem_max");
  long long value = 0;
  if (!(in >> value)) return 0;
  return static_cast<int>(std::min<long long>(value, INT32_MAX));
}

Status ProbeCamera(const std::string& camera_id, bool negotiate_packet_size, CameraProbe* probe) {
  if (camera_id.empty()) {
    return Status::Error(
        "camera = '': must name a camera (IPv4 address, serial number or "
        "device id); " +
        DescribeCameras(ListCameras()));
  }
  ArvCamera* camera = nullptr;
  if (Status s = OpenCamera(camera_id, &camera, true); !s.ok()) return s;
  Status status = ReadIdentity(camera, &probe->identity);
  GError* error = nullptr;
  if (status.ok()) {
    arv_camera_get_region(camera, &probe->offset_x, &probe->offset_y, &probe->width, &probe->height,
                          &error);
    g_clear_error(&error);
    probe->pixel_format = OrEmpty(arv_camera_get_pixel_format_as_string(camera, &error));
    g_clear_error(&error);
    probe->exposure_us = arv_camera_get_exposure_time(camera, &error);
    g_clear_error(&error);
    probe->gain = arv_camera_get_gain(camera, &error);
    g_clear_error(&error);
    probe->gain_is_raw = GainIsRaw(camera);
    probe->fps = arv_camera_get_frame_rate(camera, &error);
    g_clear_error(&error);
    if (arv_camera_is_gv_device(camera)) {
      probe->packet_size_bytes = static_cast<int>(arv_camera_gv_get_packet_size(camera, &error));
      g_clear_error(&error);
      if (negotiate_packet_size) {
        probe->auto_packet_size_bytes =
            static_cast<int>(arv_camera_gv_auto_packet_size(camera, &error));
        if (std::string e = TakeError(&error); !e.empty()) {
          status = Status::Unavailable("packet size negotiation failed (" + e + ")");
        }
      }
    }
  }
  g_object_unref(camera);
  return status;
}

}  // namespace calibd
