#include "runtime/thread_pool.h"

#include <pthread.h>

#include <algorithm>

#include "runtime/thread_priority.h"

namespace calibd {

ThreadPool::ThreadPool(int num_threads, bool background) {
  if (num_threads <= 0) num_threads = static_cast<int>(std::thread::hardware_concurrency());
  num_threads_ = num_threads < 1 ? 1 : num_threads;
  for (int i = 1; i < num_threads_; ++i) {
    workers_.emplace_back([this, background] {
      pthread_setname_np(pthread_self(), "calibd-pool");
      if (background) LowerCurrentThreadPriority();
      WorkerLoop();
    });
  }
}

ThreadPool::~ThreadPool() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  for (auto& t : workers_) t.join();
}

void ThreadPool::RunTasks(std::unique_lock<std::mutex>& lock) {
  // Contiguous chunks, about one per thread: tasks such as QPSO's particle evaluations take
  // microseconds, so taking the lock once per index would cost more than the work.
  while (fn_ != nullptr && next_ < end_) {
    const int first = next_;
    const int last = std::min(end_, first + chunk_);
    next_ = last;
    const auto* fn = fn_;
    ++active_;
    lock.unlock();
    for (int i = first; i < last; ++i) (*fn)(i);
    lock.lock();
    --active_;
  }
  if (next_ >= end_ && active_ == 0) done_.notify_all();
}

void ThreadPool::WorkerLoop() {
  std::unique_lock lock(mutex_);
  // Generation 0 is "no job yet": a worker that starts after the first ParallelFor has begun
  // must still see that job (reading generation_ here would skip it).
  unsigned seen = 0;
  while (true) {
    wake_.wait(lock, [&] { return stop_ || generation_ != seen; });
    if (stop_) return;
    seen = generation_;
    RunTasks(lock);
  }
}

void ThreadPool::ParallelFor(int begin, int end, const std::function<void(int)>& fn) {
  if (end <= begin) return;
  if (num_threads_ == 1 || end - begin == 1) {
    for (int i = begin; i < end; ++i) fn(i);
    return;
  }
  std::lock_guard call_lock(call_mutex_);
  std::unique_lock lock(mutex_);
  fn_ = &fn;
  next_ = begin;
  end_ = end;
  chunk_ = std::max(1, (end - begin + num_threads_ - 1) / num_threads_);
  ++generation_;
  wake_.notify_all();
  RunTasks(lock);
  done_.wait(lock, [&] { return next_ >= end_ && active_ == 0; });
  fn_ = nullptr;
}

}  // namespace calibd
