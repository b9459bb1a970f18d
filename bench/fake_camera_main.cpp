// One fake GigE Vision camera (Aravis's, drivers/fake_gige_camera.h) serving a replay
// directory's images byte for byte, until SIGTERM or SIGINT: the test rig of
// bench/four_cameras_bench.py, which runs one of these per camera (a process each, because a
// process holds at most one FakeGigeCamera). The rate is the client's: the daemon configures
// the camera as a real one (camera.fps = 30; before that the fake streams at 25 Hz).
//
//   calibd_fake_camera --address 127.0.0.2 --serial CALIBD-FAKE-2
//                      [--replay DIR] [--width 1624 --height 1234]
//
// DIR (default: the bundled replay_data/manta_seed15) is served as its stream.json lists the
// frames (each view held for several frames, as an operator holds the board), or, without one,
// its images in file-name order. Images are read as 8-bit grey and must all be the sensor size,
// so that every frame of a full-sensor Mono8 client is one of them. Prints "ready ADDRESS" on
// stdout once the camera listens, "filled N" (frames sent since the start) at every SIGUSR1,
// so that a benchmark can tell frames the camera never sent from frames the client lost, and
// the frames served at exit.
#include <pthread.h>
#include <signal.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "drivers/fake_gige_camera.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

struct Arguments {
  FakeGigeCameraOptions camera;
  std::string replay = CALIBD_SOURCE_DIR "/replay_data/manta_seed15";
};

[[noreturn]] void Usage(const std::string& error) {
  std::fprintf(stderr,
               "calibd_fake_camera: %s\n"
               "usage: calibd_fake_camera --address IPV4 --serial SERIAL [--replay DIR] "
               "[--width PX --height PX]\n",
               error.c_str());
  std::exit(2);
}

Arguments Parse(int argc, char** argv) {
  Arguments a;
  for (int i = 1; i < argc; ++i) {
    const std::string key = argv[i];
    if (i + 1 >= argc) Usage(key + ": missing value");
    const std::string value = argv[++i];
    try {
      if (key == "--address") {
        a.camera.address = value;
      } else if (key == "--serial") {
        a.camera.serial = value;
      } else if (key == "--replay") {
        a.replay = value;
      } else if (key == "--width") {
        a.camera.sensor_width = std::stoi(value);
      } else if (key == "--height") {
        a.camera.sensor_height = std::stoi(value);
      } else {
        Usage("unknown option " + key);
      }
    } catch (const std::exception&) {
      Usage(key + " = '" + value + "': not a number");
    }
  }
  if (a.camera.sensor_width <= 0 || a.camera.sensor_height <= 0) {
    Usage("--width and --height must be > 0");
  }
  return a;
}

// The frames' files in serving order: stream.json's list, else the folder's images.
std::vector<fs::path> FrameFiles(const fs::path& dir) {
  std::vector<fs::path> files;
  const fs::path stream = dir / "stream.json";
  if (fs::exists(stream)) {
    std::ifstream in(stream);
    const nlohmann::json manifest = nlohmann::json::parse(in, nullptr, /*allow_exceptions=*/false);
    if (!manifest.is_object() || !manifest.contains("frames") || !manifest["frames"].is_array()) {
      Usage(stream.string() + ": expected an object with a \"frames\" array");
    }
    for (const auto& frame : manifest["frames"]) {
      if (!frame.is_object() || !frame.contains("file") || !frame["file"].is_string()) {
        Usage(stream.string() + ": every frame needs a \"file\" string");
      }
      files.push_back(dir / frame["file"].get<std::string>());
    }
    return files;
  }
  std::error_code error;
  for (const auto& entry : fs::directory_iterator(dir, error)) {
    const std::string ext = entry.path().extension().string();
    if (ext == ".png" || ext == ".pgm" || ext == ".tif" || ext == ".tiff" || ext == ".bmp") {
      files.push_back(entry.path());
    }
  }
  if (error) Usage(dir.string() + ": cannot list (" + error.message() + ")");
  std::sort(files.begin(), files.end());
  return files;
}

// Decoded once per distinct file; the list shares the pixels of repeated files.
std::vector<cv::Mat> LoadImages(const Arguments& a) {
  const std::vector<fs::path> files = FrameFiles(a.replay);
  if (files.empty()) Usage(a.replay + ": no images (stream.json or *.png)");
  std::vector<cv::Mat> images;
  std::vector<std::pair<fs::path, cv::Mat>> decoded;
  for (const auto& file : files) {
    auto it = std::find_if(decoded.begin(), decoded.end(),
                           [&](const auto& d) { return d.first == file; });
    if (it == decoded.end()) {
      cv::Mat image = cv::imread(file.string(), cv::IMREAD_GRAYSCALE);
      if (image.empty()) Usage(file.string() + ": cannot read as an image");
      if (image.cols != a.camera.sensor_width || image.rows != a.camera.sensor_height) {
        Usage(file.string() + ": " + std::to_string(image.cols) + "x" + std::to_string(image.rows) +
              ", the sensor is " + std::to_string(a.camera.sensor_width) + "x" +
              std::to_string(a.camera.sensor_height));
      }
      decoded.emplace_back(file, image);
      it = decoded.end() - 1;
    }
    images.push_back(it->second);
  }
  return images;
}

int Main(int argc, char** argv) {
  const Arguments a = Parse(argc, argv);
  const std::vector<cv::Mat> images = LoadImages(a);

  // Block the stop signals before any thread exists (Aravis starts its own), so every thread
  // inherits the mask and sigwait below is the one place they arrive.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGTERM);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGUSR1);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

  FakeGigeCamera camera(a.camera);  // waits for the address's lock (another fake camera's)
  camera.SetImages(images);
  if (Status s = camera.Plug(); !s.ok()) {
    std::fprintf(stderr, "calibd_fake_camera: %s\n", s.error.c_str());
    return 1;
  }
  std::printf("ready %s serial %s, %zu frames of %dx%d from %s\n", a.camera.address.c_str(),
              a.camera.serial.c_str(), images.size(), a.camera.sensor_width, a.camera.sensor_height,
              a.replay.c_str());
  std::fflush(stdout);
  int signal_number = 0;
  while (sigwait(&stop_signals, &signal_number) == 0 && signal_number == SIGUSR1) {
    std::printf("filled %llu\n", static_cast<unsigned long long>(camera.NumFramesFilled()));
    std::fflush(stdout);
  }
  std::printf("stopped by signal %d: %llu frames filled, %llu with an image\n", signal_number,
              static_cast<unsigned long long>(camera.NumFramesFilled()),
              static_cast<unsigned long long>(camera.NumImageFramesFilled()));
  return 0;
}

}  // namespace
}  // namespace calibd

int main(int argc, char** argv) { return calibd::Main(argc, argv); }
