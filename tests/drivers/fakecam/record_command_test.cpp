// `calibd record` against Aravis's fake GigE Vision camera serving known images.
#include <gtest/gtest.h>

#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <future>
#include <thread>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "commands/commands.h"
#include "drivers/fake_gige_camera.h"
#include "drivers/replay_source.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

std::vector<cv::Mat> RandomImages(int n, int width, int height, uint64_t seed) {
  cv::RNG rng(seed);
  std::vector<cv::Mat> images;
  for (int i = 0; i < n; ++i) {
    cv::Mat image(height, width, CV_8UC1);
    rng.fill(image, cv::RNG::UNIFORM, 0, 256);
    images.push_back(image);
  }
  return images;
}

int ServedIndex(const std::vector<cv::Mat>& served, const cv::Mat& image) {
  for (size_t i = 0; i < served.size(); ++i) {
    if (served[i].size() == image.size() && served[i].type() == image.type() &&
        std::memcmp(served[i].data, image.data, image.total() * image.elemSize()) == 0) {
      return static_cast<int>(i);
    }
  }
  return -1;
}

fs::path FreshDir(const std::string& name) {
  const fs::path dir = fs::path(::testing::TempDir()) / name;
  fs::remove_all(dir);
  return dir;
}

int CountPngs(const fs::path& dir) {
  std::error_code ec;
  int n = 0;
  for (const auto& item : fs::directory_iterator(dir, ec)) n += item.path().extension() == ".png";
  return n;
}

// Checks the recording in `dir`: `num_frames` PNGs each equal to a served image, and a
// manifest listing them. Returns the manifest.
nlohmann::json CheckRecording(const fs::path& dir, int num_frames,
                              const std::vector<cv::Mat>& served) {
  std::ifstream in(dir / "manifest.json");
  EXPECT_TRUE(in.good());
  nlohmann::json manifest;
  in >> manifest;
  EXPECT_EQ(manifest["frames"].size(), static_cast<size_t>(num_frames));
  EXPECT_EQ(CountPngs(dir), num_frames);
  int num_corrupt = 0;
  int64_t last_host_ns = 0;
  for (int i = 0; i < num_frames; ++i) {
    char name[32];
    std::snprintf(name, sizeof(name), "frame%06d.png", i);
    EXPECT_EQ(manifest["frames"][i]["file"], name);
    const cv::Mat image = cv::imread((dir / name).string(), cv::IMREAD_UNCHANGED);
    if (ServedIndex(served, image) < 0) ++num_corrupt;
    const int64_t host_ns = manifest["frames"][i]["host_timestamp_ns"].get<int64_t>();
    EXPECT_GT(host_ns, last_host_ns);
    last_host_ns = host_ns;
  }
  EXPECT_EQ(num_corrupt, 0) << "recorded frames that differ from every served image";
  return manifest;
}

class RecordCommandTest : public ::testing::Test {
 protected:
  void StartFake(int width, int height) {
    served_ = RandomImages(5, width, height, 21);
    fake_.SetImages(served_);
    ASSERT_TRUE(fake_.Plug().ok());
  }
  FakeGigeCamera fake_;
  std::vector<cv::Mat> served_;
};

TEST_F(RecordCommandTest, WritesExactlyTheServedImagesAtPointOnePercentPacketLoss) {
  StartFake(1624, 1234);
  fake_.SetPacketLossRatio(0.001);
  const fs::path dir = FreshDir("calibd_record_loss");
  ::testing::internal::CaptureStdout();
  const int status = RunRecordCommand(
      {"--camera", "127.0.0.1", "--frames", "20", "--out", dir.string(), "--fps", "30"});
  const std::string out = ::testing::internal::GetCapturedStdout();
  std::printf("%s", out.c_str());
  ASSERT_EQ(status, 0);
  EXPECT_NE(out.find("stream: completed"), std::string::npos);
  const nlohmann::json manifest = CheckRecording(dir, 20, served_);
  EXPECT_EQ(manifest["settings"]["width"], 1624);
  EXPECT_EQ(manifest["camera"]["serial"], "CALIBD-FAKE-0");
  const auto& stats = manifest["statistics"];
  EXPECT_GE(stats["num_completed"].get<uint64_t>(), 20u);
  // The loss really happened (about 3 in 4 full frames lose a packet at 0.1% with 1400-byte
  // packets), and none of those frames reached the disk.
  EXPECT_GT(stats["num_incomplete"].get<uint64_t>(), 0u);

  // The recording replays as the same frames with the recorded ids.
  ReplaySourceOptions replay_options;
  replay_options.path = dir.string();
  ReplaySource replay(replay_options);
  ASSERT_TRUE(replay.Open().ok());
  ASSERT_TRUE(replay.Start().ok());
  Frame frame;
  for (int i = 0; i < 20; ++i) {
    ASSERT_EQ(replay.WaitForFrame(std::chrono::milliseconds(1000), &frame), WaitStatus::kFrame);
    EXPECT_GE(ServedIndex(served_, frame.image), 0);
    EXPECT_EQ(frame.frame_id, manifest["frames"][i]["frame_id"].get<uint64_t>());
    EXPECT_EQ(frame.pixel_format, PixelFormat::kMono8);
  }
  EXPECT_EQ(replay.WaitForFrame(std::chrono::milliseconds(10), &frame), WaitStatus::kEnded);
  if (!HasFailure()) fs::remove_all(dir);
}

