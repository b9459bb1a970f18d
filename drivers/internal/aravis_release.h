// A camera connection and the thread that releases it. Private to the drivers (arv.h).
#pragma once

#include <arv.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <memory>
#include <mutex>
#include <utility>

namespace calibd::internal {

// The control-lost flag of one connection. Aravis emits control-lost on its heartbeat thread;
// the handler only sets this flag. The flag lives as long as the device (destroy notify).
using LostFlag = std::shared_ptr<std::atomic<bool>>;

inline void OnControlLost(ArvDevice*, gpointer data) {
  (*static_cast<LostFlag*>(data))->store(true);
}

inline void DeleteLostFlag(gpointer data, GClosure*) { delete static_cast<LostFlag*>(data); }

struct Connection {
  ArvCamera* camera = nullptr;
  ArvStream* stream = nullptr;
  LostFlag lost;
  explicit operator bool() const { return camera != nullptr; }
};

// Releases cameras on its own thread: g_object_unref of a dead camera (and its stream) waits
// for GVCP timeouts, seconds in all. One per process, never destroyed, so that no caller
// (not even ~AravisSource) waits for a release; WaitForCameraReleases() lets a process that
// is about to exit finish them.
class Releaser {
 public:
  static Releaser& Get() {
    static Releaser* releaser = new Releaser();  // leaked on purpose: outlives every source
    return *releaser;
  }

  void Release(Connection connection, bool stop_acquisition) {
    if (!connection) return;
    {
      std::lock_guard lock(mutex_);
      queue_.push_back({connection, stop_acquisition});
      ++pending_;
    }
    wake_.notify_all();
  }

  bool WaitIdle(std::chrono::milliseconds timeout) {
    std::unique_lock lock(mutex_);
    return idle_.wait_for(lock, timeout, [&] { return pending_ == 0; });
  }

 private:
  Releaser();  // starts the thread ("calibd-release")
  void Run();

  std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable idle_;
  std::deque<std::pair<Connection, bool>> queue_;
  int pending_ = 0;  // queued or being released
};

}  // namespace calibd::internal
