// The acquisition thread against a scripted FrameSource: a camera that cannot be opened is a
// state with its error, retried until it opens; frames are counted, refused ones (and ones
// whose processing throws) counted as invalid with the latest reason; the end of a recording
// is told once. Conditions are waited for with deadlines that only bound a failure.
#include "daemon/acquisition.h"

#include <atomic>
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <stdexcept>
#include <thread>

#include <gtest/gtest.h>

namespace calibd {
namespace {

using namespace std::chrono_literals;

// Fails Open() `open_failures` times, then delivers `frames` frames and, if `ends`, ends.
class ScriptedSource : public FrameSource {
 public:
  ScriptedSource(int open_failures, int frames, bool ends)
      : open_failures_(open_failures), frames_(frames), ends_(ends) {}
  Status Open() override {
    std::lock_guard lock(mu_);
    if (open_failures_ > 0) {
      --open_failures_;
      return Status::Unavailable("no camera (scripted)");
    }
    state_ = SourceState::kOpen;
    return Status::Ok();
  }
  Status Start() override {
    std::lock_guard lock(mu_);
    state_ = SourceState::kStreaming;
    return Status::Ok();
  }
  void Stop() override {
    std::lock_guard lock(mu_);
    state_ = SourceState::kClosed;
  }
  WaitStatus WaitForFrame(std::chrono::milliseconds timeout, Frame* frame) override {
    std::unique_lock lock(mu_);
    if (sent_ < frames_) {
      ++sent_;
      frame->image = cv::Mat(8, 8, CV_8UC1, cv::Scalar(sent_));
      frame->pixel_format = PixelFormat::kMono8;
      frame->frame_id = static_cast<uint64_t>(sent_);
      frame->host_timestamp_ns = sent_ * 33'000'000LL;
      return WaitStatus::kFrame;
    }
    if (ends_) {
      state_ = SourceState::kEnded;
      return WaitStatus::kEnded;
    }
    lock.unlock();
    std::this_thread::sleep_for(std::min(timeout, std::chrono::milliseconds(10)));
    return WaitStatus::kTimeout;
  }
  SourceStatistics Statistics() const override { return {}; }
  SourceState State() const override {
    std::lock_guard lock(mu_);
    return state_;
  }

 private:
  mutable std::mutex mu_;
  int open_failures_;
  int frames_;
  bool ends_;
  int sent_ = 0;
  SourceState state_ = SourceState::kClosed;
};

class RecordingListener : public Acquisition::Listener {
 public:
  std::function<std::string(const Frame&)> on_frame = [](const Frame&) { return std::string(); };
  void OnOpened(int64_t frames) override {
    std::lock_guard lock(mu);
    opened = true;
    recording_frames = frames;
  }
  std::string OnFrame(const Frame& frame) override {
    {
      std::lock_guard lock(mu);
      ++frames;
    }
    return on_frame(frame);
  }
  void OnEnded(uint64_t n) override {
    std::lock_guard lock(mu);
    ++ended;
    ended_after = n;
  }
  void OnSecond() override {}
  void OnCycle() override {
    std::lock_guard lock(mu);
    ++cycles;
    changed.notify_all();
  }
  bool WaitFor(const std::function<bool()>& done) {
    std::unique_lock lock(mu);
    return changed.wait_for(lock, 30s, done);
  }
  std::mutex mu;
  std::condition_variable changed;
  bool opened = false;
  int64_t recording_frames = -1;
  int frames = 0;
  int ended = 0;
  uint64_t ended_after = 0;
  int cycles = 0;
};

TEST(AcquisitionTest, ACameraThatCannotBeOpenedIsAStateWithItsErrorUntilItOpens) {
  ScriptedSource source(/*open_failures=*/1, /*frames=*/3, /*ends=*/true);
  RecordingListener listener;
  Acquisition acquisition(&source, CameraConfig::Source::kAravis, &listener);
  acquisition.Start();
  ASSERT_TRUE(listener.WaitFor([&] { return listener.cycles > 0; }));
  {
    const CameraFigures f = acquisition.Figures();
    if (!listener.opened) {  // still in the retry second
      EXPECT_FALSE(f.connected);
      EXPECT_EQ(f.error, "no camera (scripted)");
    }
  }
  ASSERT_TRUE(listener.WaitFor([&] { return listener.ended == 1; }));
  acquisition.Stop();
  const CameraFigures f = acquisition.Figures();
  EXPECT_TRUE(listener.opened);
  EXPECT_EQ(listener.recording_frames, 0);  // not a replay
  EXPECT_EQ(f.frames, 3u);
  EXPECT_EQ(listener.frames, 3);
  EXPECT_EQ(f.invalid, 0u);
  EXPECT_TRUE(f.error.empty()) << f.error;  // cleared once streaming
  EXPECT_EQ(listener.ended, 1);             // told once, although the source says so again
  EXPECT_EQ(listener.ended_after, 3u);
  EXPECT_GT(f.fps, 0.0);
}

TEST(AcquisitionTest, RefusedFramesAndFramesWhoseProcessingThrowsAreCountedAsInvalid) {
  ScriptedSource source(0, 4, true);
  RecordingListener listener;
  listener.on_frame = [](const Frame& frame) -> std::string {
    if (frame.frame_id == 2) return "empty image";
    if (frame.frame_id == 3) throw std::runtime_error("boom");
    return "";
  };
  Acquisition acquisition(&source, CameraConfig::Source::kReplay, &listener);
  acquisition.Start();
  ASSERT_TRUE(listener.WaitFor([&] { return listener.ended == 1; }));
  acquisition.Stop();
  const CameraFigures f = acquisition.Figures();
  EXPECT_EQ(f.frames, 4u);
  EXPECT_EQ(f.invalid, 2u);
  EXPECT_EQ(f.last_invalid, "frame 3: processing it failed: boom");
}

TEST(AcquisitionTest, StopIsIdempotentAndStopsTheSource) {
  ScriptedSource source(0, 0, false);
  RecordingListener listener;
  Acquisition acquisition(&source, CameraConfig::Source::kReplay, &listener);
  acquisition.Start();
  ASSERT_TRUE(listener.WaitFor([&] { return listener.cycles > 2; }));
  EXPECT_EQ(source.State(), SourceState::kStreaming);
  acquisition.Stop();
  acquisition.Stop();
  EXPECT_EQ(source.State(), SourceState::kClosed);
}

}  // namespace
}  // namespace calibd
