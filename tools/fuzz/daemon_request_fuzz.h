// The checks of the daemon request fuzz target (tools/fuzz/daemon_request_fuzz.cpp), in a
// header so that a gtest in the normal build (tests/daemon/daemon_request_corpus_test.cpp) runs
// the seed corpus through the same checks without clang, and so that in-process tests of
// CalibrationService can use its frame source and its way of reaching each state.
//
// CheckDaemonRequestInput(data, size) splits the input into lines and, for each daemon state
// (idle, capturing, calibrating, done, failed, verifying), brings a fresh in-process
// CalibrationService into that state and feeds it every line:
//   - a line that starts with '!' is a frame: its next bytes choose the width, the height,
//     the pixel format the frame claims, the OpenCV type its image really has and its
//     content (MakeFuzzFrame), so frames of odd sizes, 1x1, empty, 16-bit and of a type that
//     contradicts their pixel format all reach the per-frame path;
//   - any other line is parsed as a request (ParseControlRequest) and, when it parses, handed
//     to CalibrationService::HandleRequest.
// It returns "" when every promise held, else which one broke: a reply that is not one line
// of JSON with the request's id and a boolean "ok", an "ok": true reply with an "error" key
// (or without a state, for status), an "ok": false one without error.code (a known code) and
// a message, an exception that reached the caller (the daemon's catch-all answers "internal"
// with "unexpected"), or an event the control server could not send. Aborts and sanitizer
// findings end the process, which is the fuzzer's finding.
#pragma once

#include <stdlib.h>
#include <unistd.h>

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/camera_model.h"
#include "daemon/calibration_service.h"
#include "daemon/config.h"
#include "drivers/frame_source.h"
#include "protocol/control_protocol.h"

namespace calibd::fuzz {

// A frame source whose frames the caller hands in through its Feed (the service owns the
// source itself), and which tells when the consumer is done with them (WaitSettled).
// WaitForFrame waits at most 5 ms at a time, so that a service shuts down within a few
// milliseconds.
class ScriptedFrameSource final : public FrameSource {
 public:
  struct Feed {
    std::mutex mu;
    std::condition_variable cv;
    std::deque<Frame> queue;
    uint64_t num_pushed = 0;
    uint64_t num_taken = 0;
    // Frames taken before the source was last asked for one: the consumer (the service's
    // acquisition thread) has finished with them.
    uint64_t num_settled = 0;
    void Push(Frame frame) {
      std::lock_guard lock(mu);
      queue.push_back(std::move(frame));
      ++num_pushed;
      cv.notify_all();
    }
    // Waits until the consumer has finished with every pushed frame (it asked for the next
    // one), or the timeout passes.
    bool WaitSettled(std::chrono::milliseconds timeout) {
      std::unique_lock lock(mu);
      return cv.wait_for(lock, timeout, [&] { return num_settled == num_pushed; });
    }
  };

  explicit ScriptedFrameSource(std::shared_ptr<Feed> feed) : feed_(std::move(feed)) {}
  Status Open() override {
    std::lock_guard lock(feed_->mu);
    state_ = SourceState::kOpen;
    return Status::Ok();
  }
  Status Start() override {
    std::lock_guard lock(feed_->mu);
    state_ = SourceState::kStreaming;
    return Status::Ok();
  }
  void Stop() override {
    std::lock_guard lock(feed_->mu);
    state_ = SourceState::kOpen;
  }
  WaitStatus WaitForFrame(std::chrono::milliseconds timeout, Frame* frame) override {
    std::unique_lock lock(feed_->mu);
    if (feed_->num_settled != feed_->num_taken) {
      feed_->num_settled = feed_->num_taken;
      feed_->cv.notify_all();
    }
    if (state_ != SourceState::kStreaming) return WaitStatus::kNotStreaming;
    const auto wait = std::min(timeout, std::chrono::milliseconds(5));
    if (!feed_->cv.wait_for(lock, wait, [&] { return !feed_->queue.empty(); })) {
      return WaitStatus::kTimeout;
    }
    *frame = std::move(feed_->queue.front());
    feed_->queue.pop_front();
    ++feed_->num_taken;
    ++stats_.num_completed;
    ++stats_.num_delivered;
    feed_->cv.notify_all();
    return WaitStatus::kFrame;
  }
  SourceStatistics Statistics() const override {
    std::lock_guard lock(feed_->mu);
    return stats_;
  }
  SourceState State() const override {
    std::lock_guard lock(feed_->mu);
    return state_;
  }

