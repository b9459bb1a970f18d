#include "daemon/request_thread.h"

#include <pthread.h>

namespace calibd {

RequestThread::RequestThread() {
  thread_ = std::thread([this] { Loop(); });
  pthread_setname_np(thread_.native_handle(), "calibd-requests");
}

void RequestThread::Post(Task task) {
  {
    std::lock_guard lock(mu_);
    if (!stopping_) {
      tasks_.push_back(std::move(task));
      wake_.notify_one();
      return;
    }
  }
  task(true);
}

void RequestThread::Stop() {
  {
    std::lock_guard lock(mu_);
    if (stopping_) return;
    stopping_ = true;
    wake_.notify_one();
  }
  if (thread_.joinable()) thread_.join();
}

bool RequestThread::Stopping() const {
  std::lock_guard lock(mu_);
  return stopping_;
}

void RequestThread::Loop() {
  std::unique_lock lock(mu_);
  while (true) {
    wake_.wait(lock, [&] { return stopping_ || !tasks_.empty(); });
    if (tasks_.empty()) return;  // stopping, nothing left
    Task task = std::move(tasks_.front());
    tasks_.pop_front();
    const bool shutting_down = stopping_;
    lock.unlock();
    task(shutting_down);
    lock.lock();
  }
}

}  // namespace calibd