TEST_F(RecordCommandTest, ResumesAfterAFourSecondOutageWithoutRestart) {
  StartFake(640, 480);
  const fs::path dir = FreshDir("calibd_record_outage");
  auto result = std::async(std::launch::async, [&] {
    return RunRecordCommand({"--camera", "127.0.0.1", "--frames", "150", "--out", dir.string(),
                             "--width", "640", "--height", "480", "--fps", "30"});
  });
  // Pull the cable once some frames are on disk.
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (CountPngs(dir) < 10 && std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  const int before = CountPngs(dir);
  ASSERT_GE(before, 10);
  // 150 frames (5 s at 30 fps) leave room for a starved test thread to see the first ten
  // and still pull the cable before the recording is complete.
  ASSERT_LT(before, 150);
  fake_.Unplug();
  std::this_thread::sleep_for(std::chrono::seconds(4));
  ASSERT_TRUE(fake_.Plug().ok());
  ASSERT_EQ(result.wait_for(std::chrono::seconds(40)), std::future_status::ready);
  ASSERT_EQ(result.get(), 0);
  const nlohmann::json manifest = CheckRecording(dir, 150, served_);
  const auto& stats = manifest["statistics"];
  EXPECT_GE(stats["num_disconnects"].get<uint64_t>(), 1u);
  EXPECT_GE(stats["num_reconnects"].get<uint64_t>(), 1u);
  EXPECT_EQ(manifest["settings"]["width"], 640);  // restored on the power-cycled camera
  std::printf("frames on disk at the outage: %d; statistics: %s\n", before, stats.dump().c_str());
  if (!HasFailure()) fs::remove_all(dir);
}

TEST_F(RecordCommandTest, ProbeShowsIdentitySensorFormatsAndSettings) {
  StartFake(1624, 1234);
  ::testing::internal::CaptureStdout();
  ASSERT_EQ(RunProbeCommand({"--camera", "CALIBD-FAKE-0", "--negotiate-packet-size"}), 0);
  const std::string text = ::testing::internal::GetCapturedStdout();
  std::printf("%s", text.c_str());
  for (const char* expected :
       {"camera        Aravis Fake", "serial        CALIBD-FAKE-0", "address       127.0.0.1",
        "sensor        1624 x 1234 px",
        "pixel formats BayerBG8, BayerGB8, BayerGR8, BayerRG8, "
        "Mono8, RGB8, Mono16",
        "exposure      10000.0 us", "gain          0.00 (raw units)", "frame rate    25.000 Hz",
        "packet size   1400 bytes (negotiated: 1400 bytes)"}) {
    EXPECT_NE(text.find(expected), std::string::npos) << expected;
  }

  ::testing::internal::CaptureStdout();
  ASSERT_EQ(RunProbeCommand({"--camera", "127.0.0.1", "--json"}), 0);
  const nlohmann::json json = nlohmann::json::parse(::testing::internal::GetCapturedStdout());
  EXPECT_EQ(json["identity"]["sensor_width"], 1624);
  EXPECT_EQ(json["identity"]["device_id"], "Aravis-Fake-CALIBD-FAKE-0");

  ::testing::internal::CaptureStdout();
  ASSERT_EQ(RunProbeCommand({}), 0);  // lists what answers discovery
  EXPECT_NE(::testing::internal::GetCapturedStdout().find("Aravis-Fake-CALIBD-FAKE-0"),
            std::string::npos);
  EXPECT_EQ(RunProbeCommand({"--camera", "NO-SUCH-CAMERA"}), 1);
}

TEST(RecordCommandNoCameraTest, ExitsNonZeroWhenTheCameraCannotBeReached) {
  const FakeGigeCamera unplugged;  // holds the fake-camera lock: nobody listens on 127.0.0.1
  const fs::path dir = FreshDir("calibd_record_unreachable");
  EXPECT_EQ(RunRecordCommand({"--camera", "127.0.0.1", "--frames", "5", "--out", dir.string()}), 1);
  EXPECT_FALSE(fs::exists(dir / "manifest.json"));
}

TEST(RecordCommandNoCameraTest, RejectsBadArgumentsBeforeTouchingTheNetwork) {
  const fs::path dir = FreshDir("calibd_record_bad");
  EXPECT_EQ(RunRecordCommand({"--camera", "127.0.0.1", "--out", dir.string()}), 2);  // no --frames
  EXPECT_EQ(RunRecordCommand({"--camera", "127.0.0.1", "--frames", "5", "--out", dir.string(),
                              "--pixel-format", "Mono9"}),
            78);
  EXPECT_EQ(RunRecordCommand({"--camera", "127.0.0.1", "--frames", "5", "--out", dir.string(),
                              "--packet-size", "jumbo"}),
            78);
}

}  // namespace
}  // namespace calibd
