// The service's request thread: runs the requests that change the daemon's state (or wait for
// a worker or the disk: `cancel` waits for the calibration worker to stop, `save` writes and
// fsyncs the activation) one at a time, in the order they were posted, so that the control
// server's thread never waits for them. Their replies go back through the caller's callback
// (ControlServer::Responder in the daemon), from this thread.
//
// Threads: Post() from any thread; Stop() (idempotent, the destructor calls it) from the
// thread that owns the service, never from a task. A task still queued when Stop() is called
// is run with shutting_down = true (it answers without acting); the running one finishes.
#pragma once

#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>

namespace calibd {

class RequestThread {
 public:
  using Task = std::function<void(bool shutting_down)>;

  RequestThread();
  ~RequestThread() { Stop(); }
  RequestThread(const RequestThread&) = delete;
  RequestThread& operator=(const RequestThread&) = delete;

  // Queues `task`; after Stop() it runs at once, on the caller's thread, with
  // shutting_down = true.
  void Post(Task task);
  void Stop();
  // Stop() was called (tests).
  bool Stopping() const;

 private:
  void Loop();

  mutable std::mutex mu_;  // a leaf: guards the queue and the stop flag
  std::condition_variable wake_;
  std::deque<Task> tasks_;
  bool stopping_ = false;
  std::thread thread_;
};

}  // namespace calibd