 private:
  std::shared_ptr<Feed> feed_;
  SourceState state_ = SourceState::kClosed;
  SourceStatistics stats_;
};

// The board and the image size the harness's sessions are captured with: small, so that
// calibrations and detections take milliseconds.
inline BoardSpec FuzzBoard() { return BoardSpec{6, 5, 30.0}; }
inline ImageSize FuzzImageSize() { return ImageSize{320, 240}; }

// A capture session (CaptureScheduler::SessionToJson's format) of `num_views` views of
// FuzzBoard(), projected through a known camera from varied, tilted poses (no images).
inline nlohmann::json SyntheticSession(int num_views) {
  const BoardSpec board = FuzzBoard();
  const ImageSize size = FuzzImageSize();
  CameraIntrinsics camera;
  camera.fx_px = 400.0;
  camera.fy_px = 400.0;
  camera.cx_px = 160.0;
  camera.cy_px = 120.0;
  camera.k1 = -0.05;
  const Eigen::Vector3d centre((board.cols - 1) * board.square_mm / 2,
                               (board.rows - 1) * board.square_mm / 2, 0);
  nlohmann::json views = nlohmann::json::array();
  for (int i = 0; i < num_views; ++i) {
    const double angle = 2.0 * 3.14159265358979 * i / num_views;
    const Eigen::Vector3d axis(std::cos(angle), std::sin(angle), 0.0);
    const Eigen::Matrix3d r = RotationFromAngleAxis(axis * (0.35 + 0.05 * (i % 3)));
    Pose pose;
    pose.rvec = AngleAxisFromRotation(r);
    pose.tvec_mm =
        Eigen::Vector3d(20.0 * std::cos(angle), 15.0 * std::sin(angle), 600.0 + 40.0 * (i % 4)) -
        r * centre;
    nlohmann::json corners = nlohmann::json::array();
    for (const Eigen::Vector3d& p : board.CornersInBoard()) {
      const Eigen::Vector2d uv = ProjectBoardPoint(camera, pose, p);
      corners.push_back({uv.x(), uv.y()});
    }
    views.push_back({{"frame_id", 100 + i},
                     {"timestamp_s", 1.0 + i},
                     {"image", "session_images/frame" + std::to_string(100 + i) + ".png"},
                     {"corners_px", corners},
                     {"sharpness_per_px", 10.0},
                     {"motion_px_per_frame", 0.0},
                     {"reason", "synthetic view"}});
  }
  nlohmann::json rejected = nlohmann::json::object();
  for (const char* r :
       {"moving", "blurred", "duplicate", "no_board", "border", "detection_failed"}) {
    rejected[r] = 0;
  }
  return {{"schema", "calibd.capture_session/1"},
          {"board", board},
          {"image_size", size},
          {"options", CaptureSchedulerOptions()},
          {"views", views},
          {"frames_seen", num_views},
          {"rejected", rejected}};
}

// A frame from a '!' line's bytes (after the '!'), cycling when there are few: width and
// height from a table of awkward sizes (0, 1, 2, 3, 7, 16, 33, FuzzImageSize()), the pixel
// format the frame claims (any, kUnknown included), the OpenCV type of its image (the one
// the format implies, or 8UC1, 16UC1, 8UC3, 8UC4, 32FC1, 16UC3) and its content (flat,
// noise, or a checkerboard).
inline Frame MakeFuzzFrame(std::string_view bytes, uint64_t frame_id) {
  auto byte = [&](size_t i) -> uint8_t {
    return bytes.empty() ? 0 : static_cast<uint8_t>(bytes[i % bytes.size()]);
  };
  const ImageSize session = FuzzImageSize();
  const int widths[] = {0, 1, 2, 3, 7, 16, 33, session.width};
  const int heights[] = {0, 1, 2, 3, 7, 16, 33, session.height};
  const int width = widths[byte(0) % 8];
  const int height = heights[byte(1) % 8];
  const PixelFormat format = static_cast<PixelFormat>(byte(2) % 9);  // kUnknown .. kBgr8
  const int types[] = {
      PixelFormatCvType(format), CV_8UC1, CV_16UC1, CV_8UC3, CV_8UC4, CV_32FC1, CV_16UC3};
  int type = types[byte(3) % 7];
  if (type < 0) type = CV_8UC1;
  Frame frame;
  frame.frame_id = frame_id;
  frame.pixel_format = format;
  frame.camera_pixel_format = format;
  frame.host_timestamp_ns = SteadyNowNs();
  frame.image = cv::Mat(height, width, type, cv::Scalar::all(byte(4)));
  if (!frame.image.empty()) {
    if (byte(5) % 3 == 1) {
      cv::randu(frame.image, cv::Scalar::all(0), cv::Scalar::all(255));
    } else if (byte(5) % 3 == 2) {
      const int square = 1 + byte(6) % 40;
      cv::Mat board(height, width, CV_8UC1);
      for (int y = 0; y < height; ++y) {
        for (int x = 0; x < width; ++x) {
          board.at<uint8_t>(y, x) = ((x / square + y / square) % 2) ? 230 : 20;
        }
      }
      cv::Mat converted;
      board.convertTo(converted, CV_MAKETYPE(frame.image.depth(), 1));
      std::vector<cv::Mat> planes(frame.image.channels(), converted);
      cv::merge(planes, frame.image);
    }
  }
  return frame;
}

// A temporary folder, removed with everything in it by the destructor.
class FuzzTempDir {
 public:
  FuzzTempDir() {
    std::error_code ec;
    const std::filesystem::path shm = "/dev/shm";
    const std::filesystem::path base =
        std::filesystem::is_directory(shm, ec) && ::access("/dev/shm", W_OK) == 0
            ? shm
            : std::filesystem::temp_directory_path(ec);
    std::string pattern = (base / "calibd-fuzz-XXXXXX").string();
    if (::mkdtemp(pattern.data()) != nullptr) path_ = pattern;
  }
  ~FuzzTempDir() {
    std::error_code ec;
    if (!path_.empty()) std::filesystem::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

// Which daemon state a harness brings its service into.
inline const std::vector<ServiceState>& FuzzStates() {
  static const std::vector<ServiceState> states = {
      ServiceState::kIdle, ServiceState::kCapturing, ServiceState::kCalibrating,
      ServiceState::kDone, ServiceState::kFailed,    ServiceState::kVerifying};
  return states;
}

// Empty when `reply` to `request_id` keeps the protocol's promises, else what broke.
inline std::string CheckReply(const nlohmann::json& reply, const nlohmann::json& request_id,
                              bool is_status) {
  using nlohmann::json;
  if (!reply.is_object()) return "reply is not an object";
  const std::string line = ToControlLine(reply);
  if (line.empty() || line.find('\n') != line.size() - 1) return "reply is not exactly one line";
  const json back = json::parse(line, nullptr, /*allow_exceptions=*/false);
  if (back.is_discarded() || !back.is_object()) return "reply is not a JSON object on the wire";
  if (!back.contains("id") || back["id"] != request_id) return "reply does not echo the id";
  if (!back.contains("ok") || !back["ok"].is_boolean()) return "reply lacks a boolean ok";
  if (back.contains("event")) return "reply carries an event key";
  if (back["ok"].get<bool>()) {
    if (back.contains("error")) return "ok reply carries an error key: " + line.substr(0, 300);
    if (is_status && (!back.contains("state") || !back["state"].is_string())) {
      return "status reply without a state";
    }
    return "";
  }
  if (!back.contains("error") || !back["error"].is_object()) return "error reply without error";
  const json& error = back["error"];
  if (!error.contains("code") || !error["code"].is_string()) return "error without a code";
  if (!error.contains("message") || !error["message"].is_string() ||
      error["message"].get<std::string>().empty()) {
    return "error without a message";
  }
  bool known = false;
  for (const auto code : {ControlErrorCode::kInvalidJson, ControlErrorCode::kNotAnObject,
                          ControlErrorCode::kMissingCmd, ControlErrorCode::kUnknownCmd,
                          ControlErrorCode::kBadArgument, ControlErrorCode::kLineTooLong,
                          ControlErrorCode::kPermissionDenied, ControlErrorCode::kInvalidState,
                          ControlErrorCode::kInternal}) {
    known = known || error["code"] == ControlErrorCodeName(code);
  }
  if (!known) return "unknown error code " + error["code"].dump();
  if (error["code"] == "internal" &&
      error["message"].get<std::string>().find("unexpected") != std::string::npos) {
    return "an exception reached the request handler: " + error["message"].get<std::string>();
  }
  return "";
}

// One in-process service in a chosen state, on a fresh state directory.
class ServiceInState {
 public:
  // Brings a new service into `state`, restored from a session of `session_views` synthetic
  // views (0: none; the states after calibrating need at least kMinViewsToCalibrate). On
  // failure, error() says why (a broken harness, not a finding: the caller reports it).
  explicit ServiceInState(ServiceState state, int session_views = 6) {
    using nlohmann::json;
    if (dir_.path().empty()) {
      error_ = "no temporary folder";
      return;
    }
    json calibration = {{"method", "lm"}};
    if (state == ServiceState::kCalibrating) {
      // Long enough to stay calibrating while the input is fed; cancelled within an iteration.
      calibration = {{"method", "qpso"}, {"particles", 50}, {"iterations", 100000}, {"seed", 1}};
    } else if (state == ServiceState::kFailed) {
      calibration = {{"method", "paper"}, {"paper_views", {50}}};  // no view 50: fails
    }
    const json config_json = {{"camera", {{"source", "replay"}, {"path", dir_.path()}}},
                              {"board", FuzzBoard()},
                              {"calibration", calibration},
                              {"verify", {{"views", 3}}},
                              {"control", {{"socket", dir_.path() + "/calibd.sock"}}},
                              {"state_dir", dir_.path() + "/state"},
                              {"log", {{"level", "off"}}}};
    const ConfigLoadResult config = ParseConfig(config_json.dump(), "fuzz.json", dir_.path());
    if (!config.ok()) {
      error_ = "config: " + config.errors.front();
      return;
    }
    std::error_code ec;
    std::filesystem::create_directories(config.config.state_dir, ec);
    std::FILE* f = session_views > 0
                       ? std::fopen((config.config.state_dir + "/session.json").c_str(), "w")
                       : nullptr;
    if (f != nullptr) {
      const std::string text = SyntheticSession(session_views).dump();
      std::fwrite(text.data(), 1, text.size(), f);
      std::fclose(f);
    }
    feed_ = std::make_shared<ScriptedFrameSource::Feed>();
    std::string error;
    service_ = CalibrationService::Create(
        config.config, std::make_unique<ScriptedFrameSource>(feed_),
        [this](const std::string& kind, const json& data) { CheckEvent(kind, data); }, &error);
    if (!service_) {
      error_ = "Create: " + error;
      return;
    }
    service_->Start();
    Drive(state);
    if (error_.empty() && service_->state() != state) {
      error_ = std::string("wanted state ") + ServiceStateName(state) + ", reached " +
               ServiceStateName(service_->state());
    }
  }
  ~ServiceInState() {
    if (service_) service_->Shutdown();
  }

  CalibrationService* service() { return service_.get(); }
  const std::shared_ptr<ScriptedFrameSource::Feed>& feed() { return feed_; }
  const std::string& error() const { return error_; }
  // What broke in an event so far (events arrive on the service's threads), "" if nothing.
  std::string broken_event() {
    std::lock_guard lock(event_mu_);
    return broken_event_;
  }

 private:
  nlohmann::json Call(ControlCommand command, bool force = false) {
    ControlRequest request;
    request.id = "harness";
    request.command = command;
    request.force = force;
    return service_->HandleRequest(request);
  }
  void Expect(const nlohmann::json& reply, const char* what) {
    if (error_.empty() && !reply.value("ok", false)) {
      error_ = std::string(what) + ": " + reply.dump().substr(0, 300);
    }
  }
  void WaitFor(ServiceState state, const char* what) {
    if (!error_.empty()) return;
    if (service_->WaitForState({state}, std::chrono::seconds(60)) != state) {
      error_ = std::string(what) + ": the state is " + ServiceStateName(service_->state());
    }
  }
  void Drive(ServiceState state) {
    switch (state) {
      case ServiceState::kIdle:
        return;
      case ServiceState::kCapturing:
        Expect(Call(ControlCommand::kStartCapture), "start_capture");
        return;
      case ServiceState::kCalibrating:
        Expect(Call(ControlCommand::kCalibrate), "calibrate");
        return;  // the reply comes once the state is calibrating
      case ServiceState::kDone:
      case ServiceState::kVerifying:
        Expect(Call(ControlCommand::kCalibrate), "calibrate");
        WaitFor(ServiceState::kDone, "calibrate");
        if (state == ServiceState::kDone) return;
        Expect(Call(ControlCommand::kSave, /*force=*/true), "save");
        Expect(Call(ControlCommand::kVerify), "verify");
        return;
      case ServiceState::kFailed:
        Expect(Call(ControlCommand::kCalibrate), "calibrate");
        WaitFor(ServiceState::kFailed, "calibrate");
        return;
    }
  }
  void CheckEvent(const std::string& kind, const nlohmann::json& data) {
    std::string broken;
    if (!data.is_object() || data.contains("ok") || data.contains("event")) {
      broken = "event " + kind + " with data the server cannot send: " + data.dump().substr(0, 200);
    } else {
      const std::string line = ToControlLine(EventMessage(kind, data));
      if (line.find('\n') != line.size() - 1) broken = "event " + kind + " is not one line";
    }
    if (broken.empty()) return;
    std::lock_guard lock(event_mu_);
    if (broken_event_.empty()) broken_event_ = broken;
  }

  FuzzTempDir dir_;
  std::shared_ptr<ScriptedFrameSource::Feed> feed_;
  std::unique_ptr<CalibrationService> service_;
  std::string error_;
  std::mutex event_mu_;
  std::string broken_event_;
};

// See the top of this file. `only` limits the run to one state (the corpus test runs each
// state as a case of its own); nullptr runs all.
inline std::string CheckDaemonRequestInput(const uint8_t* data, size_t size,
                                           const ServiceState* only = nullptr) {
  using nlohmann::json;
  std::vector<std::string_view> lines;
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  for (size_t at = 0; at < input.size();) {
    size_t end = input.find('\n', at);
    if (end == std::string_view::npos) end = input.size();
    lines.push_back(input.substr(at, end - at));
    at = end + 1;
  }
  constexpr size_t kMaxLines = 64;  // each line costs a request: keep an input quick
  if (lines.size() > kMaxLines) lines.resize(kMaxLines);
  for (const ServiceState state : FuzzStates()) {
    if (only != nullptr && *only != state) continue;
    const std::string where = std::string("in state ") + ServiceStateName(state) + ": ";
    ServiceInState harness(state);
    if (!harness.error().empty()) return where + "harness: " + harness.error();
    uint64_t frame_id = 1000;
    for (const std::string_view line : lines) {
      if (!line.empty() && line[0] == '!') {
        harness.feed()->Push(MakeFuzzFrame(line.substr(1), frame_id++));
        if (!harness.feed()->WaitSettled(std::chrono::seconds(60))) {
          return where + "the service stopped taking frames";
        }
        continue;
      }
      const ParsedControlRequest parsed = ParseControlRequest(line);
      if (!parsed.ok) continue;  // the protocol's own fuzz target covers what does not parse
      json reply;
      try {
        reply = harness.service()->HandleRequest(parsed.request);
      } catch (const std::exception& e) {
        return where + "HandleRequest threw: " + e.what();
      }
      const std::string broken =
          CheckReply(reply, parsed.request.id, parsed.request.command == ControlCommand::kStatus);
      if (!broken.empty()) {
        return where + ControlCommandName(parsed.request.command) + ": " + broken;
      }
    }
    // Whatever the input did, status is still answered.
    ControlRequest status;
    status.id = "final";
    const std::string broken = CheckReply(harness.service()->HandleRequest(status), "final", true);
    if (!broken.empty()) return where + "final status: " + broken;
    if (!harness.broken_event().empty()) return where + harness.broken_event();
  }
  return "";
}

}  // namespace calibd::fuzz
