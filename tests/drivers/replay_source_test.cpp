#include "drivers/replay_source.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <future>
#include <thread>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

namespace calibd {
namespace {

namespace fs = std::filesystem;
using std::chrono::milliseconds;

fs::path FreshDir(const std::string& name) {
  const fs::path dir = fs::path(::testing::TempDir()) / name;
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

// An image whose every pixel is `value`, so a frame shows which file it came from.
cv::Mat Flat(int value) { return cv::Mat(6, 8, CV_8UC1, cv::Scalar(value)); }

int ValueOf(const Frame& frame) { return frame.image.at<uint8_t>(0, 0); }

ReplaySourceOptions OptionsFor(const fs::path& path) {
  ReplaySourceOptions options;
  options.path = path.string();
  return options;
}

TEST(ReplaySourceTest, ReplaysAFolderInNameOrderSkippingUnreadableFiles) {
  const fs::path dir = FreshDir("calibd_replay_order");
  cv::imwrite((dir / "b.png").string(), Flat(20));
  cv::imwrite((dir / "a.png").string(), Flat(10));
  cv::imwrite((dir / "c.png").string(), Flat(30));
  std::ofstream(dir / "b2_broken.png") << "not a png";
  std::ofstream(dir / "notes.txt") << "ignored: not an image name";

  ReplaySource source(OptionsFor(dir));
  ASSERT_TRUE(source.Open().ok());
  EXPECT_EQ(source.Files().size(), 4u);
  Frame frame;
  EXPECT_EQ(source.WaitForFrame(milliseconds(0), &frame), WaitStatus::kNotStreaming);
  ASSERT_TRUE(source.Start().ok());
  std::vector<int> values;
  std::vector<uint64_t> ids;
  while (source.WaitForFrame(milliseconds(0), &frame) == WaitStatus::kFrame) {
    values.push_back(ValueOf(frame));
    ids.push_back(frame.frame_id);
    EXPECT_EQ(frame.pixel_format, PixelFormat::kMono8);
  }
  EXPECT_EQ(values, (std::vector<int>{10, 20, 30}));
  EXPECT_EQ(ids, (std::vector<uint64_t>{0, 1, 3}));  // index in the folder
  EXPECT_EQ(source.State(), SourceState::kEnded);
  EXPECT_EQ(source.WaitForFrame(milliseconds(0), &frame), WaitStatus::kEnded);
  const SourceStatistics stats = source.Statistics();
  EXPECT_EQ(stats.num_unreadable, 1u);
  EXPECT_EQ(stats.num_delivered, 3u);
}

TEST(ReplaySourceTest, LoopsWhenAsked) {
  const fs::path dir = FreshDir("calibd_replay_loop");
  cv::imwrite((dir / "0.png").string(), Flat(1));
  cv::imwrite((dir / "1.png").string(), Flat(2));
  ReplaySourceOptions options = OptionsFor(dir);
  options.loop = true;
  ReplaySource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  Frame frame;
  std::vector<int> values;
  for (int i = 0; i < 5; ++i) {
    ASSERT_EQ(source.WaitForFrame(milliseconds(0), &frame), WaitStatus::kFrame);
    values.push_back(ValueOf(frame));
  }
  EXPECT_EQ(values, (std::vector<int>{1, 2, 1, 2, 1}));
}

TEST(ReplaySourceTest, LoopingOverOnlyUnreadableFilesEnds) {
  const fs::path dir = FreshDir("calibd_replay_all_broken");
  std::ofstream(dir / "a.png") << "x";
  std::ofstream(dir / "b.png") << "y";
  ReplaySourceOptions options = OptionsFor(dir);
  options.loop = true;
  ReplaySource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  Frame frame;
  EXPECT_EQ(source.WaitForFrame(milliseconds(0), &frame), WaitStatus::kEnded);
  EXPECT_EQ(source.Statistics().num_unreadable, 2u);
}

TEST(ReplaySourceTest, FixedRateHoldsTheNextFrameUntilItIsDue) {
  const fs::path dir = FreshDir("calibd_replay_paced");
  cv::imwrite((dir / "0.png").string(), Flat(1));
  cv::imwrite((dir / "1.png").string(), Flat(2));
  ReplaySourceOptions options = OptionsFor(dir);
  options.pacing = ReplaySourceOptions::Pacing::kFixedRate;
  // One frame every 2 s: the first comes at once, the second is not there 10 ms later (only a
  // test thread stalled for 2 s could see it early), and it comes later. The long waits only
  // bound a failure.
  options.fps = 0.5;
  ReplaySource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  Frame frame;
  ASSERT_EQ(source.WaitForFrame(milliseconds(10000), &frame), WaitStatus::kFrame);
  EXPECT_EQ(source.WaitForFrame(milliseconds(10), &frame), WaitStatus::kTimeout);
  ASSERT_EQ(source.WaitForFrame(milliseconds(10000), &frame), WaitStatus::kFrame);
  EXPECT_EQ(ValueOf(frame), 2);
}

// A paced frame arrives at its due time, as a camera's does: a consumer that takes frames late
// (here it takes none for 0.3 s, so three are overdue) still sees them 1/fps apart, not
// bunched at the moment it asked.
TEST(ReplaySourceTest, APacedFrameIsStampedWhenItWasDueNotWhenItWasTaken) {
  const fs::path dir = FreshDir("calibd_replay_stamps");
  for (int i = 0; i < 4; ++i) cv::imwrite((dir / (std::to_string(i) + ".png")).string(), Flat(i));
  ReplaySourceOptions options = OptionsFor(dir);
  options.pacing = ReplaySourceOptions::Pacing::kFixedRate;
  options.fps = 20.0;
  ReplaySource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  Frame first;
  ASSERT_EQ(source.WaitForFrame(milliseconds(10000), &first), WaitStatus::kFrame);
  std::this_thread::sleep_for(milliseconds(300));  // a lagging consumer (longer is the same)
  int64_t previous = first.host_timestamp_ns;
  for (int i = 1; i < 4; ++i) {
    Frame frame;
    ASSERT_EQ(source.WaitForFrame(milliseconds(10000), &frame), WaitStatus::kFrame);
    EXPECT_EQ(frame.host_timestamp_ns - previous, 50'000'000) << "frame " << i;
    EXPECT_LE(frame.host_timestamp_ns, SteadyNowNs());
    previous = frame.host_timestamp_ns;
  }
}

TEST(ReplaySourceTest, ReadsAManifestWithTimestampsAndPixelFormats) {
  const fs::path dir = FreshDir("calibd_replay_manifest");
  cv::Mat deep(6, 8, CV_16UC1, cv::Scalar(40000));
  cv::imwrite((dir / "f0.png").string(), deep);
  cv::Mat bayer(6, 8, CV_8UC1, cv::Scalar(77));
  cv::imwrite((dir / "f1.png").string(), bayer);
  nlohmann::json manifest = {
      {"frames",
       {{{"file", "f0.png"},
         {"frame_id", 41},
         {"camera_timestamp_ns", 1000},
         {"exposure_us", 5000.0}},
        {{"file", "missing.png"}, {"frame_id", 42}, {"camera_timestamp_ns", 2000}},
        {{"file", "f1.png"},
         {"frame_id", 43},
         {"camera_timestamp_ns", 3000},
         {"pixel_format", "BayerRG8"}}}}};
  std::ofstream(dir / "manifest.json") << manifest.dump();
  ReplaySourceOptions options = OptionsFor(dir);
  options.bayer_output = BayerOutput::kGray;
  options.pacing = ReplaySourceOptions::Pacing::kRecordedTimestamps;
  ReplaySource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  Frame frame;
  ASSERT_EQ(source.WaitForFrame(milliseconds(500), &frame), WaitStatus::kFrame);
  EXPECT_EQ(frame.frame_id, 41u);
  EXPECT_EQ(frame.camera_timestamp_ns, 1000u);
  EXPECT_EQ(frame.pixel_format, PixelFormat::kMono16);
  EXPECT_EQ(frame.image.at<uint16_t>(2, 2), 40000);
  EXPECT_DOUBLE_EQ(frame.exposure_us, 5000.0);
  ASSERT_EQ(source.WaitForFrame(milliseconds(500), &frame), WaitStatus::kFrame);
  EXPECT_EQ(frame.frame_id, 43u);
  EXPECT_EQ(frame.camera_pixel_format, PixelFormat::kBayerRG8);
  EXPECT_EQ(frame.pixel_format, PixelFormat::kMono8);
  EXPECT_NEAR(frame.image.at<uint8_t>(3, 3), 77, 1);
  EXPECT_EQ(source.WaitForFrame(milliseconds(500), &frame), WaitStatus::kEnded);
  EXPECT_EQ(source.Statistics().num_unreadable, 1u);
}

// A manifest that shows one file for several frames (as a held pose does) gives each frame
// pixels of its own, and a file rewritten between two frames is read anew.
TEST(ReplaySourceTest, RepeatedFramesOfOneFileAreIndependentCopiesOfItsCurrentContent) {
  const fs::path dir = FreshDir("calibd_replay_repeated");
  cv::imwrite((dir / "a.png").string(), Flat(10));
  const nlohmann::json manifest = {
      {"frames", {{{"file", "a.png"}}, {{"file", "a.png"}}, {{"file", "a.png"}}}}};
  std::ofstream(dir / "manifest.json") << manifest.dump();
  ReplaySourceOptions options = OptionsFor(dir);
  options.pacing = ReplaySourceOptions::Pacing::kAsFastAsPossible;
  ReplaySource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  Frame first, second, third;
  ASSERT_EQ(source.WaitForFrame(milliseconds(500), &first), WaitStatus::kFrame);
  first.image.setTo(cv::Scalar(99));  // a consumer writing into its frame
  ASSERT_EQ(source.WaitForFrame(milliseconds(500), &second), WaitStatus::kFrame);
  EXPECT_EQ(ValueOf(second), 10);
  EXPECT_NE(first.image.data, second.image.data);
  cv::imwrite((dir / "a.png").string(), Flat(30));
  ASSERT_EQ(source.WaitForFrame(milliseconds(500), &third), WaitStatus::kFrame);
  EXPECT_EQ(ValueOf(third), 30);
  EXPECT_EQ(ValueOf(second), 10);
}

TEST(ReplaySourceTest, BadPathsAndOptionsGiveErrorsNamingTheSetting) {
  const fs::path dir = FreshDir("calibd_replay_errors");
  {
    ReplaySource source(OptionsFor(dir / "nope"));
    const Status status = source.Open();
    ASSERT_FALSE(status.ok());
    EXPECT_NE(status.error.find("replay.path = '" + (dir / "nope").string() + "': does not exist"),
              std::string::npos)
        << status.error;
  }
  {
    ReplaySource source(OptionsFor(dir));
    const Status status = source.Open();
    ASSERT_FALSE(status.ok());
    EXPECT_NE(status.error.find("holds no image files"), std::string::npos) << status.error;
    EXPECT_FALSE(source.Start().ok());
  }
  {
    std::ofstream(dir / "manifest.json") << "{\"frames\": 3}";
    ReplaySource source(OptionsFor(dir));
    const Status status = source.Open();
    ASSERT_FALSE(status.ok());
    EXPECT_NE(status.error.find("\"frames\" array"), std::string::npos) << status.error;
  }
  ReplaySourceOptions options = OptionsFor(dir);
  options.pacing = ReplaySourceOptions::Pacing::kFixedRate;
  options.fps = 0.0;
  const std::vector<std::string> errors = options.Validate();
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_NE(errors[0].find("replay.fps = 0"), std::string::npos) << errors[0];
}

// Reads every frame until the source ends, on a thread of its own, and returns the frames'
// values. A read that blocks (what a FIFO did to cv::imread) fails the test instead of hanging
// it: after a generous deadline that only bounds the failure, each of `fifos` is opened for
// writing and closed, which releases a reader blocked on it, and *hung is set.
std::vector<int> ReadAllWithoutHanging(ReplaySource& source, const std::vector<fs::path>& fifos,
                                       bool* hung) {
  auto values = std::make_shared<std::vector<int>>();
  std::packaged_task<void()> task([&source, values] {
    Frame frame;
    WaitStatus w;
    while ((w = source.WaitForFrame(milliseconds(100), &frame)) != WaitStatus::kEnded) {
      if (w == WaitStatus::kFrame) values->push_back(ValueOf(frame));
    }
  });
  std::future<void> done = task.get_future();
  std::thread reader(std::move(task));
  *hung = done.wait_for(std::chrono::seconds(60)) != std::future_status::ready;
  while (done.wait_for(milliseconds(50)) != std::future_status::ready) {
    for (const fs::path& fifo : fifos) {
      const int fd = ::open(fifo.c_str(), O_WRONLY | O_NONBLOCK);
      if (fd >= 0) ::close(fd);
    }
  }
  reader.join();
  return *values;
}

TEST(ReplaySourceTest, AFrameReplacedByAFifoAfterStartIsCountedUnreadableNotWaitedFor) {
  const fs::path dir = FreshDir("calibd_replay_fifo");
  cv::imwrite((dir / "a.png").string(), Flat(10));
  cv::imwrite((dir / "b.png").string(), Flat(20));
  cv::imwrite((dir / "c.png").string(), Flat(30));
  ReplaySource source(OptionsFor(dir));
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  // After Open() listed b.png as a regular file, it becomes a FIFO nobody writes to.
  fs::remove(dir / "b.png");
  ASSERT_EQ(::mkfifo((dir / "b.png").c_str(), 0600), 0);
  bool hung = false;
  const std::vector<int> values = ReadAllWithoutHanging(source, {dir / "b.png"}, &hung);
  EXPECT_FALSE(hung) << "reading the FIFO blocked the source";
  EXPECT_EQ(values, (std::vector<int>{10, 30}));
  const SourceStatistics stats = source.Statistics();
  EXPECT_EQ(stats.num_unreadable, 1u);
  EXPECT_NE(stats.last_unreadable.find("b.png: not a regular file (a FIFO)"), std::string::npos)
      << stats.last_unreadable;
}

TEST(ReplaySourceTest, NonRegularAndOversizedFilesAreUnreadableWithTheirReason) {
  const fs::path dir = FreshDir("calibd_replay_non_regular");
  cv::imwrite((dir / "good.png").string(), Flat(10));
  ASSERT_EQ(::mkfifo((dir / "fifo").c_str(), 0600), 0);
  fs::create_directory(dir / "folder.png");
  fs::create_symlink(dir / "fifo", dir / "link_to_fifo.png");
  fs::create_symlink("/dev/zero", dir / "device.png");
  fs::create_symlink(dir / "nowhere.png", dir / "dangling.png");
  cv::Mat big(200, 200, CV_8UC1);
  cv::randu(big, 0, 255);  // noise: the PNG stays large
  cv::imwrite((dir / "big.png").string(), big);
  std::ofstream(dir / "empty.png");
  nlohmann::json frames = nlohmann::json::array();
  for (const char* name : {"folder.png", "link_to_fifo.png", "device.png", "dangling.png",
                           "big.png", "empty.png", "good.png"}) {
    frames.push_back({{"file", name}});
  }
  std::ofstream(dir / "manifest.json") << nlohmann::json({{"frames", frames}}).dump();
  ReplaySourceOptions options = OptionsFor(dir);
  options.max_file_bytes = 4096;
  ReplaySource source(options);
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  bool hung = false;
  const std::vector<int> values = ReadAllWithoutHanging(source, {dir / "fifo"}, &hung);
  EXPECT_FALSE(hung) << "a non-regular file blocked the source";
  EXPECT_EQ(values, (std::vector<int>{10}));
  const SourceStatistics stats = source.Statistics();
  EXPECT_EQ(stats.num_unreadable, 6u);
  EXPECT_EQ(stats.num_delivered, 1u);
}

TEST(ReplaySourceTest, EachUnreadableFileNamesItsReason) {
  const fs::path dir = FreshDir("calibd_replay_reasons");
  cv::imwrite((dir / "good.png").string(), Flat(10));
  cv::Mat big(200, 200, CV_8UC1);
  cv::randu(big, 0, 255);
  cv::imwrite((dir / "big.png").string(), big);
  std::ofstream(dir / "garbage.png") << "not a png";
  fs::create_directory(dir / "folder.png");
  fs::create_symlink("/dev/zero", dir / "device.png");
  cv::imwrite((dir / "colour16.png").string(), cv::Mat(6, 8, CV_16UC3, cv::Scalar(1, 2, 3)));
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"big.png", "big.png: is "},
      {"garbage.png", "garbage.png: not an image OpenCV can decode"},
      {"folder.png", "folder.png: not a regular file (a directory)"},
      {"device.png", "device.png: not a regular file (a character device)"},
      {"missing.png", "missing.png: cannot be read: No such file or directory"},
      {"colour16.png", "colour16.png: an image of type CV_16UC3"},
  };
  for (const auto& [name, reason] : cases) {
    std::ofstream(dir / "manifest.json")
        << nlohmann::json({{"frames", {{{"file", name}}, {{"file", "good.png"}}}}}).dump();
    ReplaySourceOptions options = OptionsFor(dir);
    options.max_file_bytes = 4096;
    ReplaySource source(options);
    ASSERT_TRUE(source.Open().ok());
    ASSERT_TRUE(source.Start().ok());
    bool hung = false;
    EXPECT_EQ(ReadAllWithoutHanging(source, {}, &hung), (std::vector<int>{10})) << name;
    EXPECT_FALSE(hung) << name;
    const SourceStatistics stats = source.Statistics();
    EXPECT_EQ(stats.num_unreadable, 1u) << name;
    EXPECT_EQ(stats.last_unreadable.rfind(reason, 0), 0u) << stats.last_unreadable;
  }
}

TEST(ReplaySourceTest, GarbageFileNamesAreEscapedAndShortenedInTheReason) {
  const fs::path dir = FreshDir("calibd_replay_garbage_name");
  cv::imwrite((dir / "good.png").string(), Flat(10));
  const std::string weird = std::string(1, '\x1b') + "[31m\n" + std::string(200, 'x') + ".png";
  std::ofstream(dir / "manifest.json")
      << nlohmann::json({{"frames", {{{"file", weird}}, {{"file", "good.png"}}}}}).dump();
  ReplaySource source(OptionsFor(dir));
  ASSERT_TRUE(source.Open().ok());
  ASSERT_TRUE(source.Start().ok());
  bool hung = false;
  EXPECT_EQ(ReadAllWithoutHanging(source, {}, &hung), (std::vector<int>{10}));
  const std::string reason = source.Statistics().last_unreadable;
  EXPECT_EQ(reason.find('\x1b'), std::string::npos) << reason;
  EXPECT_EQ(reason.find('\n'), std::string::npos) << reason;
  EXPECT_NE(reason.find("\\x1b[31m\\x0a"), std::string::npos) << reason;
  EXPECT_LT(reason.size(), 160u) << reason;
}

}  // namespace
}  // namespace calibd
