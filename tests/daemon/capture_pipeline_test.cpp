// The capture pipeline without threads, cameras or sockets: frames nobody wants create no
// session; a frame no camera should deliver is refused with its reason; a frame of the
// session's size feeds the scheduler (a board-less one is a `view` event, rejected no_board);
// frames of another size are counted and named in the snapshot, until one of the session's
// size comes; reset drops the session but not the daemon's totals; every frame is timed.
#include "daemon/capture_pipeline.h"

#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <filesystem>
#include <future>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>

#include "daemon/state_store.h"
#include "daemon/write_queue.h"
#include "tests/daemon/daemon_harness.h"

namespace calibd {
namespace {

using json = nlohmann::json;

class StubHost : public CapturePipeline::Host {
 public:
  CapturePipeline::Use use = CapturePipeline::Use::kNone;
  int verification_frames = 0;
  int kept_changes = 0;
  BoardDetection last_verification_detection;
  CapturePipeline::Use FrameUseLocked() override { return use; }
  void FeedVerificationLocked(const CaptureFrame&, const ImageSize&, bool,
                              const BoardDetection& detection) override {
    ++verification_frames;
    last_verification_detection = detection;
  }
  void KeptViewsChangedLocked() override { ++kept_changes; }
};

Frame GrayFrame(uint64_t id, int width, int height) {
  Frame f;
  f.image = cv::Mat(height, width, CV_8UC1, cv::Scalar(128));
  f.pixel_format = PixelFormat::kMono8;
  f.frame_id = id;
  f.host_timestamp_ns = static_cast<int64_t>(id) * 33'000'000;
  return f;
}

class CapturePipelineTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string error;
    auto store = StateStore::Open(dir_.path() + "/state", &error);
    ASSERT_TRUE(store) << error;
    store_ = std::make_unique<StateStore>(std::move(*store));
    writes_ = std::make_unique<WriteQueue>();
    pipeline_ =
        std::make_unique<CapturePipeline>(BoardSpec{}, charuco_, CaptureSchedulerOptions{}, mu_,
                                          changed_, store_.get(), writes_.get(), &events_, &host_);
  }
  CaptureSnapshot Snapshot() {
    std::lock_guard lock(mu_);
    return pipeline_->SnapshotLocked();
  }

  std::optional<CharucoBoardSpec> charuco_;  // set by a subclass before SetUp
  calibd::testing::TempDir dir_{"capture-pipeline"};
  std::mutex mu_;
  std::condition_variable changed_;
  std::unique_ptr<StateStore> store_;
  std::vector<std::pair<std::string, json>> published_;
  EventQueue events_{
      [this](const std::string& kind, const json& data) { published_.emplace_back(kind, data); }};
  StubHost host_;
  std::unique_ptr<WriteQueue> writes_;  // outlives the pipeline, which waits for it
  std::unique_ptr<CapturePipeline> pipeline_;
};

TEST_F(CapturePipelineTest, FramesNobodyWantsCreateNoSession) {
  EXPECT_EQ(pipeline_->Process(GrayFrame(1, 320, 240)), "");
  EXPECT_FALSE(Snapshot().guidance);
  events_.Flush();
  EXPECT_TRUE(published_.empty());
}

TEST_F(CapturePipelineTest, AFrameNoCameraShouldDeliverIsRefusedWithItsReason) {
  Frame empty;
  empty.pixel_format = PixelFormat::kMono8;
  host_.use = CapturePipeline::Use::kCapture;
  EXPECT_FALSE(pipeline_->Process(empty).empty());
  EXPECT_FALSE(Snapshot().guidance);
}

