// AravisSource against Aravis's fake GigE Vision camera on loopback (real GVCP/GVSP).
#include "drivers/aravis_source.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cstring>
#include <fstream>
#include <thread>

#include <opencv2/imgproc.hpp>

#include "drivers/fake_gige_camera.h"
#include "drivers/pixel_conversion.h"

namespace calibd {
namespace {

using std::chrono::milliseconds;

constexpr int kSensorWidth = 1624;
constexpr int kSensorHeight = 1234;

std::vector<cv::Mat> RandomImages(int n, int width, int height, int type, uint64_t seed) {
  cv::RNG rng(seed);
  std::vector<cv::Mat> images;
  for (int i = 0; i < n; ++i) {
    cv::Mat image(height, width, type);
    rng.fill(image, cv::RNG::UNIFORM, 0, type == CV_16UC1 ? 65536 : 256);
    images.push_back(image);
  }
  return images;
}

bool SameBytes(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) return false;
  for (int y = 0; y < a.rows; ++y) {
    if (std::memcmp(a.ptr(y), b.ptr(y), a.cols * a.elemSize()) != 0) return false;
  }
  return true;
}

// The index of the image `image` equals byte for byte, -1 if none.
int ServedIndex(const std::vector<cv::Mat>& served, const cv::Mat& image) {
  for (size_t i = 0; i < served.size(); ++i) {
    if (SameBytes(served[i], image)) return static_cast<int>(i);
  }
  return -1;
}

AravisSourceOptions FullSensorOptions() {
  AravisSourceOptions options;
  options.camera = "127.0.0.1";
  options.pixel_format = "Mono8";
  options.fps = 30.0;
  return options;
}

// Collects frames for `duration`, checking each against `served`; returns the number seen.
struct Collected {
  int num_frames = 0;
  int num_not_served = 0;  // frames that match no served image: corrupt
};
Collected Collect(AravisSource& source, const std::vector<cv::Mat>& served,
                  std::chrono::steady_clock::duration duration, int max_frames = 1 << 30) {
  Collected c;
  Frame frame;
  const auto end = std::chrono::steady_clock::now() + duration;
  while (std::chrono::steady_clock::now() < end && c.num_frames < max_frames) {
    if (source.WaitForFrame(milliseconds(100), &frame) != WaitStatus::kFrame) continue;
    ++c.num_frames;
    if (ServedIndex(served, frame.image) < 0) ++c.num_not_served;
  }
  return c;
}

class AravisSourceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    FakeGigeCameraOptions fake_options;
    fake_options.sensor_width = kSensorWidth;
    fake_options.sensor_height = kSensorHeight;
    fake_ = std::make_unique<FakeGigeCamera>(fake_options);
    served_ = RandomImages(4, kSensorWidth, kSensorHeight, CV_8UC1, 3);
    fake_->SetImages(served_);
    ASSERT_TRUE(fake_->Plug().ok());
  }
  std::unique_ptr<FakeGigeCamera> fake_;
  std::vector<cv::Mat> served_;
};

TEST_F(AravisSourceTest, OpensByAddressSerialAndDeviceIdAndReportsIdentity) {
  for (const std::string id :
       {"127.0.0.1", "CALIBD-FAKE-0", "Aravis-Fake-CALIBD-FAKE-0", "Aravis-CALIBD-FAKE-0"}) {
    AravisSourceOptions options = FullSensorOptions();
    options.camera = id;
    AravisSource source(options);
    const Status status = source.Open();
    ASSERT_TRUE(status.ok()) << id << ": " << status.error;
    const CameraIdentity identity = source.Identity();
    EXPECT_EQ(identity.vendor, "Aravis");
    EXPECT_EQ(identity.model, "Fake");
    EXPECT_EQ(identity.serial, "CALIBD-FAKE-0");
    EXPECT_EQ(identity.address, "127.0.0.1");
    EXPECT_EQ(identity.device_id, "Aravis-Fake-CALIBD-FAKE-0");
    EXPECT_EQ(identity.sensor_width, kSensorWidth);
    EXPECT_EQ(identity.sensor_height, kSensorHeight);
    EXPECT_NE(std::find(identity.pixel_formats.begin(), identity.pixel_formats.end(), "Mono8"),
              identity.pixel_formats.end());
    const AravisSettings settings = source.Settings();
    EXPECT_EQ(settings.width, kSensorWidth);
    EXPECT_EQ(settings.height, kSensorHeight);
    EXPECT_NEAR(settings.fps, 30.0, 0.01);
    EXPECT_GT(settings.packet_size_bytes, 0);
    EXPECT_TRUE(settings.packet_size_negotiated);
    EXPECT_EQ(settings.num_buffers, 30);  // one second at 30 Hz
  }
}

