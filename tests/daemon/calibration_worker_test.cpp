// The calibration worker and the assess worker: a run ends with exactly one call of its
// finished callback on the worker's own thread, which says whether the run was stopped; the
// running flag and progress are what status shows. A stop requested while the run is held (by
// the test hook after Calibrate) is seen by the callback: no timing involved.
#include "daemon/calibration_worker.h"

#include <atomic>
#include <condition_variable>
#include <mutex>
#include <thread>

#include <gtest/gtest.h>

#include "daemon/assess_worker.h"
#include "runtime/thread_pool.h"

namespace calibd {
namespace {

using namespace std::chrono_literals;

struct Finish {
  std::mutex mu;
  std::condition_variable cv;
  int calls = 0;
  bool stopped = false;
  std::thread::id thread;
  CalibrationResult result;
  bool WaitCalls(int n) {
    std::unique_lock lock(mu);
    return cv.wait_for(lock, 60s, [&] { return calls >= n; });
  }
};

TEST(CalibrationWorkerTest, ARunEndsWithOneFinishedCallOnTheWorkerThread) {
  ThreadPool pool(1);
  EventQueue events(nullptr);
  Finish f;
  CalibrationWorker worker(CalibrationOptions{}, false, &pool, &events,
                           [&](const CalibrationResult& r, bool stopped) {
                             std::lock_guard lock(f.mu);
                             ++f.calls;
                             f.stopped = stopped;
                             f.thread = std::this_thread::get_id();
                             f.result = r;
                             f.cv.notify_all();
                           });
  EXPECT_FALSE(worker.snapshot().running);
  worker.Prepare();
  EXPECT_TRUE(worker.snapshot().running);
  worker.Start(CalibrationData{});  // no views: a failed run, quickly
  ASSERT_TRUE(f.WaitCalls(1));
  worker.Join();
  EXPECT_EQ(f.calls, 1);
  EXPECT_FALSE(f.stopped);
  EXPECT_NE(f.thread, std::this_thread::get_id());
  EXPECT_FALSE(f.result.usable);
  EXPECT_TRUE(worker.snapshot().running);  // until the service marks it
  worker.MarkFinished();
  EXPECT_FALSE(worker.snapshot().running);
  // A second run after the first.
  worker.Start(CalibrationData{});
  ASSERT_TRUE(f.WaitCalls(2));
}

TEST(CalibrationWorkerTest, AStopRequestedBeforeTheRunEndsIsSeenByTheFinishedCall) {
  ThreadPool pool(1);
  EventQueue events(nullptr);
  Finish f;
  std::mutex gate_mu;
  std::condition_variable gate_cv;
  bool held = false, release = false;
  CalibrationWorker worker(
      CalibrationOptions{}, false, &pool, &events,
      [&](const CalibrationResult&, bool stopped) {
        std::lock_guard lock(f.mu);
        ++f.calls;
        f.stopped = stopped;
        f.cv.notify_all();
      },
      [&] {
        std::unique_lock lock(gate_mu);
        held = true;
        gate_cv.notify_all();
        gate_cv.wait(lock, [&] { return release; });
      });
  worker.Prepare();
  worker.Start(CalibrationData{});
  {
    std::unique_lock lock(gate_mu);
    ASSERT_TRUE(gate_cv.wait_for(lock, 60s, [&] { return held; }));
  }
  worker.RequestStop();
  {
    std::lock_guard lock(gate_mu);
    release = true;
    gate_cv.notify_all();
  }
  ASSERT_TRUE(f.WaitCalls(1));
  EXPECT_TRUE(f.stopped);
}

TEST(AssessWorkerTest, TheResultComesBackWithItsSerialAndViews) {
  std::mutex mu;
  std::condition_variable cv;
  int calls = 0;
  uint64_t serial = 0;
  int views = 0;
  AssessWorker assess([&](const CalibrationResult& r, uint64_t s, int v, bool) {
    std::lock_guard lock(mu);
    EXPECT_FALSE(r.usable);
    ++calls;
    serial = s;
    views = v;
    cv.notify_all();
  });
  assess.Start(CalibrationData{}, 7, 3);
  std::unique_lock lock(mu);
  ASSERT_TRUE(cv.wait_for(lock, 60s, [&] { return calls == 1; }));
  EXPECT_EQ(serial, 7u);
  EXPECT_EQ(views, 3);
  lock.unlock();
  assess.Stop();
  assess.Stop();
}

}  // namespace
}  // namespace calibd