TEST_F(CapturePipelineTest,
       ABoardlessFrameIsARejectedViewAndOtherSizesAreNamedUntilTheSessionsComes) {
  host_.use = CapturePipeline::Use::kCapture;
  EXPECT_EQ(pipeline_->Process(GrayFrame(1, 320, 240)), "");
  ASSERT_TRUE(Snapshot().guidance);
  EXPECT_EQ(Snapshot().guidance->frames_seen, 1);
  events_.Flush();
  ASSERT_FALSE(published_.empty());
  EXPECT_EQ(published_.back().first, "view");
  EXPECT_EQ(published_.back().second["kept"], false);
  EXPECT_EQ(published_.back().second["reason"], "no_board");

  EXPECT_EQ(pipeline_->Process(GrayFrame(2, 640, 480)), "");
  CaptureSnapshot s = Snapshot();
  EXPECT_EQ(s.frames_wrong_size, 1u);
  EXPECT_NE(s.error.find("640x480"), std::string::npos) << s.error;
  EXPECT_NE(s.error.find("320x240"), std::string::npos) << s.error;

  EXPECT_EQ(pipeline_->Process(GrayFrame(3, 320, 240)), "");
  s = Snapshot();
  EXPECT_EQ(s.frames_wrong_size, 1u);
  EXPECT_TRUE(s.error.empty()) << s.error;

  std::lock_guard lock(mu_);
  std::string error;
  EXPECT_TRUE(pipeline_->ResetLocked(&error)) << error;
  EXPECT_FALSE(pipeline_->SnapshotLocked().guidance);
  EXPECT_EQ(pipeline_->NumKeptLocked(), 0);
}

// status.counters' views and camera.latency: the rejections the session's scheduler counts
// are added to the daemon's totals, which a reset (a new session) does not lower; every frame
// handed over is timed, refused and unwanted ones included.
TEST_F(CapturePipelineTest, TheTotalsFollowTheSessionsCountsAndOutliveAReset) {
  {
    std::lock_guard lock(mu_);
    EXPECT_FALSE(pipeline_->LatencyLocked().has_value()) << "no frame yet";
  }
  host_.use = CapturePipeline::Use::kCapture;
  for (uint64_t id = 1; id <= 3; ++id) EXPECT_EQ(pipeline_->Process(GrayFrame(id, 320, 240)), "");
  std::map<std::string, int> session;
  {
    std::lock_guard lock(mu_);
    session = pipeline_->SnapshotLocked().guidance->rejected;
    EXPECT_EQ(pipeline_->ViewsKeptTotalLocked(), 0u);
    const auto& totals = pipeline_->ViewsRejectedTotalLocked();
    int counted = 0;
    for (const auto& [reason, n] : session) {
      const auto it = totals.find(reason);
      EXPECT_EQ(it == totals.end() ? 0 : static_cast<int>(it->second), n) << reason;
      counted += n;
    }
    EXPECT_EQ(counted, 3) << "each board-less frame is rejected once";
    std::string error;
    ASSERT_TRUE(pipeline_->ResetLocked(&error)) << error;
  }
  EXPECT_EQ(pipeline_->Process(GrayFrame(4, 320, 240)), "");
  Frame empty;
  empty.pixel_format = PixelFormat::kMono8;
  EXPECT_FALSE(pipeline_->Process(empty).empty());
  host_.use = CapturePipeline::Use::kNone;
  EXPECT_EQ(pipeline_->Process(GrayFrame(5, 320, 240)), "");
  std::lock_guard lock(mu_);
  EXPECT_EQ(pipeline_->SnapshotLocked().guidance->frames_seen, 1) << "a new session";
  EXPECT_EQ(pipeline_->ViewsRejectedTotalLocked().at("no_board"), 4u);
  const auto latency = pipeline_->LatencyLocked();
  ASSERT_TRUE(latency.has_value());
  EXPECT_EQ(latency->samples, 6);
  EXPECT_EQ(latency->frames, 6u);
  EXPECT_GE(latency->max_ms.value(), latency->p50_ms.value());
  EXPECT_GT(latency->total_ms.value(), 0.0);
}

