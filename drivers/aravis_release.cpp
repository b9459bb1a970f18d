// The release thread of drivers/internal/aravis_release.h, and WaitForCameraReleases().
#include "drivers/internal/aravis_release.h"

#include <pthread.h>

#include <thread>

#include "drivers/aravis_source.h"

namespace calibd {
namespace internal {

Releaser::Releaser() {
  std::thread([this] { Run(); }).detach();
}

void Releaser::Run() {
  pthread_setname_np(pthread_self(), "calibd-release");
  std::unique_lock lock(mutex_);
  while (true) {
    wake_.wait(lock, [&] { return !queue_.empty(); });
    auto [connection, stop] = queue_.front();
    queue_.pop_front();
    lock.unlock();
    if (stop) {
      GError* error = nullptr;
      arv_camera_stop_acquisition(connection.camera, &error);
      g_clear_error(&error);
    }
    if (connection.stream) g_object_unref(connection.stream);
    g_object_unref(connection.camera);
    lock.lock();
    if (--pending_ == 0) idle_.notify_all();
  }
}

}  // namespace internal

bool WaitForCameraReleases(std::chrono::milliseconds timeout) {
  return internal::Releaser::Get().WaitIdle(timeout);
}

}  // namespace calibd
