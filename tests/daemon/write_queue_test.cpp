// The session's write queue (daemon/write_queue.h): order, Drain, the bound's wait, Stop.
#include "daemon/write_queue.h"

#include <pthread.h>

#include <atomic>
#include <future>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

namespace calibd {
namespace {

TEST(WriteQueue, WritesRunInTheOrderTheyWerePosted) {
  WriteQueue writes;
  std::mutex mu;
  std::vector<int> ran;
  for (int i = 0; i < 100; ++i) {
    ASSERT_TRUE(writes.Post([&, i] {
      std::lock_guard lock(mu);
      ran.push_back(i);
    }));
  }
  writes.Drain();
  EXPECT_EQ(writes.Pending(), 0u);
  ASSERT_EQ(ran.size(), 100u);
  for (int i = 0; i < 100; ++i) EXPECT_EQ(ran[i], i);
}

TEST(WriteQueue, ItsThreadIsNamed) {
  WriteQueue writes;
  std::promise<std::string> name;
  writes.Post([&] {
    char buf[16] = {};
    pthread_getname_np(pthread_self(), buf, sizeof buf);
    name.set_value(buf);
  });
  EXPECT_EQ(name.get_future().get(), "calibd-write");
}

TEST(WriteQueue, PendingCountsTheRunningWriteAndWaitForRoomWaitsForIt) {
  WriteQueue writes;
  std::promise<void> started, gate;
  writes.Post([&, released = gate.get_future().share()] {
    started.set_value();
    released.wait();
  });
  started.get_future().wait();
  writes.Post([] {});
  EXPECT_EQ(writes.Pending(), 2u);
  // Below the limit: no wait.
  writes.WaitForRoom(3);
  // At it: waits until a write has finished (on another thread, which this one releases).
  std::atomic<bool> returned{false};
  std::thread waiter([&] {
    writes.WaitForRoom(2);
    returned = true;
  });
  EXPECT_FALSE(returned.load());  // the blocked write cannot finish before the gate opens
  gate.set_value();
  waiter.join();
  EXPECT_TRUE(returned.load());
  writes.Drain();
  EXPECT_EQ(writes.Pending(), 0u);
}

TEST(WriteQueue, StopRunsWhatIsQueuedAndRefusesLaterWrites) {
  WriteQueue writes;
  std::promise<void> gate;
  std::atomic<int> ran{0};
  writes.Post([released = gate.get_future().share()] { released.wait(); });
  for (int i = 0; i < 5; ++i) writes.Post([&] { ++ran; });
  std::thread stopper([&] { writes.Stop(); });
  gate.set_value();
  stopper.join();
  EXPECT_EQ(ran.load(), 5) << "a shutdown loses no queued write";
  EXPECT_FALSE(writes.Post([&] { ++ran; }));
  EXPECT_EQ(ran.load(), 5);
  writes.Stop();  // idempotent
  writes.Drain();
  writes.WaitForRoom(1);
}

}  // namespace
}  // namespace calibd