// A frame unchanged since one the scheduler rejected as boardless or as a duplicate of a
// decided hold gets that frame's detection instead of a new one, and the same decision; a
// changed frame, a reset or a kept view start from a new detection.
TEST_F(CapturePipelineTest, UnchangedFramesReuseTheDetectionOfARejectedOne) {
  host_.use = CapturePipeline::Use::kCapture;
  for (uint64_t id = 1; id <= 5; ++id) EXPECT_EQ(pipeline_->Process(GrayFrame(id, 320, 240)), "");
  CaptureSnapshot s = Snapshot();
  EXPECT_EQ(s.detections_reused, 4u) << "the first one detected, the next four unchanged";
  EXPECT_EQ(s.guidance->rejected.at("no_board"), 5);

  // Changed (noise over the whole frame): detected again.
  Frame noisy = GrayFrame(6, 320, 240);
  cv::randu(noisy.image, 0, 255);
  EXPECT_EQ(pipeline_->Process(noisy), "");
  EXPECT_EQ(Snapshot().detections_reused, 4u);

  // A board held still: the hold is decided on detections of its own, then the rest of it
  // reuses one (the image is the same frame over and over, as a still scene nearly is).
  std::string error;
  {
    std::lock_guard lock(mu_);
    ASSERT_TRUE(pipeline_->ResetLocked(&error)) << error;
  }
  const cv::Mat board =
      cv::imread(std::string(CALIBD_SOURCE_DIR) + "/replay_data/manta_seed15/view00.png",
                 cv::IMREAD_GRAYSCALE);
  ASSERT_FALSE(board.empty());
  const uint64_t reused_before = Snapshot().detections_reused;
  for (uint64_t id = 10; id < 40; ++id) {
    Frame f;
    f.image = board;
    f.pixel_format = PixelFormat::kMono8;
    f.frame_id = id;
    f.host_timestamp_ns = static_cast<int64_t>(id) * 33'000'000;
    EXPECT_EQ(pipeline_->Process(f), "");
  }
  s = Snapshot();
  EXPECT_EQ(s.guidance->num_kept, 1) << "one view per hold, as without reuse";
  const int duplicates =
      s.guidance->rejected.count("duplicate") ? s.guidance->rejected.at("duplicate") : 0;
  EXPECT_GT(duplicates, 10);
  // The frames of the window that decided the hold settle as duplicates too (detected); once
  // decided, the first frame is detected and every later one reuses it.
  const uint64_t reused = s.detections_reused - reused_before;
  EXPECT_GE(reused, 15u);
  EXPECT_LT(reused, static_cast<uint64_t>(duplicates));
}

// A hold at a pose already kept is judged from the located corners, without the X-junction
// fit (CaptureScheduler::NeedsRefinement): all its frames are duplicates, none is kept.
TEST_F(CapturePipelineTest, AHoldAtAKeptPoseSkipsTheFit) {
  host_.use = CapturePipeline::Use::kCapture;
  const cv::Mat board =
      cv::imread(std::string(CALIBD_SOURCE_DIR) + "/replay_data/manta_seed15/view00.png",
                 cv::IMREAD_GRAYSCALE);
  ASSERT_FALSE(board.empty());
  uint64_t id = 1;
  auto hold = [&](int frames) {
    for (int i = 0; i < frames; ++i, ++id) {
      Frame f;
      f.image = board;
      f.pixel_format = PixelFormat::kMono8;
      f.frame_id = id;
      f.host_timestamp_ns = static_cast<int64_t>(id) * 33'000'000;
      EXPECT_EQ(pipeline_->Process(f), "");
    }
  };
  auto away = [&] {  // the board taken out of view
    Frame f = GrayFrame(id++, board.cols, board.rows);
    EXPECT_EQ(pipeline_->Process(f), "");
  };
  hold(12);
  CaptureSnapshot s = Snapshot();
  ASSERT_EQ(s.guidance->num_kept, 1);
  const uint64_t skipped_first = s.fits_skipped;
  const int duplicates_first = s.guidance->rejected.at("duplicate");
  away();
  hold(12);
  s = Snapshot();
  EXPECT_EQ(s.guidance->num_kept, 1);
  // Its first frame differs from the empty one before it (the prefilter: moving); the other
  // eleven are duplicates.
  EXPECT_EQ(s.guidance->rejected.at("duplicate"), duplicates_first + 11);
  EXPECT_GE(s.fits_skipped, skipped_first + 1) << "the second hold's first frame";
  // Its later frames are unchanged: they reuse that located-only detection.
  EXPECT_GE(s.detections_reused, 11u);
}

