#include "daemon/acquisition.h"

#include <pthread.h>

#include <spdlog/spdlog.h>

#include "drivers/replay_source.h"

namespace calibd {

void Acquisition::Start() {
  thread_ = std::jthread([this](std::stop_token stop) { Loop(stop); });
  // Named so profiles (and bench/four_cameras_bench.py's per-thread CPU) can tell the frame
  // processing apart from the source's own threads (calibd-acq: Aravis's buffers).
  pthread_setname_np(thread_.native_handle(), "calibd-frames");
}

void Acquisition::Stop() {
  thread_.request_stop();
  if (thread_.joinable()) thread_.join();
}

CameraFigures Acquisition::Figures() const {
  std::lock_guard lock(figures_mu_);
  return figures_;
}

void Acquisition::SetErrorLocked(const std::string& error) {
  if (figures_.error != error) spdlog::warn("camera: {}", error);
  figures_.error = error;
  figures_.connected = false;
}

void Acquisition::CountInvalidLocked(uint64_t frame_id, const std::string& why) {
  ++figures_.invalid;
  figures_.last_invalid = "frame " + std::to_string(frame_id) + ": " + why;
  if (why != logged_invalid_) {
    spdlog::error("camera: refused {} (frames like it are counted in status, camera.invalid)",
                  figures_.last_invalid);
    logged_invalid_ = why;
  }
}

void Acquisition::Loop(std::stop_token stop) {
  bool opened = false;
  bool started = false;
  bool ended = false;
  auto last_second = std::chrono::steady_clock::time_point{};
  while (!stop.stop_requested()) {
    if (!opened) {
      const calibd::Status s = source_->Open();
      if (!s.ok()) {
        {
          std::lock_guard lock(figures_mu_);
          SetErrorLocked(s.error);
          figures_.state = source_->State();
        }
        listener_->OnCycle();
        // A missing camera is a state, not a failure: try again in a second.
        for (int i = 0; i < 10 && !stop.stop_requested(); ++i) {
          std::this_thread::sleep_for(std::chrono::milliseconds(100));
        }
        continue;
      }
      opened = true;
      int64_t recording_frames = 0;
      if (auto* replay = dynamic_cast<ReplaySource*>(source_)) {
        recording_frames = static_cast<int64_t>(replay->Files().size());
      }
      listener_->OnOpened(recording_frames);
    }
    if (!started) {
      const calibd::Status s = source_->Start();
      if (!s.ok()) {
        {
          std::lock_guard lock(figures_mu_);
          SetErrorLocked(s.error);
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(500));
        continue;
      }
      started = true;
      std::lock_guard lock(figures_mu_);
      figures_.error.clear();
      spdlog::info("camera streaming ({})", CameraSourceName(kind_));
    }
    Frame frame;
    const WaitStatus w = source_->WaitForFrame(std::chrono::milliseconds(100), &frame);
    uint64_t frames;
    {
      std::lock_guard lock(figures_mu_);
      figures_.stats = source_->Statistics();
      figures_.state = source_->State();
      figures_.connected = figures_.state == SourceState::kStreaming;
      if (w == WaitStatus::kFrame) {
        ++figures_.frames;
        if (last_frame_ns_ > 0 && frame.host_timestamp_ns > last_frame_ns_) {
          const double instant =
              1e9 / static_cast<double>(frame.host_timestamp_ns - last_frame_ns_);
          figures_.fps = figures_.fps == 0.0 ? instant : 0.9 * figures_.fps + 0.1 * instant;
        }
        last_frame_ns_ = frame.host_timestamp_ns;
      }
      frames = figures_.frames;
    }
    if (w == WaitStatus::kEnded) {
      if (!ended) {
        ended = true;
        spdlog::info("the recording has ended after {} frames", frames);
        listener_->OnEnded(frames);
        listener_->OnCycle();
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
      continue;
    }
    // The status once a second, for dashboards that subscribe instead of polling.
    const auto now = std::chrono::steady_clock::now();
    if (now - last_second >= std::chrono::seconds(1)) {
      last_second = now;
      listener_->OnSecond();
    }
    if (w == WaitStatus::kFrame) {
      std::string invalid;
      try {
        invalid = listener_->OnFrame(frame);
      } catch (const std::exception& e) {
        // Not expected (CheckFrameImage refuses what OpenCV would throw on), but a frame must
        // never end the daemon: it is counted as invalid, and the next one comes.
        std::string what = e.what();
        if (what.size() > 200) what = what.substr(0, 200) + "...";
        invalid = "processing it failed: " + what;
      }
      if (!invalid.empty()) {
        std::lock_guard lock(figures_mu_);
        CountInvalidLocked(frame.frame_id, invalid);
      }
    }
    listener_->OnCycle();
  }
  if (started) source_->Stop();
}

}  // namespace calibd
