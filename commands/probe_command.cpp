// calibd probe: who a GigE Vision camera is and how it is set, without changing it (unless
// packet size negotiation is asked for).
#include <cstdio>
#include <string>
#include <vector>

#include <spdlog/spdlog.h>
#include <nlohmann/json.hpp>

#include "commands/arguments.h"
#include "commands/commands.h"
#include "drivers/aravis_source.h"

namespace calibd {
namespace {

constexpr const char* kProbeUsage =
    "usage: calibd probe [--camera ID] [--negotiate-packet-size] [--json]\n"
    "\n"
    "Prints a camera's identity, sensor size, pixel formats, current region, exposure, gain,\n"
    "frame rate and packet size. Without --camera, lists the cameras that answer discovery.\n"
    "\n"
    "  --camera ID               IPv4 address, serial number or Aravis device id\n"
    "  --negotiate-packet-size   also run packet size negotiation (sets it on the camera)\n"
    "  --json                    print JSON instead of text\n"
    "\n"
    "Exit status: 0 success, 1 camera not found or not answering, 2 usage error.\n";

}  // namespace

int RunProbeCommand(const std::vector<std::string>& args) {
  static const CommandLineSpec kSpec = {
      "probe",           kProbeUsage, {"--camera"}, {"--negotiate-packet-size", "--json"}, {},
      /*last_wins=*/true};
  CommandLine line;
  if (const auto status = ParseCommandLine(kSpec, args, &line)) return *status;
  const std::string camera = line.Value("--camera");
  const bool negotiate = line.Flag("--negotiate-packet-size");
  const bool json = line.Flag("--json");
  if (camera.empty()) {
    const std::vector<CameraIdentity> cameras = ListCameras();
    if (json) {
      std::printf("%s\n", nlohmann::json(cameras).dump(1).c_str());
    } else {
      if (cameras.empty()) std::printf("no GigE Vision camera answered discovery\n");
      for (const auto& c : cameras) {
        std::printf("%s  serial %s  %s %s  %s\n", c.device_id.c_str(), c.serial.c_str(),
                    c.vendor.c_str(), c.model.c_str(), c.address.c_str());
      }
    }
    return cameras.empty() ? 1 : 0;
  }
  CameraProbe probe;
  const Status status = ProbeCamera(camera, negotiate, &probe);
  if (!status.ok()) {
    spdlog::error("calibd probe: {}", status.error);
    return 1;
  }
  if (json) {
    std::printf("%s\n", nlohmann::json(probe).dump(1).c_str());
    return 0;
  }
  const CameraIdentity& id = probe.identity;
  std::string formats;
  for (const auto& f : id.pixel_formats) formats += (formats.empty() ? "" : ", ") + f;
  std::printf("camera        %s %s\n", id.vendor.c_str(), id.model.c_str());
  std::printf("serial        %s\n", id.serial.c_str());
  std::printf("device id     %s\n", id.device_id.c_str());
  std::printf("address       %s\n", id.address.c_str());
  std::printf("sensor        %d x %d px\n", id.sensor_width, id.sensor_height);
  std::printf("pixel formats %s\n", formats.c_str());
  std::printf("region        %d x %d + %d + %d px, %s\n", probe.width, probe.height, probe.offset_x,
              probe.offset_y, probe.pixel_format.c_str());
  std::printf("exposure      %.1f us\n", probe.exposure_us);
  std::printf("gain          %.2f %s\n", probe.gain, probe.gain_is_raw ? "(raw units)" : "dB");
  std::printf("frame rate    %.3f Hz\n", probe.fps);
  std::printf("packet size   %d bytes", probe.packet_size_bytes);
  if (negotiate) std::printf(" (negotiated: %d bytes)", probe.auto_packet_size_bytes);
  std::printf("\n");
  const int granted = GrantedSocketBufferBytes(16 << 20);
  std::printf("rcv buffer    16777216 bytes asked, %d granted (net.core.rmem_max = %d)%s\n",
              granted, ReadRmemMaxBytes(),
              granted < (16 << 20) ? ": install config/99-calibd-gige.conf" : "");
  return 0;
}

}  // namespace calibd