// The frames of a board held still at view00's pose, from frame id `*id` on.
void HoldStill(CapturePipeline& pipeline, const cv::Mat& board, uint64_t* id, int frames) {
  for (int i = 0; i < frames; ++i, ++*id) {
    Frame f;
    f.image = board;
    f.pixel_format = PixelFormat::kMono8;
    f.frame_id = *id;
    f.host_timestamp_ns = static_cast<int64_t>(*id) * 33'000'000;
    EXPECT_EQ(pipeline.Process(f), "");
  }
}

cv::Mat BundledView() {
  return cv::imread(std::string(CALIBD_SOURCE_DIR) + "/replay_data/manta_seed15/view00.png",
                    cv::IMREAD_GRAYSCALE);
}

// The names in the state dir's session_images folder.
std::vector<std::string> SessionImages(const StateStore& store) {
  std::vector<std::string> names;
  if (!std::filesystem::is_directory(store.SessionImagesPath())) return names;
  for (const auto& e : std::filesystem::directory_iterator(store.SessionImagesPath())) {
    names.push_back(e.path().filename().string());
  }
  return names;
}

// Holds the write queue's thread until the returned promise is set.
std::promise<void> BlockWrites(WriteQueue& writes) {
  std::promise<void> gate;
  writes.Post([released = gate.get_future().share()] { released.wait(); });
  return gate;
}

// Issue 15: a kept view's PNG (30-100 ms) and its fsyncs ran on the acquisition thread, which
// skipped camera frames meanwhile. They run on the write queue: the frame that keeps the view
// returns while the disk is held up, and the image is written, then the session naming it.
TEST_F(CapturePipelineTest, AKeptViewIsWrittenByTheWriteQueueNotTheFrameThread) {
  host_.use = CapturePipeline::Use::kCapture;
  const cv::Mat board = BundledView();
  ASSERT_FALSE(board.empty());
  std::promise<void> gate = BlockWrites(*writes_);
  uint64_t id = 1;
  HoldStill(*pipeline_, board, &id, 12);  // would never return if a frame waited for the disk
  ASSERT_EQ(Snapshot().guidance->num_kept, 1);
  EXPECT_TRUE(SessionImages(*store_).empty());
  std::string error;
  EXPECT_EQ(store_->LoadSession(&error), std::nullopt) << "nothing written yet";
  EXPECT_EQ(writes_->Pending(), 2u) << "the blocked write and the kept view's";
  gate.set_value();
  writes_->Drain();
  const std::vector<std::string> images = SessionImages(*store_);
  ASSERT_EQ(images.size(), 1u);
  const std::optional<json> session = store_->LoadSession(&error);
  ASSERT_TRUE(session) << error;
  ASSERT_EQ((*session)["views"].size(), 1u);
  EXPECT_EQ((*session)["views"][0]["image"], "session_images/" + images[0]);
  const cv::Mat written =
      cv::imread(store_->SessionImagesPath() + "/" + images[0], cv::IMREAD_UNCHANGED);
  ASSERT_FALSE(written.empty());
  EXPECT_EQ(cv::norm(written, board, cv::NORM_INF), 0.0) << "the kept frame, losslessly";
  EXPECT_EQ(Snapshot().session_save_error, "");
}

// A `reset` that comes while a kept view's write is still queued: the write finds the session
// gone and writes nothing (no image, no session) after the reset cleared the files.
TEST_F(CapturePipelineTest, AResetDropsTheWritesStillQueued) {
  host_.use = CapturePipeline::Use::kCapture;
  const cv::Mat board = BundledView();
  ASSERT_FALSE(board.empty());
  std::promise<void> gate = BlockWrites(*writes_);
  uint64_t id = 1;
  HoldStill(*pipeline_, board, &id, 12);
  ASSERT_EQ(Snapshot().guidance->num_kept, 1);
  {
    std::lock_guard lock(mu_);
    std::string error;
    ASSERT_TRUE(pipeline_->ResetLocked(&error)) << error;
  }
  gate.set_value();
  writes_->Drain();
  EXPECT_TRUE(SessionImages(*store_).empty());
  std::string error;
  EXPECT_EQ(store_->LoadSession(&error), std::nullopt) << error;
  EXPECT_TRUE(error.empty()) << error;
}

