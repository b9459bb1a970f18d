// The session's writer: one thread that runs the capture session's writes (a kept view's PNG,
// encoded and written, then the session that names it) in the order they were posted, so
// the acquisition thread never waits for an encoder or the disk. CapturePipeline posts them;
// the service owns the queue (daemon/calibration_service.h).
//
// Threads: Post() from any thread, also with the service mutex held: it never blocks. A
// posted write takes the service mutex itself, so nothing may wait for the queue with that
// mutex held: WaitForRoom() and Drain() are called with no service lock. Stop() (idempotent,
// the destructor calls it) runs what is queued, then joins: a shutdown loses no kept view.
#pragma once

#include <condition_variable>
#include <cstddef>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>

namespace calibd {

class WriteQueue {
 public:
  using Write = std::function<void()>;

  // The thread is named `calibd-write`.
  WriteQueue();
  ~WriteQueue() { Stop(); }
  WriteQueue(const WriteQueue&) = delete;
  WriteQueue& operator=(const WriteQueue&) = delete;

  // Queues `write`. False after Stop(): nothing may be posted once the owner has stopped the
  // queue (the write is not run; the caller says what was not written).
  bool Post(Write write);
  // Waits until fewer than `limit` writes are queued or running (the acquisition thread
  // after a keep: a disk that cannot keep up holds up the camera, rather than memory growing
  // without bound).
  void WaitForRoom(size_t limit);
  // Waits until every write posted before it has run.
  void Drain();
  // Writes queued or running.
  size_t Pending() const;
  void Stop();

 private:
  void Loop();

  mutable std::mutex mu_;  // a leaf: guards the queue, the count and the stop flag
  std::condition_variable wake_;
  std::condition_variable done_;
  std::deque<Write> writes_;
  size_t pending_ = 0;  // queued or running
  bool stopping_ = false;
  std::thread thread_;
};

}  // namespace calibd
