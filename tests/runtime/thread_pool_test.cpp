#include "runtime/thread_pool.h"

#include <pthread.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <map>
#include <mutex>
#include <set>
#include <string>
#include <thread>

#include "runtime/thread_priority.h"

namespace calibd {
namespace {

TEST(ThreadPool, CallsEveryIndexExactlyOnce) {
  ThreadPool pool(3);
  EXPECT_EQ(pool.NumThreads(), 3);
  for (int n : {0, 1, 2, 7, 50, 1001}) {
    std::vector<std::atomic<int>> hits(n);
    pool.ParallelFor(0, n, [&](int i) { hits[i]++; });
    for (int i = 0; i < n; ++i) ASSERT_EQ(hits[i].load(), 1) << "n " << n << " i " << i;
  }
  std::vector<int> out(10, 0);
  pool.ParallelFor(5, 10, [&](int i) { out[i] = i; });
  EXPECT_EQ(out, (std::vector<int>{0, 0, 0, 0, 0, 5, 6, 7, 8, 9}));
}

TEST(ThreadPool, RunsOnSeveralThreads) {
  ThreadPool pool(2);
  std::mutex m;
  std::set<std::thread::id> ids;
  std::atomic<int> inside{0}, overlap{0}, started{0};
  pool.ParallelFor(0, 2, [&](int) {
    ++started;
    if (++inside == 2) overlap = 1;
    // Wait until the other task has started, so both must run at once (each waits for the
    // other: one thread alone never gets past the first). `started` never goes down, so a
    // task that came and went while this one slept still counts. The deadline only bounds a
    // failure: on a loaded machine the second worker may start late.
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    while (started < 2 && std::chrono::steady_clock::now() < deadline) {
      std::this_thread::sleep_for(std::chrono::microseconds(500));
    }
    {
      std::lock_guard lock(m);
      ids.insert(std::this_thread::get_id());
    }
    --inside;
  });
  EXPECT_EQ(ids.size(), 2u);
  EXPECT_EQ(overlap.load(), 1);
}

// A background pool's workers run at nice + kBackgroundNiceIncrement (capped at 19); the
// calling thread, which works too, keeps its own priority.
TEST(ThreadPool, BackgroundWorkersRunAtALowerPriority) {
  const int base = CurrentThreadNice();
  const int lowered = std::min(19, base + kBackgroundNiceIncrement);
  for (bool background : {false, true}) {
    SCOPED_TRACE(background ? "background" : "normal");
    ThreadPool pool(2, background);
    std::mutex m;
    std::map<std::thread::id, int> nice_of;
    std::map<std::thread::id, std::string> name_of;
    std::atomic<int> started{0};
    pool.ParallelFor(0, 2, [&](int) {
      ++started;
      // Both tasks at once (as above), so one of them runs on the worker.
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
      while (started < 2 && std::chrono::steady_clock::now() < deadline) {
        std::this_thread::sleep_for(std::chrono::microseconds(500));
      }
      std::lock_guard lock(m);
      nice_of[std::this_thread::get_id()] = CurrentThreadNice();
      char name[16] = {};
      pthread_getname_np(pthread_self(), name, sizeof name);
      name_of[std::this_thread::get_id()] = name;
    });
    ASSERT_EQ(nice_of.size(), 2u);
    for (const auto& [id, nice] : nice_of) {
      const bool caller = id == std::this_thread::get_id();
      EXPECT_EQ(nice, caller || !background ? base : lowered) << (caller ? "caller" : "worker");
      if (!caller) {
        EXPECT_EQ(name_of[id], "calibd-pool") << "named for profiles";
      }
    }
  }
  EXPECT_EQ(CurrentThreadNice(), base);
  // On a thread of its own (the calling thread's nice is left alone).
  int seen = -100;
  bool ok = false;
  std::thread t([&] {
    ok = LowerCurrentThreadPriority();
    seen = CurrentThreadNice();
  });
  t.join();
  EXPECT_TRUE(ok);
  EXPECT_EQ(seen, lowered);
  EXPECT_EQ(CurrentThreadNice(), base);
}

TEST(ThreadPool, ManyCallsInARowAndFromSeveralCallers) {
  ThreadPool pool(2);
  std::atomic<long> sum{0};
  std::vector<std::thread> callers;
  for (int c = 0; c < 3; ++c) {
    callers.emplace_back([&] {
      for (int rep = 0; rep < 200; ++rep) pool.ParallelFor(0, 10, [&](int i) { sum += i; });
    });
  }
  for (auto& t : callers) t.join();
  EXPECT_EQ(sum.load(), 3L * 200 * 45);
}

}  // namespace
}  // namespace calibd
