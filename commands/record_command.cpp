// calibd record: writes N complete frames from a GigE Vision camera as lossless PNGs plus a
// manifest (the format drivers/replay_source.h reads), then prints the stream statistics.
#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <spdlog/spdlog.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "commands/arguments.h"
#include "commands/commands.h"
#include "drivers/aravis_source.h"

namespace calibd {
namespace {

constexpr const char* kRecordUsage =
    "usage: calibd record --camera ID --frames N --out DIR [options]\n"
    "\n"
    "Records N complete frames as frame000000.png ... (lossless; Bayer stays raw) plus\n"
    "DIR/manifest.json (timestamps, camera, settings, statistics), replayable later.\n"
    "\n"
    "  --camera ID          IPv4 address, serial number or Aravis device id\n"
    "  --frames N           number of frames to write (> 0)\n"
    "  --out DIR            output folder (created; existing frame files are overwritten)\n"
    "  --width W --height H region size, px (default: full sensor)\n"
    "  --offset-x X --offset-y Y  region offset, px (default 0)\n"
    "  --pixel-format F     Mono8 (default), Mono12, Mono16, BayerRG8, BayerGB8, BayerGR8,\n"
    "                       BayerBG8\n"
    "  --exposure-us E      exposure time, us (default: keep the camera's)\n"
    "  --gain-db G          gain, dB (default: keep the camera's)\n"
    "  --fps F              frame rate, Hz (default: keep the camera's)\n"
    "  --packet-size P      auto (default) or bytes, e.g. 1500 or 8228\n"
    "  --buffers N          receive buffers (default: one second of frames)\n"
    "  --packet-socket      allow Aravis's raw packet socket (root only; default off)\n"
    "  --max-seconds S      give up after S s (default 60 + 3 N / fps)\n"
    "  --writers N          PNG encoding threads (default 2); a frame that arrives while N\n"
    "                       are busy and 16 frames wait is skipped and counted\n"
    "\n"
    "Exit status: 0 all frames written, 1 camera unreachable or fewer frames than asked,\n"
    "2 usage error, 78 configuration error.\n";

// Encodes frames as PNG on `num_threads` threads. TryPush() never waits: it refuses a frame
// when kQueueCapacity frames already wait. Finish() returns the manifest entries of the files
// written, in file order.
class PngWriters {
 public:
  static constexpr size_t kQueueCapacity = 16;

  PngWriters(int num_threads, std::filesystem::path dir) : dir_(std::move(dir)) {
    for (int i = 0; i < num_threads; ++i) threads_.emplace_back([this] { Run(); });
  }
  ~PngWriters() { Finish(); }

  bool TryPush(int index, const Frame& frame) {
    std::lock_guard lock(mutex_);
    if (queue_.size() >= kQueueCapacity) return false;
    Frame copy = frame;
    copy.image = frame.image.clone();  // the source's slot goes back to it at once
    queue_.push_back({index, std::move(copy)});
    wake_.notify_one();
    return true;
  }

  bool Failed() const {
    std::lock_guard lock(mutex_);
    return failed_;
  }

  std::vector<nlohmann::json> Finish() {
    {
      std::lock_guard lock(mutex_);
      done_ = true;
    }
    wake_.notify_all();
    for (auto& thread : threads_) {
      if (thread.joinable()) thread.join();
    }
    std::vector<nlohmann::json> entries;
    std::lock_guard lock(mutex_);
    for (auto& [index, entry] : written_) entries.push_back(entry);
    return entries;
  }

 private:
  void Run() {
    const std::vector<int> params = {cv::IMWRITE_PNG_COMPRESSION, 1};
    std::unique_lock lock(mutex_);
    while (true) {
      wake_.wait(lock, [&] { return done_ || !queue_.empty(); });
      if (queue_.empty()) return;
      auto [index, frame] = std::move(queue_.front());
      queue_.pop_front();
      lock.unlock();
      char name[32];
      std::snprintf(name, sizeof(name), "frame%06d.png", index);
      const bool ok = cv::imwrite((dir_ / name).string(), frame.image, params);
      lock.lock();
      if (!ok) {
        spdlog::error("calibd record: cannot write '{}'", (dir_ / name).string());
        failed_ = true;
        continue;
      }
      written_[index] = {{"file", name},
                         {"frame_id", frame.frame_id},
                         {"camera_timestamp_ns", frame.camera_timestamp_ns},
                         {"host_timestamp_ns", frame.host_timestamp_ns},
                         {"pixel_format", PixelFormatName(frame.pixel_format)},
                         {"exposure_us", frame.exposure_us},
                         {"gain_db", frame.gain_db}};
    }
  }