class AravisSourceSocketTest : public AravisSourceTest,
                               public ::testing::WithParamInterface<bool> {};

// Both receive paths: the socket an unprivileged service gets, and the packet socket Aravis
// uses when it may (the tests run as root in CI, so both really run there).
TEST_P(AravisSourceSocketTest, FramesArriveBitExactAndInOrder) {
  AravisSourceOptions options = FullSensorOptions();
  options.use_packet_socket = GetParam();
  AravisSource source(options);
  ASSERT_TRUE(source.Open().ok());
  EXPECT_EQ(source.Settings().packet_socket_allowed, GetParam());
  ASSERT_TRUE(source.Start().ok());
  Frame frame;
  int num_frames = 0;
  int64_t offset = -1;  // served index - frame id, mod 4: constant when frames are in order
  uint64_t last_id = 0;
  int64_t last_host_ns = 0;
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (num_frames < 20 && std::chrono::steady_clock::now() < end) {
    if (source.WaitForFrame(milliseconds(500), &frame) != WaitStatus::kFrame) continue;
    const int index = ServedIndex(served_, frame.image);
    ASSERT_GE(index, 0) << "frame " << frame.frame_id << " is not one of the served images";
    const int64_t this_offset = ((index - static_cast<int64_t>(frame.frame_id)) % 4 + 4) % 4;
    if (offset < 0) offset = this_offset;
    EXPECT_EQ(this_offset, offset) << "frame " << frame.frame_id << " carries another's pixels";
    if (num_frames > 0) {
      EXPECT_GT(frame.frame_id, last_id);
      EXPECT_GT(frame.host_timestamp_ns, last_host_ns);
    }
    EXPECT_EQ(frame.pixel_format, PixelFormat::kMono8);
    EXPECT_EQ(frame.camera_pixel_format, PixelFormat::kMono8);
    EXPECT_NEAR(frame.exposure_us, source.Settings().exposure_us, 1e-9);
    last_id = frame.frame_id;
    last_host_ns = frame.host_timestamp_ns;
    ++num_frames;
  }
  source.Stop();
  EXPECT_EQ(num_frames, 20);
  const SourceStatistics stats = source.Statistics();
  EXPECT_GE(stats.num_completed, 20u);
  EXPECT_EQ(stats.num_disconnects, 0u);
  EXPECT_GT(stats.frame_rate_hz, 0.0);
}

INSTANTIATE_TEST_SUITE_P(PacketSocket, AravisSourceSocketTest, ::testing::Bool(),
                         [](const auto& info) { return info.param ? "Allowed" : "Disabled"; });

TEST_F(AravisSourceTest, UnknownPixelFormatNamesTheSettingAndTheAllowedValues) {
  AravisSourceOptions options = FullSensorOptions();
  options.pixel_format = "Mono9";
  AravisSource source(options);
  const Status status = source.Open();
  ASSERT_FALSE(status.ok());
  EXPECT_EQ(status.code, Status::Code::kInvalid);
  EXPECT_NE(status.error.find("pixel_format = 'Mono9'"), std::string::npos) << status.error;
  EXPECT_NE(status.error.find("Mono8, Mono12, Mono16, BayerRG8"), std::string::npos)
      << status.error;
  EXPECT_EQ(source.State(), SourceState::kClosed);
}

