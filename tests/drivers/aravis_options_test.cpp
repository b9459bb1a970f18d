// AravisSourceOptions rules that need no camera (the rest are checked against the camera in
// tests/drivers/fakecam/aravis_source_test.cpp).
#include <gtest/gtest.h>

#include "drivers/aravis_camera.h"
#include "drivers/aravis_options.h"

namespace calibd {
namespace {

bool Contains(const std::vector<std::string>& errors, const std::string& text) {
  for (const auto& e : errors) {
    if (e.find(text) != std::string::npos) return true;
  }
  return false;
}

TEST(AravisSourceOptionsTest, DefaultsAreValidOnceACameraIsNamed) {
  AravisSourceOptions options;
  EXPECT_TRUE(Contains(options.Validate(), "camera = '': must name a camera"));
  options.camera = "192.168.10.20";
  EXPECT_TRUE(options.Validate().empty());
}

TEST(AravisSourceOptionsTest, EveryViolationIsReportedWithFieldValueAndRule) {
  AravisSourceOptions options;
  options.camera = "x";
  options.width = -1;
  options.pixel_format = "RGB8";
  options.packet_size_bytes = 100;
  options.queue_depth = 0;
  options.frame_timeout_s = 0.0;
  const std::vector<std::string> errors = options.Validate();
  EXPECT_EQ(errors.size(), 5u);
  EXPECT_TRUE(Contains(errors, "width = -1: must be >= 0"));
  EXPECT_TRUE(Contains(errors,
                       "pixel_format = 'RGB8': unknown; allowed: Mono8, Mono12, Mono16, "
                       "BayerRG8, BayerGB8, BayerGR8, BayerBG8"));
  EXPECT_TRUE(Contains(errors, "packet_size_bytes = 100: must be 0 (auto) or 576..16384"));
  EXPECT_TRUE(Contains(errors, "queue_depth = 0: must be >= 1"));
  EXPECT_TRUE(Contains(errors, "frame_timeout_s = 0: must be > 0"));
}

TEST(AravisSourceOptionsTest, ParsesPacketSizesAndTriggers) {
  int size = -1;
  EXPECT_TRUE(ParsePacketSize("auto", &size));
  EXPECT_EQ(size, 0);
  EXPECT_TRUE(ParsePacketSize("8228", &size));
  EXPECT_EQ(size, 8228);
  EXPECT_FALSE(ParsePacketSize("jumbo", &size));
  EXPECT_FALSE(ParsePacketSize("-1", &size));
  AravisSourceOptions::Trigger trigger;
  EXPECT_TRUE(ParseTrigger("software", &trigger));
  EXPECT_EQ(trigger, AravisSourceOptions::Trigger::kSoftware);
  EXPECT_FALSE(ParseTrigger("hardware", &trigger));
}

TEST(SocketBufferTest, GrantIsCappedByRmemMax) {
  const int rmem_max = ReadRmemMaxBytes();
  if (rmem_max == 0) GTEST_SKIP() << "/proc/sys/net/core/rmem_max is not readable here";
  const int granted = GrantedSocketBufferBytes(1 << 30);
  EXPECT_GT(granted, 0);
  EXPECT_LE(granted, rmem_max);
}

}  // namespace
}  // namespace calibd