  const std::filesystem::path dir_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<std::pair<int, Frame>> queue_;
  std::map<int, nlohmann::json> written_;
  bool failed_ = false;
  bool done_ = false;
  std::vector<std::thread> threads_;
};

bool ParseInt(const std::string& text, int* value) {
  try {
    size_t used = 0;
    *value = std::stoi(text, &used);
    return used == text.size();
  } catch (...) {
    return false;
  }
}

bool ParseDouble(const std::string& text, double* value) {
  try {
    size_t used = 0;
    *value = std::stod(text, &used);
    return used == text.size();
  } catch (...) {
    return false;
  }
}

}  // namespace

static int Record(const std::vector<std::string>& args) {
  static const CommandLineSpec kSpec = {
      "record",
      kRecordUsage,
      {"--camera", "--frames", "--out", "--width", "--height", "--offset-x", "--offset-y",
       "--pixel-format", "--exposure-us", "--gain-db", "--fps", "--packet-size", "--buffers",
       "--max-seconds", "--writers"},
      {"--packet-socket"},
      {"--camera", "--frames", "--out"},
      /*last_wins=*/true};
  CommandLine values;
  if (const auto status = ParseCommandLine(kSpec, args, &values)) return *status;
  AravisSourceOptions options;
  options.camera = values.Value("--camera");
  options.bayer_output = BayerOutput::kRaw;  // a recording keeps what the camera sent
  std::vector<std::string> errors;
  int num_frames = 0;
  if (!ParseInt(values.Value("--frames"), &num_frames) || num_frames <= 0) {
    errors.push_back(
        fmt::format("--frames = '{}': must be an integer > 0", values.Value("--frames")));
  }
  const std::map<std::string, int*> ints = {{"--width", &options.width},
                                            {"--height", &options.height},
                                            {"--offset-x", &options.offset_x},
                                            {"--offset-y", &options.offset_y},
                                            {"--buffers", &options.num_buffers}};
  for (const auto& [key, target] : ints) {
    if (values.Has(key) && !ParseInt(values.Value(key), target)) {
      errors.push_back(fmt::format("{} = '{}': must be an integer", key, values.Value(key)));
    }
  }
  const std::map<std::string, double*> doubles = {{"--exposure-us", &options.exposure_us},
                                                  {"--gain-db", &options.gain_db},
                                                  {"--fps", &options.fps}};
  for (const auto& [key, target] : doubles) {
    if (values.Has(key) && !ParseDouble(values.Value(key), target)) {
      errors.push_back(fmt::format("{} = '{}': must be a number", key, values.Value(key)));
    }
  }
  if (values.Has("--pixel-format")) options.pixel_format = values.Value("--pixel-format");
  if (values.Has("--packet-size") &&
      !ParsePacketSize(values.Value("--packet-size"), &options.packet_size_bytes)) {
    errors.push_back(fmt::format(
        "--packet-size = '{}': must be 'auto' or a packet size in bytes such as 1500 or 8228",
        values.Value("--packet-size")));
  }
  options.use_packet_socket = values.Has("--packet-socket");
  int num_writers = 2;
  if (values.Has("--writers") &&
      (!ParseInt(values.Value("--writers"), &num_writers) || num_writers < 1 || num_writers > 16)) {
    errors.push_back(
        fmt::format("--writers = '{}': must be an integer 1..16", values.Value("--writers")));
  }
  double max_seconds = 0.0;
  if (values.Has("--max-seconds") &&
      (!ParseDouble(values.Value("--max-seconds"), &max_seconds) || !(max_seconds > 0.0))) {
    errors.push_back(
        fmt::format("--max-seconds = '{}': must be a number > 0", values.Value("--max-seconds")));
  }
  for (const auto& e : options.Validate()) errors.push_back(e);
  if (!errors.empty()) {
    for (const auto& e : errors) spdlog::error("calibd record: {}", e);
    return 78;
  }

  const std::filesystem::path out_dir(values.Value("--out"));
  std::error_code ec;
  std::filesystem::create_directories(out_dir, ec);
  if (ec) {
    spdlog::error("calibd record: --out = '{}': cannot create the folder ({})", out_dir.string(),
                  ec.message());
    return 78;
  }

  AravisSource source(options);
  const Status opened = source.Open();
  if (!opened.ok()) {
    spdlog::error("calibd record: {}", opened.error);
    return opened.code == Status::Code::kUnavailable ? 1 : 78;
  }
  const CameraIdentity identity = source.Identity();
  const AravisSettings settings = source.Settings();
  spdlog::info("calibd record: {} {} (serial {}, {}), {}x{}+{}+{} {}, {:.3f} fps, packet size {}{}",
               identity.vendor, identity.model, identity.serial, identity.address, settings.width,
               settings.height, settings.offset_x, settings.offset_y, settings.pixel_format,
               settings.fps, settings.packet_size_bytes,
               settings.packet_size_negotiated ? " (negotiated)" : "");
  for (const auto& warning : settings.warnings) spdlog::warn("calibd record: {}", warning);
  if (Status s = source.Start(); !s.ok()) {
    spdlog::error("calibd record: {}", s.error);
    return 1;
  }

  if (max_seconds <= 0.0) max_seconds = 60.0 + 3.0 * num_frames / std::max(1.0, settings.fps);
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(max_seconds));
  // PNG encoding (13-60 ms for a full Manta frame) runs on writer threads, so the consumer
  // loop keeps taking frames from the source while earlier ones are encoded.
  PngWriters writers(num_writers, out_dir);
  Frame frame;
  int accepted = 0;
  uint64_t num_writer_skipped = 0;
  SourceState last_state = SourceState::kStreaming;
  while (accepted < num_frames && !writers.Failed() &&
         std::chrono::steady_clock::now() < deadline) {
    const WaitStatus status = source.WaitForFrame(std::chrono::milliseconds(200), &frame);
    const SourceState state = source.State();
    if (state != last_state) {
      if (state == SourceState::kDisconnected) {
        spdlog::warn("calibd record: camera lost ({}); retrying", source.LastError());
      } else if (state == SourceState::kStreaming) {
        spdlog::info("calibd record: camera back, streaming again");
      }
      last_state = state;
    }
    if (status != WaitStatus::kFrame) continue;
    if (!writers.TryPush(accepted, frame)) {
      ++num_writer_skipped;  // every writer busy and the queue full
      continue;
    }
    ++accepted;
  }
  const std::vector<nlohmann::json> entries = writers.Finish();
  const int written = static_cast<int>(entries.size());
  const bool write_failed = writers.Failed();
  nlohmann::json manifest_frames = nlohmann::json::array();
  for (const auto& entry : entries) manifest_frames.push_back(entry);
  source.Stop();
  const SourceStatistics stats = source.Statistics();

