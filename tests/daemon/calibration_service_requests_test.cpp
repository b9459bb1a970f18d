// The service behind the real control socket: a request that waits (`save` writing the
// activation, `cancel` waiting for the worker) is answered from the service's request thread,
// and while it waits another client's `status` is answered. The waits are made to last by the
// service's test hooks (ServiceHooks), which block until the test releases them: no timing.
#include <unistd.h>

#include <atomic>
#include <condition_variable>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include <gtest/gtest.h>

#include "daemon/calibration_service.h"
#include "daemon/control_server.h"
#include "tests/daemon/daemon_harness.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using calibd::testing::Call;
using namespace std::chrono_literals;

// A gate a service thread waits at until the test opens it.
class Gate {
 public:
  void Wait() {
    std::unique_lock lock(mu_);
    reached_ = true;
    changed_.notify_all();
    changed_.wait(lock, [&] { return open_; });
  }
  bool WaitReached(std::chrono::milliseconds timeout) {
    std::unique_lock lock(mu_);
    return changed_.wait_for(lock, timeout, [&] { return reached_; });
  }
  void Open() {
    std::lock_guard lock(mu_);
    open_ = true;
    changed_.notify_all();
  }

 private:
  std::mutex mu_;
  std::condition_variable changed_;
  bool reached_ = false;
  bool open_ = false;
};

json CandidateDocument() {
  return {{"schema", "calibd.calibration/1"},
          {"usable", true},
          {"method", "lm"},
          {"termination", "converged"},
          {"image_size", {1624, 1234}},
          {"board", {{"cols", 11}, {"rows", 8}, {"square_mm", 30.0}}},
          {"intrinsics", {{"fx", 1200.0}, {"fy", 1201.0}, {"cx", 812.0}, {"cy", 617.0}}},
          {"free_parameters", {"fx", "fy", "cx", "cy"}},
          {"rms_px", 0.25},
          {"verdict", "pass"},
          {"verdict_reasons", json::array()}};
}

// A capture session with `n` kept views (corner grids of different places and sizes).
json SessionWithViews(int n) {
  json session = CaptureScheduler(BoardSpec{}, ImageSize{1624, 1234}, CaptureSchedulerOptions{})
                     .SessionToJson();
  for (int k = 0; k < n; ++k) {
    json corners = json::array();
    const double step = 30.0 + 6.0 * k;
    for (int r = 0; r < 8; ++r) {
      for (int c = 0; c < 11; ++c) {
        corners.push_back({200.0 + 90.0 * k + step * c + 2.0 * k * r, 150.0 + 60.0 * k + step * r});
      }
    }
    const int id = 10 + k;
    session["views"].push_back({{"frame_id", id},
                                {"timestamp_s", 1.0 + k},
                                {"image", "session_images/frame" + std::to_string(id) + ".png"},
                                {"corners_px", corners},
                                {"num_frames_averaged", 1},
                                {"averaged_frame_ids", {id}},
                                {"sharpness_per_px", 0.9},
                                {"motion_px_per_frame", 0.1},
                                {"reason", "view " + std::to_string(k)}});
  }
  return session;
}

class ServiceRequestsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    fs::create_directories(dir_.path() + "/state");
    config_.state_dir = dir_.path() + "/state";
  }
  void TearDown() override {
    server_.reset();
    service_.reset();
  }

  void Write(const std::string& name, const json& j) {
    std::ofstream(config_.state_dir + "/" + name) << j.dump(2) << "\n";
  }

  void Start(ServiceHooks hooks) {
    std::string error;
    service_ = CalibrationService::Create(config_, nullptr, nullptr, &error, std::move(hooks));
    ASSERT_TRUE(service_) << error;
    ControlServerOptions options;
    options.socket_path = dir_ / "calibd.sock";
    options.policy.daemon_uid = ::getuid();
    CalibrationService* svc = service_.get();
    server_ = ControlServer::StartAsync(
        options,
        [svc](const ControlRequest& request, const PeerCredentials&,
              ControlServer::Responder respond) {
          svc->HandleRequest(request, [respond](json reply) { respond(std::move(reply)); });
        },
        &error);
    ASSERT_TRUE(server_) << error;
  }

  std::unique_ptr<ControlClient> Connect() {
    std::string error;
    auto client = ControlClient::Connect(dir_ / "calibd.sock", 5s, &error);
    EXPECT_TRUE(client) << error;
    return client;
  }

  calibd::testing::TempDir dir_{"service-requests"};
  Config config_;
  std::unique_ptr<CalibrationService> service_;
  std::unique_ptr<ControlServer> server_;
};