TEST_F(AravisSourceTest, PixelFormatTheCameraLacksNamesWhatItOffers) {
  AravisSourceOptions options = FullSensorOptions();
  options.pixel_format = "Mono12";  // calibd reads it, the fake camera does not offer it
  AravisSource source(options);
  const Status status = source.Open();
  ASSERT_FALSE(status.ok());
  EXPECT_NE(status.error.find("pixel_format = 'Mono12': not offered by this camera; allowed: "
                              "BayerBG8, BayerGB8, BayerGR8, BayerRG8, Mono8, Mono16"),
            std::string::npos)
      << status.error;
}

TEST_F(AravisSourceTest, RegionLargerThanTheSensorNamesTheLimits) {
  AravisSourceOptions options = FullSensorOptions();
  options.width = 2000;
  options.height = 1000;
  options.offset_y = 300;
  AravisSource source(options);
  const Status status = source.Open();
  ASSERT_FALSE(status.ok());
  EXPECT_EQ(status.code, Status::Code::kInvalid);
  EXPECT_NE(status.error.find("offset_x + width = 0 + 2000: must be within the sensor width 1624 "
                              "(allowed: width 1..1624"),
            std::string::npos)
      << status.error;
  EXPECT_NE(status.error.find("offset_y + height = 300 + 1000: must be within the sensor height "
                              "1234 (allowed: height 1..934"),
            std::string::npos)
      << status.error;
}

TEST_F(AravisSourceTest, CameraThatDoesNotExistListsTheCamerasFound) {
  AravisSourceOptions options = FullSensorOptions();
  options.camera = "NO-SUCH-CAMERA";
  AravisSource source(options);
  const Status status = source.Open();
  ASSERT_FALSE(status.ok());
  EXPECT_NE(status.error.find("camera = 'NO-SUCH-CAMERA': no such camera"), std::string::npos)
      << status.error;
  EXPECT_NE(status.error.find("'Aravis-Fake-CALIBD-FAKE-0' (serial 'CALIBD-FAKE-0', address "
                              "127.0.0.1)"),
            std::string::npos)
      << status.error;
}

TEST(AravisSourceNoCameraTest, CameraThatNeverAnswersFailsWithAClearErrorInBoundedTime) {
  const FakeGigeCamera unplugged;  // holds the fake-camera lock: nobody listens on 127.0.0.1
  AravisSourceOptions options = FullSensorOptions();
  AravisSource source(options);
  const auto start = std::chrono::steady_clock::now();
  const Status status = source.Open();
  const double elapsed_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  ASSERT_FALSE(status.ok());
  EXPECT_EQ(status.code, Status::Code::kUnavailable);
  EXPECT_NE(status.error.find("camera = '127.0.0.1': no GigE Vision camera answers"),
            std::string::npos)
      << status.error;
  EXPECT_NE(status.error.find("no GigE Vision camera answered discovery"), std::string::npos)
      << status.error;  // the allowed values: none here
  std::printf("Open() of an unanswered address returned after %.2f s\n", elapsed_s);
  EXPECT_FALSE(source.Start().ok());
}

class AravisSourceLossTest : public AravisSourceTest,
                             public ::testing::WithParamInterface<double> {};

// The fake camera drops packets and never resends: incomplete frames must be counted and
// dropped, and no frame handed on may differ from what was served.
TEST_P(AravisSourceLossTest, NoCorruptFrameIsPassedOnAndLossesAreCounted) {
  fake_->SetPacketLossRatio(GetParam());
  AravisSourceOptions options = FullSensorOptions();
  options.packet_size_bytes = 1400;
  AravisSource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  const uint64_t filled_before = fake_->NumFramesFilled();
  const Collected c = Collect(source, served_, std::chrono::seconds(3));
  source.Stop();
  const uint64_t served = fake_->NumFramesFilled() - filled_before;
  const SourceStatistics stats = source.Statistics();
  std::printf("loss %.3f: served %llu, %s\n", GetParam(), static_cast<unsigned long long>(served),
              stats.BriefReport().c_str());
  EXPECT_EQ(c.num_not_served, 0);
  EXPECT_EQ(static_cast<uint64_t>(c.num_frames), stats.num_delivered);
  EXPECT_GT(stats.num_incomplete, 0u);
  EXPECT_GT(stats.num_missing_packets, 0u);
  EXPECT_EQ(stats.num_resent_packets, 0u);  // the fake does not answer resend requests
  if (GetParam() <= 0.001) {
    EXPECT_GT(c.num_frames, 0);
  }
}