  nlohmann::json manifest = {{"camera", identity},
                             {"settings", source.Settings()},
                             {"frames", manifest_frames},
                             {"statistics", stats},
                             {"num_writer_skipped", num_writer_skipped}};
  std::ofstream out(out_dir / "manifest.json");
  out << manifest.dump(1) << "\n";
  out.close();
  if (!out) {
    spdlog::error("calibd record: cannot write '{}'", (out_dir / "manifest.json").string());
    return 1;
  }
  std::printf("recorded %d of %d frames to %s\n", written, num_frames, out_dir.string().c_str());
  std::printf("stream: %s\n", stats.BriefReport().c_str());
  std::printf("writers: %llu frames skipped because every PNG writer was busy\n",
              static_cast<unsigned long long>(num_writer_skipped));
  if (write_failed) return 1;
  if (written < num_frames) {
    spdlog::error("calibd record: only {} of {} frames within {:.0f} s ({})", written, num_frames,
                  max_seconds, source.LastError());
    return 1;
  }
  return 0;
}

int RunRecordCommand(const std::vector<std::string>& args) {
  const int status = Record(args);
  // Let the camera be told to stop streaming and be released before the process exits.
  if (!WaitForCameraReleases(std::chrono::seconds(10))) {
    spdlog::warn("calibd record: the camera was not released within 10 s");
  }
  return status;
}

}  // namespace calibd