TEST_F(CapturePipelineTest, VerificationFramesGoToTheHost) {
  host_.use = CapturePipeline::Use::kVerify;
  EXPECT_EQ(pipeline_->Process(GrayFrame(1, 320, 240)), "");
  EXPECT_EQ(host_.verification_frames, 1);
  EXPECT_FALSE(Snapshot().guidance);  // the capture session is not touched
}

// The ChArUco target (issue 16): the board of replay_data/charuco_seed1 (its README).
CharucoBoardSpec SeedCharuco() {
  CharucoBoardSpec c;
  c.squares_x = 12;
  c.squares_y = 9;
  c.square_mm = 30.0;
  c.marker_mm = 22.0;
  c.dictionary = "DICT_5X5_1000";
  return c;
}

cv::Mat CharucoFrame(int index) {
  char name[32];
  std::snprintf(name, sizeof name, "frame%06d.png", index);
  return cv::imread(std::string(CALIBD_SOURCE_DIR) + "/replay_data/charuco_seed1/" + name,
                    cv::IMREAD_GRAYSCALE);
}

class CharucoPipelineTest : public CapturePipelineTest {
 protected:
  void SetUp() override {
    charuco_ = SeedCharuco();
    CapturePipelineTest::SetUp();
  }
  // The recording's frames [first, last] at its 20 fps, as frame ids first..last.
  void Play(int first, int last) {
    for (int i = first; i <= last; ++i) {
      Frame f;
      f.image = CharucoFrame(i);
      ASSERT_FALSE(f.image.empty()) << i;
      f.pixel_format = PixelFormat::kMono8;
      f.frame_id = static_cast<uint64_t>(i);
      f.host_timestamp_ns = static_cast<int64_t>(i) * 50'000'000;
      EXPECT_EQ(pipeline_->Process(f), "");
    }
  }
};

