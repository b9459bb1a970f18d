// CalibrationService in-process against hostile input: requests in every state (the failed
// state's status above all: it used to abort the daemon) and frames no camera should deliver
// (empty, 1x1, odd sizes, 16-bit, a type that contradicts the pixel format, huge). Nothing
// may abort or throw; each bad frame is counted in the status with its reason.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <spdlog/spdlog.h>
#include <nlohmann/json.hpp>

#include "tools/fuzz/daemon_request_fuzz.h"

namespace calibd {
namespace {

using fuzz::ServiceInState;
using nlohmann::json;
using ::testing::HasSubstr;
using namespace std::chrono_literals;

json Request(CalibrationService& service, ControlCommand command, bool force = false) {
  ControlRequest request;
  request.id = 7;
  request.command = command;
  request.force = force;
  return service.HandleRequest(request);
}

Frame MakeFrame(int width, int height, int type, PixelFormat format, uint64_t id) {
  Frame frame;
  frame.frame_id = id;
  frame.pixel_format = format;
  frame.camera_pixel_format = format;
  frame.host_timestamp_ns = SteadyNowNs();
  frame.image = cv::Mat(height, width, type, cv::Scalar::all(90));
  return frame;
}

// Pushes the frame and waits until the service has processed it (the deadline only bounds a
// failure).
void Deliver(ServiceInState& harness, Frame frame) {
  harness.feed()->Push(std::move(frame));
  ASSERT_TRUE(harness.feed()->WaitSettled(60s)) << "the frame was never processed";
}

class CalibrationServiceInputTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { spdlog::set_level(spdlog::level::warn); }
};

TEST_F(CalibrationServiceInputTest, StatusInTheFailedStateIsAnsweredAndNamesTheFailure) {
  ServiceInState harness(ServiceState::kFailed);
  ASSERT_EQ(harness.error(), "");
  const json reply = Request(*harness.service(), ControlCommand::kStatus);
  ASSERT_EQ(reply.value("ok", false), true) << reply.dump();
  EXPECT_EQ(reply["state"], "failed");
  EXPECT_FALSE(reply.contains("error")) << "a reserved key in an ok reply: " << reply.dump();
  ASSERT_TRUE(reply["failure"].is_object()) << reply.dump();
  EXPECT_THAT(reply["failure"]["message"].get<std::string>(), HasSubstr("50"));
  // The failure stays until something else happens.
  EXPECT_EQ(Request(*harness.service(), ControlCommand::kGetResult)["error"]["code"],
            "invalid_state");
  EXPECT_EQ(harness.service()->Status()["failure"], reply["failure"]);
}

TEST_F(CalibrationServiceInputTest, EveryCommandInEveryStateGetsAWellFormedReply) {
  for (const ServiceState state : fuzz::FuzzStates()) {
    for (const ControlCommand command : AllControlCommands()) {
      for (const bool force : {false, true}) {
        if (force && command != ControlCommand::kSave) continue;
        ServiceInState harness(state);
        ASSERT_EQ(harness.error(), "") << ServiceStateName(state);
        ControlRequest request;
        request.id = json::array({1, "x"});
        request.command = command;
        request.force = force;
        const json reply = harness.service()->HandleRequest(request);
        EXPECT_EQ(fuzz::CheckReply(reply, request.id, command == ControlCommand::kStatus), "")
            << ServiceStateName(state) << " " << ControlCommandName(command) << ": "
            << reply.dump();
        const json status = Request(*harness.service(), ControlCommand::kStatus);
        EXPECT_EQ(fuzz::CheckReply(status, 7, true), "")
            << "status after " << ControlCommandName(command) << " in " << ServiceStateName(state)
            << ": " << status.dump();
        EXPECT_EQ(harness.broken_event(), "");
      }
    }
  }
}

// Frames no camera should deliver, while capturing into a session not yet begun (the first
// frame would size it) and into one with kept views.
TEST_F(CalibrationServiceInputTest, HostileFramesAreCountedAsInvalidNeverFatal) {
  struct Case {
    const char* what;
    int width, height, type;
    PixelFormat format;
    const char* reason;  // in camera.last_invalid, "" when the frame is valid
  };
  const std::vector<Case> cases = {
      {"empty", 0, 0, CV_8UC1, PixelFormat::kMono8, "empty"},
      {"BGR8 claimed, grey image", 40, 30, CV_8UC1, PixelFormat::kBgr8, "BGR8"},
      {"Bayer claimed, colour image", 40, 30, CV_8UC3, PixelFormat::kBayerRG8, "BayerRG8"},
      {"Mono16 claimed, float image", 40, 30, CV_32FC1, PixelFormat::kMono16, "Mono16"},
      {"unknown format, 4 channels", 40, 30, CV_8UC4, PixelFormat::kUnknown, "Unknown"},
      {"huge", 16384, 8193, CV_8UC1, PixelFormat::kMono8, "more than"},
      {"1x1", 1, 1, CV_8UC1, PixelFormat::kMono8, ""},
      {"1x1 Bayer", 1, 1, CV_8UC1, PixelFormat::kBayerGB8, ""},
      {"odd Bayer", 33, 7, CV_8UC1, PixelFormat::kBayerBG8, ""},
      {"1 x 2000", 1, 2000, CV_8UC1, PixelFormat::kMono8, ""},
      {"16-bit", 320, 240, CV_16UC1, PixelFormat::kMono16, ""},
      {"12-bit", 320, 240, CV_16UC1, PixelFormat::kMono12, ""},
      {"BGR8", 320, 240, CV_8UC3, PixelFormat::kBgr8, ""},
  };
  for (const int session_views : {0, 6}) {
    ServiceInState harness(ServiceState::kCapturing, session_views);
    ASSERT_EQ(harness.error(), "");
    uint64_t id = 1;
    uint64_t invalid = 0;
    for (const Case& c : cases) {
      SCOPED_TRACE(std::string(c.what) + ", session views " + std::to_string(session_views));
      Frame frame = MakeFrame(c.width > 10000 ? 0 : c.width, c.height, c.type, c.format, id++);
      if (c.width > 10000) {
        // A header over one byte claiming more pixels than allowed: refused on its size alone
        // (reading it would fail the test).
        static uint8_t pixel = 0;
        frame.image = cv::Mat(c.height, c.width, c.type, &pixel, 0);
      }
      Deliver(harness, std::move(frame));
      const json status = Request(*harness.service(), ControlCommand::kStatus);
      ASSERT_EQ(fuzz::CheckReply(status, 7, true), "") << status.dump();
      EXPECT_EQ(status["state"], "capturing");
      if (c.reason[0] != '\0') ++invalid;
      EXPECT_EQ(status["camera"].value("invalid", uint64_t{0}), invalid) << status.dump();
      if (c.reason[0] != '\0') {
        EXPECT_THAT(status["camera"].value("last_invalid", std::string()), HasSubstr(c.reason));
      }
    }
    EXPECT_EQ(harness.broken_event(), "");
  }
}

TEST_F(CalibrationServiceInputTest, ASizeMismatchIsClearedByTheNextGoodFrameAndCounted) {
  ServiceInState harness(ServiceState::kCapturing);  // a session at 320 x 240
  ASSERT_EQ(harness.error(), "");
  Deliver(harness, MakeFrame(64, 48, CV_8UC1, PixelFormat::kMono8, 1));
  json status = harness.service()->Status();
  EXPECT_THAT(status["capture"].value("error", std::string()), HasSubstr("64x48"));
  EXPECT_EQ(status["capture"].value("frames_wrong_size", 0), 1);
  Deliver(harness, MakeFrame(320, 240, CV_8UC1, PixelFormat::kMono8, 2));
  status = harness.service()->Status();
  EXPECT_FALSE(status["capture"].contains("error")) << status["capture"].dump();
  EXPECT_EQ(status["capture"].value("frames_wrong_size", 0), 1);
  Deliver(harness, MakeFrame(64, 48, CV_8UC1, PixelFormat::kMono8, 3));
  EXPECT_EQ(harness.service()->Status()["capture"].value("frames_wrong_size", 0), 2);
}

}  // namespace
}  // namespace calibd
