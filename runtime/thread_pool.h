// A fixed-size thread pool that implements core's Executor. Owned by the daemon (and used by
// tests and benchmarks that want real parallelism).
#pragma once

#include <condition_variable>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

#include "core/executor.h"

namespace calibd {

class ThreadPool final : public Executor {
 public:
  // num_threads <= 0 means std::thread::hardware_concurrency(). The calling thread of
  // ParallelFor works too, so num_threads - 1 background threads are started. `background`:
  // they run at a lower priority (runtime/thread_priority.h), as the daemon's optimizer does.
  explicit ThreadPool(int num_threads = 0, bool background = false);
  ~ThreadPool() override;
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int NumThreads() const override { return num_threads_; }
  void ParallelFor(int begin, int end, const std::function<void(int)>& fn) override;

 private:
  void WorkerLoop();
  // Runs tasks of the current job until none is left; `lock` holds mutex_ on entry and exit.
  void RunTasks(std::unique_lock<std::mutex>& lock);

  int num_threads_ = 1;
  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable done_;
  std::mutex call_mutex_;  // one ParallelFor at a time
  // The current job, guarded by mutex_.
  const std::function<void(int)>* fn_ = nullptr;
  int next_ = 0, end_ = 0, chunk_ = 1, active_ = 0;
  unsigned generation_ = 0;
  bool stop_ = false;
};

}  // namespace calibd