// A hold of the board pushed past the image's top-left corner (frames 8-14: 15 of its 88
// corners in view) is kept as a partial view with its corner ids, detected by DetectCharuco
// (never the chessboard's located-only stage: nothing is skipped), and the session written
// carries the ChArUco definition and the ids.
TEST_F(CharucoPipelineTest, APartialViewIsKeptWithItsCornerIdsAndSavedWithTheBoard) {
  host_.use = CapturePipeline::Use::kCapture;
  Play(8, 14);
  writes_->Drain();
  CaptureSnapshot s = Snapshot();
  ASSERT_TRUE(s.guidance);
  ASSERT_EQ(s.guidance->num_kept, 1) << json(*s.guidance).dump();
  EXPECT_EQ(s.fits_skipped, 0u);
  CalibrationData data;
  {
    std::lock_guard lock(mu_);
    data = pipeline_->CalibrationDataLocked();
  }
  ASSERT_TRUE(data.charuco.has_value());
  EXPECT_EQ(data.charuco->dictionary, "DICT_5X5_1000");
  EXPECT_EQ(data.board.cols, 11);
  EXPECT_EQ(data.board.rows, 8);
  ASSERT_EQ(data.views.size(), 1u);
  const CalibrationView& v = data.views[0];
  EXPECT_GE(v.corner_ids.size(), 6u);
  EXPECT_LT(v.corner_ids.size(), 88u) << "a partial view";
  EXPECT_EQ(v.corner_ids.size(), v.corners_px.size());
  std::string error;
  const std::optional<json> session = store_->LoadSession(&error);
  ASSERT_TRUE(session) << error;
  EXPECT_EQ((*session)["charuco"]["squares_x"], 12);
  EXPECT_EQ((*session)["charuco"]["dictionary"], "DICT_5X5_1000");
  ASSERT_EQ((*session)["views"].size(), 1u);
  EXPECT_EQ((*session)["views"][0]["corner_ids"].size(), v.corner_ids.size());
  // Resumable, and only by a pipeline of the same board.
  std::optional<CaptureScheduler> restored = CaptureScheduler::FromSessionJson(*session, &error);
  ASSERT_TRUE(restored) << error;
  EXPECT_EQ(pipeline_->SessionTargetMismatch(*restored), "");
  CapturePipeline chessboard(BoardSpec{11, 8, 30.0}, std::nullopt, CaptureSchedulerOptions{}, mu_,
                             changed_, store_.get(), writes_.get(), &events_, &host_);
  EXPECT_EQ(chessboard.SessionTargetMismatch(*restored),
            "the session is of the charuco 12x9 squares of 30 mm, markers 22 mm, DICT_5X5_1000 "
            "(OpenCV 4.6 layout), the configuration's board is the chessboard 11x8 inner "
            "corners of 30 mm");
  CharucoBoardSpec other = SeedCharuco();
  other.dictionary = "DICT_6X6_250";
  CapturePipeline other_charuco(BoardSpec{}, other, CaptureSchedulerOptions{}, mu_, changed_,
                                store_.get(), writes_.get(), &events_, &host_);
  EXPECT_NE(other_charuco.SessionTargetMismatch(*restored).find("DICT_6X6_250"), std::string::npos);
  // A chessboard session is not this pipeline's either.
  const CaptureScheduler chess_session(BoardSpec{11, 8, 30.0}, ImageSize{650, 494});
  EXPECT_NE(pipeline_->SessionTargetMismatch(chess_session).find("session is of the chessboard"),
            std::string::npos);
}

// The live view draws the corners found and the outline of the part of the board seen.
TEST_F(CharucoPipelineTest, TheLiveViewShowsThePartialViewsCorners) {
  LiveView live;
  pipeline_->SetLiveView(&live);
  host_.use = CapturePipeline::Use::kCapture;
  // Watched from the start (Json marks it) at the steady clock's now: frames are offered.
  const int64_t now_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                             std::chrono::steady_clock::now().time_since_epoch())
                             .count();
  live.Json(now_ns);
  Play(8, 8);
  const json j = json::parse(live.Json(now_ns));
  ASSERT_GT(j["seq"].get<int>(), 0);
  EXPECT_GE(j["corners"].size(), 6u);
  EXPECT_LT(j["corners"].size(), 88u);
  EXPECT_EQ(j["outline"].size(), 4u);
}

// Verification frames are detected as the ChArUco board, with their ids.
TEST_F(CharucoPipelineTest, VerificationFramesCarryTheChArUcoDetection) {
  host_.use = CapturePipeline::Use::kVerify;
  Play(1, 1);
  ASSERT_EQ(host_.verification_frames, 1);
  const BoardDetection& d = host_.last_verification_detection;
  EXPECT_TRUE(d.found) << d.message;
  EXPECT_EQ(d.corner_ids.size(), d.corners_px.size());
  EXPECT_GT(d.corners_px.size(), 80u) << "frame 1: the whole board at the image centre";
  EXPECT_FALSE(Snapshot().guidance);
}

// A chessboard in front of a ChArUco daemon is no board (no markers), never a crash.
TEST_F(CharucoPipelineTest, AChessboardIsNoBoardForAChArUcoPipeline) {
  host_.use = CapturePipeline::Use::kCapture;
  const cv::Mat board = BundledView();
  ASSERT_FALSE(board.empty());
  uint64_t id = 1;
  HoldStill(*pipeline_, board, &id, 3);
  const CaptureSnapshot s = Snapshot();
  ASSERT_TRUE(s.guidance);
  EXPECT_EQ(s.guidance->num_kept, 0);
  EXPECT_EQ(s.guidance->rejected.at("no_board"), 3);
}

}  // namespace
}  // namespace calibd