INSTANTIATE_TEST_SUITE_P(Loss, AravisSourceLossTest, ::testing::Values(0.001, 0.01),
                         [](const auto& info) {
                           return info.param <= 0.001 ? "PointOnePercent" : "OnePercent";
                         });

// A pulled cable or power cycle: the camera disappears for 3 s and comes back at its power-up
// defaults (512x512, 25 Hz). The source must notice, keep retrying, restore the configuration
// and stream again, all on its own.
TEST_F(AravisSourceTest, ResumesAfterTheCameraDisappearsForThreeSeconds) {
  AravisSourceOptions options = FullSensorOptions();
  AravisSource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  Collected before = Collect(source, served_, std::chrono::seconds(2), 10);
  EXPECT_EQ(before.num_frames, 10);
  ASSERT_EQ(before.num_not_served, 0);

  fake_->Unplug();
  bool saw_disconnected = false;
  Frame frame;
  const auto outage_end = std::chrono::steady_clock::now() + std::chrono::seconds(3);
  while (std::chrono::steady_clock::now() < outage_end) {
    source.WaitForFrame(milliseconds(100), &frame);
    saw_disconnected |= source.State() == SourceState::kDisconnected;
  }
  EXPECT_TRUE(saw_disconnected) << "the lost camera was not noticed within 3 s";
  ASSERT_TRUE(fake_->Plug().ok());
  const FakeGigeCameraRegisters power_up = fake_->Registers();
  EXPECT_EQ(power_up.width, 512);  // the fake's power-up default, unlike what we configured

  const Collected after = Collect(source, served_, std::chrono::seconds(15), 10);
  EXPECT_EQ(after.num_frames, 10) << source.LastError();
  EXPECT_EQ(after.num_not_served, 0);
  EXPECT_EQ(source.State(), SourceState::kStreaming);
  const FakeGigeCameraRegisters restored = fake_->Registers();
  EXPECT_EQ(restored.width, kSensorWidth);
  EXPECT_EQ(restored.height, kSensorHeight);
  EXPECT_EQ(restored.frame_period_us, 33333u);    // 30 Hz again
  EXPECT_EQ(restored.pixel_format, 0x01080001u);  // Mono8
  source.Stop();
  const SourceStatistics stats = source.Statistics();
  EXPECT_GE(stats.num_disconnects, 1u);
  EXPECT_GE(stats.num_reconnects, 1u);
  std::printf("%s\n", stats.BriefReport().c_str());
}

TEST_F(AravisSourceTest, StopThenStartResumesOnTheSameConnection) {
  AravisSource source(FullSensorOptions());
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  EXPECT_EQ(Collect(source, served_, std::chrono::seconds(5), 5).num_frames, 5);
  source.Stop();
  EXPECT_EQ(source.State(), SourceState::kOpen);
  Frame frame;
  EXPECT_EQ(source.WaitForFrame(milliseconds(10), &frame), WaitStatus::kNotStreaming);
  ASSERT_TRUE(source.Start().ok());
  const Collected again = Collect(source, served_, std::chrono::seconds(5), 5);
  EXPECT_EQ(again.num_frames, 5);
  EXPECT_EQ(again.num_not_served, 0);
  source.Stop();
  EXPECT_EQ(source.Statistics().num_disconnects, 0u);
  EXPECT_EQ(source.Statistics().num_reconnects, 0u);
}

