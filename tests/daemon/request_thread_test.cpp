// The service's request thread: tasks run one at a time in the order they were posted, on a
// thread that is not the poster's; at Stop() the running task finishes, the queued ones are
// run with shutting_down = true, and a task posted afterwards runs at once, told the same.
#include "daemon/request_thread.h"

#include <condition_variable>
#include <mutex>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

namespace calibd {
namespace {

TEST(RequestThreadTest, TasksRunInPostOrderOnTheRequestThread) {
  RequestThread requests;
  std::mutex mu;
  std::condition_variable done;
  std::vector<int> order;
  std::vector<std::thread::id> threads;
  for (int i = 0; i < 50; ++i) {
    requests.Post([&, i](bool shutting_down) {
      EXPECT_FALSE(shutting_down);
      std::lock_guard lock(mu);
      order.push_back(i);
      threads.push_back(std::this_thread::get_id());
      done.notify_all();
    });
  }
  std::unique_lock lock(mu);
  ASSERT_TRUE(done.wait_for(lock, std::chrono::seconds(30), [&] { return order.size() == 50; }));
  for (int i = 0; i < 50; ++i) EXPECT_EQ(order[i], i);
  for (const auto& id : threads) {
    EXPECT_EQ(id, threads[0]);
    EXPECT_NE(id, std::this_thread::get_id());
  }
}

TEST(RequestThreadTest, AtStopQueuedTasksAreToldAndLaterOnesRunAtOnce) {
  RequestThread requests;
  std::mutex mu;
  std::condition_variable cv;
  bool running = false, release = false;
  std::vector<bool> told;
  requests.Post([&](bool shutting_down) {
    std::unique_lock lock(mu);
    told.push_back(shutting_down);
    running = true;
    cv.notify_all();
    cv.wait(lock, [&] { return release; });
  });
  for (int i = 0; i < 3; ++i) {
    requests.Post([&](bool shutting_down) {
      std::lock_guard lock(mu);
      told.push_back(shutting_down);
    });
  }
  {
    std::unique_lock lock(mu);
    ASSERT_TRUE(cv.wait_for(lock, std::chrono::seconds(30), [&] { return running; }));
  }
  std::thread stopper([&] { requests.Stop(); });
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (!requests.Stopping() && std::chrono::steady_clock::now() < deadline) {
    std::this_thread::yield();
  }
  EXPECT_TRUE(requests.Stopping());
  {
    std::lock_guard lock(mu);
    release = true;
    cv.notify_all();
  }
  stopper.join();
  bool inline_told = false;
  requests.Post([&](bool shutting_down) { inline_told = shutting_down; });
  EXPECT_TRUE(inline_told);
  std::lock_guard lock(mu);
  ASSERT_EQ(told.size(), 4u);
  EXPECT_FALSE(told[0]);  // it was running: it finished as itself
  EXPECT_TRUE(told[1]);   // queued when Stop() came: answered without acting
  EXPECT_TRUE(told[2]);
  EXPECT_TRUE(told[3]);
}

}  // namespace
}  // namespace calibd
