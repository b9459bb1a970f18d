#!/usr/bin/env bash
# Installs everything calibd needs to build and test on Debian 12. Idempotent.
set -euo pipefail
packages=(
  build-essential cmake pkg-config
  libopencv-dev libeigen3-dev libspdlog-dev nlohmann-json3-dev
  libopencv-contrib-dev             # cv::aruco: ChArUco detection (core/charuco_detector.h)
  libaravis-dev libusb-1.0-0-dev   # aravis-0.8.pc requires libusb-1.0.pc
  libsystemd-dev systemd            # sd_notify; systemd-analyze checks the units in tests
  libmicrohttpd-dev                 # the daemon's HTTP server (daemon/http_server.h)
  libmosquitto-dev                  # the daemon's MQTT client (daemon/mqtt_publisher.h)
  mosquitto                         # tests publish to a real broker on loopback
  prometheus                        # tests check /metrics with its promtool
  openssl                           # tests make the certificates of a TLS broker
  libgtest-dev libgmock-dev libbenchmark-dev
  opencv-doc                        # OpenCV's sample views left01..14.jpg, real-photo tests
  python3-yaml python3-mrcal python3-opencv  # tests parse the exported ROS YAML, load the mrcal model, project with cv2
  chromium                          # tests open the HTML report headless
  clang-format                      # tests check every source against .clang-format
  python3
)
if [ "$(id -u)" -eq 0 ]; then sudo=(); else sudo=(sudo); fi
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  "${sudo[@]}" apt-get update -qq
  DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