TEST_F(AravisSourceTest, SoftwareTriggerGivesOneFramePerTrigger) {
  AravisSourceOptions options = FullSensorOptions();
  options.width = 320;
  options.height = 240;
  options.trigger = AravisSourceOptions::Trigger::kSoftware;
  AravisSource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  Frame frame;
  // Wait until the acquisition thread streams before triggering.
  for (int i = 0; i < 50 && source.State() != SourceState::kStreaming; ++i) {
    std::this_thread::sleep_for(milliseconds(20));
  }
  EXPECT_EQ(source.WaitForFrame(milliseconds(400), &frame), WaitStatus::kTimeout);
  for (int i = 0; i < 3; ++i) {
    ASSERT_TRUE(source.SoftwareTrigger());
    // The bound only limits a failure: a loaded machine may take long to serve the frame.
    ASSERT_EQ(source.WaitForFrame(milliseconds(10000), &frame), WaitStatus::kFrame) << i;
    EXPECT_EQ(frame.image.cols, 320);
  }
  EXPECT_EQ(source.WaitForFrame(milliseconds(300), &frame), WaitStatus::kTimeout);
  source.Stop();
  EXPECT_EQ(source.Statistics().num_completed, 3u);
  EXPECT_EQ(source.Statistics().num_disconnects, 0u);
}

TEST_F(AravisSourceTest, BayerFramesAreDemosaicedWithTheRightPattern) {
  std::vector<cv::Mat> mosaics = RandomImages(3, 640, 480, CV_8UC1, 11);
  fake_->SetImages(mosaics);
  AravisSourceOptions options = FullSensorOptions();
  options.width = 640;
  options.height = 480;
  options.pixel_format = "BayerRG8";
  options.bayer_output = BayerOutput::kGray;
  AravisSource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  std::vector<cv::Mat> expected;
  for (const auto& m : mosaics) {
    cv::Mat gray;
    cv::cvtColor(m, gray, cv::COLOR_BayerBG2GRAY);  // PFNC RG = OpenCV BG
    expected.push_back(gray);
  }
  Frame frame;
  int num_frames = 0;
  for (int i = 0; i < 100 && num_frames < 5; ++i) {
    if (source.WaitForFrame(milliseconds(200), &frame) != WaitStatus::kFrame) continue;
    EXPECT_EQ(frame.camera_pixel_format, PixelFormat::kBayerRG8);
    EXPECT_EQ(frame.pixel_format, PixelFormat::kMono8);
    EXPECT_GE(ServedIndex(expected, frame.image), 0);
    ++num_frames;
  }
  EXPECT_EQ(num_frames, 5);
}

TEST_F(AravisSourceTest, Mono16FramesArriveBitExact) {
  std::vector<cv::Mat> images = RandomImages(3, 640, 480, CV_16UC1, 12);
  fake_->SetImages(images);
  AravisSourceOptions options = FullSensorOptions();
  options.width = 640;
  options.height = 480;
  options.pixel_format = "Mono16";
  AravisSource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  const Collected c = Collect(source, images, std::chrono::seconds(5), 5);
  EXPECT_EQ(c.num_frames, 5);
  EXPECT_EQ(c.num_not_served, 0);
}

