#include "runtime/thread_pool.h"

#include <gtest/gtest.h>

#include <atomic>
#include <set>
#include <thread>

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
