#include "daemon/write_queue.h"

#include <pthread.h>

#include <utility>

namespace calibd {

WriteQueue::WriteQueue() {
  thread_ = std::thread([this] { Loop(); });
}

bool WriteQueue::Post(Write write) {
  std::lock_guard lock(mu_);
  if (stopping_) return false;
  writes_.push_back(std::move(write));
  ++pending_;
  wake_.notify_one();
  return true;
}

void WriteQueue::WaitForRoom(size_t limit) {
  std::unique_lock lock(mu_);
  done_.wait(lock, [&] { return pending_ < limit || stopping_; });
}

void WriteQueue::Drain() {
  std::unique_lock lock(mu_);
  done_.wait(lock, [&] { return pending_ == 0; });
}

size_t WriteQueue::Pending() const {
  std::lock_guard lock(mu_);
  return pending_;
}

void WriteQueue::Stop() {
  {
    std::lock_guard lock(mu_);
    if (stopping_ && !thread_.joinable()) return;
    stopping_ = true;
    wake_.notify_all();
    done_.notify_all();
  }
  if (thread_.joinable()) thread_.join();
}

void WriteQueue::Loop() {
  pthread_setname_np(pthread_self(), "calibd-write");
  std::unique_lock lock(mu_);
  for (;;) {
    wake_.wait(lock, [&] { return stopping_ || !writes_.empty(); });
    if (writes_.empty()) return;  // stopping, and everything queued has run
    Write write = std::move(writes_.front());
    writes_.pop_front();
    lock.unlock();
    write();
    write = nullptr;  // what it captured (an image) is released before the count drops
    lock.lock();
    --pending_;
    done_.notify_all();
  }
}

}  // namespace calibd