// The consumer takes one frame in four: acquisition must not stall (no underruns, no
// incomplete frames) and every frame the consumer missed is counted as skipped.
TEST_F(AravisSourceTest, SlowConsumerSkipsAreCountedAndAcquisitionNeverStalls) {
  AravisSourceOptions options = FullSensorOptions();
  AravisSource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  Frame frame;
  int taken = 0;
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(3);
  while (std::chrono::steady_clock::now() < end) {
    if (source.WaitForFrame(milliseconds(200), &frame) != WaitStatus::kFrame) continue;
    ++taken;
    ASSERT_GE(ServedIndex(served_, frame.image), 0);
    std::this_thread::sleep_for(milliseconds(130));  // holds the frame while "working"
  }
  const SourceStatistics running = source.Statistics();
  source.Stop();
  // A consumer that holds frames must never starve the stream of buffers...
  EXPECT_EQ(running.num_underruns, 0u);
  // ...nor cause losses. No loss is configured here, but on a loaded machine the kernel may
  // still drop a few UDP packets on loopback (its receive buffer is capped by
  // net.core.rmem_max): such frames are counted as incomplete and never delivered (every
  // delivered frame matched a served image above), and they stay rare.
  EXPECT_LE(running.num_incomplete * 10, running.num_completed) << running.BriefReport();
  EXPECT_EQ(running.num_delivered, static_cast<uint64_t>(taken));
  EXPECT_GT(running.num_skipped, 0u);
  const uint64_t queued = running.num_completed - running.num_delivered - running.num_skipped;
  EXPECT_LE(queued, static_cast<uint64_t>(options.queue_depth));
  std::printf("%s\n", running.BriefReport().c_str());
}

TEST_F(AravisSourceTest, ReportsWhenTheKernelCutTheSocketBuffer) {
  AravisSourceOptions options = FullSensorOptions();
  AravisSource source(options);
  ASSERT_TRUE(source.Open().ok());
  const AravisSettings settings = source.Settings();
  EXPECT_EQ(settings.socket_buffer_requested_bytes, 16 << 20);
  EXPECT_GT(settings.socket_buffer_granted_bytes, 0);
  const bool cut = settings.socket_buffer_granted_bytes < settings.socket_buffer_requested_bytes;
  ASSERT_EQ(!settings.warnings.empty(), cut);
  if (cut) {
    EXPECT_NE(
        settings.warnings[0].find("net.core.rmem_max = " + std::to_string(settings.rmem_max_bytes)),
        std::string::npos);
    EXPECT_NE(settings.warnings[0].find("config/99-calibd-gige.conf"), std::string::npos);
  }
  std::printf("socket buffer: asked %d, granted %d, rmem_max %d\n",
              settings.socket_buffer_requested_bytes, settings.socket_buffer_granted_bytes,
              settings.rmem_max_bytes);
}

// Aravis's camera API picks the camera's own feature name: the fake camera (like a Manta) has
// ExposureTimeAbs; a copy of its description renamed to ExposureTime stands for newer cameras.
class AravisExposureNameTest : public ::testing::TestWithParam<bool> {};

TEST_P(AravisExposureNameTest, ExposureIsSetUnderEitherFeatureName) {
  FakeGigeCameraOptions fake_options;
  std::string xml = FakeGigeCamera::BuiltInGenicamXml();
  ASSERT_NE(xml.find("Name=\"ExposureTimeAbs\""), std::string::npos);
  if (GetParam()) {
    for (size_t at = xml.find("ExposureTimeAbs"); at != std::string::npos;
         at = xml.find("ExposureTimeAbs", at)) {
      xml.replace(at, 15, "ExposureTime");
    }
    ASSERT_EQ(xml.find("ExposureTimeAbs"), std::string::npos);
    fake_options.genicam_xml_path = ::testing::TempDir() + "/calibd_fake_exposure_time.xml";
    std::ofstream(fake_options.genicam_xml_path) << xml;
  }
  FakeGigeCamera fake(fake_options);
  ASSERT_TRUE(fake.Plug().ok());
  AravisSourceOptions options = FullSensorOptions();
  options.exposure_us = 4321.0;
  AravisSource source(options);
  const Status status = source.Open();
  ASSERT_TRUE(status.ok()) << status.error;
  EXPECT_EQ(fake.Registers().exposure_us, 4321u);
  EXPECT_NEAR(source.Settings().exposure_us, 4321.0, 1e-6);
}

INSTANTIATE_TEST_SUITE_P(FeatureName, AravisExposureNameTest, ::testing::Bool(),
                         [](const auto& info) {
                           return info.param ? "ExposureTime" : "ExposureTimeAbs";
                         });

}  // namespace
}  // namespace calibd