TEST_F(ServiceRequestsTest, StatusIsAnsweredWhileASaveIsWritingAndTheSaveThenReplies) {
  Write("candidate.json", CandidateDocument());
  Gate gate;
  ServiceHooks hooks;
  hooks.before_activate = [&] { gate.Wait(); };
  ASSERT_NO_FATAL_FAILURE(Start(std::move(hooks)));
  auto saver = Connect();
  auto watcher = Connect();
  ASSERT_TRUE(saver && watcher);

  std::atomic<bool> saved{false};
  json save_reply;
  std::thread save([&] {
    save_reply = Call(*saver, "save", json::object(), 60s);
    saved = true;
  });
  ASSERT_TRUE(gate.WaitReached(60s)) << "the save never reached the activation";
  // The save is held inside the activation: another client's status is answered now.
  const json status = Call(*watcher, "status", json::object(), 60s);
  EXPECT_TRUE(status.value("ok", false)) << status.dump();
  EXPECT_EQ(status.value("state", ""), "idle");
  EXPECT_FALSE(saved.load()) << "the save replied before its activation was released";
  gate.Open();
  save.join();
  ASSERT_TRUE(save_reply.value("ok", false)) << save_reply.dump();
  EXPECT_EQ(save_reply["history"], 1);
  EXPECT_FALSE(save_reply["active"].value("id", "").empty());
  EXPECT_EQ(save_reply["active"]["rms_px"], 0.25);
  EXPECT_EQ(Call(*watcher, "status")["active"]["id"], save_reply["active"]["id"]);
}

TEST_F(ServiceRequestsTest, StatusIsAnsweredWhileACancelWaitsForTheWorkerAndTheCancelThenReplies) {
  Write("session.json", SessionWithViews(4));
  Gate gate, stop_requested;
  ServiceHooks hooks;
  hooks.after_calibrate = [&] { gate.Wait(); };
  // The worker is held until the cancel has asked it to stop, so the calibration ends as
  // cancelled whether or not Calibrate had returned by then (these views make it fail fast).
  hooks.after_stop_requested = [&] { stop_requested.Wait(); };
  ASSERT_NO_FATAL_FAILURE(Start(std::move(hooks)));
  auto controller = Connect();
  auto watcher = Connect();
  ASSERT_TRUE(controller && watcher);
  const json calibrating = Call(*controller, "calibrate", json::object(), 60s);
  ASSERT_TRUE(calibrating.value("ok", false)) << calibrating.dump();

  std::atomic<bool> cancelled{false};
  json cancel_reply;
  std::thread cancel([&] {
    cancel_reply = Call(*controller, "cancel", json::object(), 60s);
    cancelled = true;
  });
  ASSERT_TRUE(stop_requested.WaitReached(60s)) << "the cancel never asked the worker to stop";
  stop_requested.Open();
  ASSERT_TRUE(gate.WaitReached(60s)) << "the worker never finished its Calibrate";
  const json status = Call(*watcher, "status", json::object(), 60s);
  EXPECT_TRUE(status.value("ok", false)) << status.dump();
  EXPECT_EQ(status.value("state", ""), "calibrating");
  EXPECT_FALSE(cancelled.load()) << "cancel replied before the worker had stopped";
  gate.Open();
  cancel.join();
  ASSERT_TRUE(cancel_reply.value("ok", false)) << cancel_reply.dump();
  EXPECT_EQ(cancel_reply["state"], "idle");
}

TEST_F(ServiceRequestsTest, RequestsQueuedAtShutdownAreAnsweredNotDropped) {
  ASSERT_NO_FATAL_FAILURE(Start({}));
  service_->Shutdown();
  ControlRequest request;
  request.id = 5;
  request.command = ControlCommand::kStartCapture;
  const json reply = service_->HandleRequest(request);
  EXPECT_FALSE(reply.value("ok", true));
  EXPECT_EQ(reply["error"]["code"], "invalid_state");
  EXPECT_NE(reply["error"]["message"].get<std::string>().find("shutting down"), std::string::npos);
}

}  // namespace
}  // namespace calibd
