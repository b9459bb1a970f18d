// StateStore: round trips, resume, corrupt, wrong-typed and too-large files set aside, damaged
// calibrations replaced at Open, activation history served from its index, retention, crash
// leftovers cleaned at Open, locking, and write failures that really happen as root
// (a directory in the way, RLIMIT_FSIZE as a full disk). The kill -9 test is
// state_store_crash_test.cpp.
#include "daemon/state_store.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <opencv2/core.hpp>

#include "core/capture_scheduler.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using ::testing::HasSubstr;
using ::testing::IsEmpty;
using ::testing::UnorderedElementsAre;

class StateStoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/calibd_state_store_test_XXXXXX";
    ASSERT_NE(::mkdtemp(tmpl), nullptr) << std::strerror(errno);
    root_ = tmpl;
    dir_ = root_ + "/state";
  }
  void TearDown() override {
    std::error_code ec;
    // A test may have left a folder read-only; make everything removable again.
    for (auto it = fs::recursive_directory_iterator(root_, ec);
         !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
      if (it->is_directory(ec) && !it->is_symlink(ec)) ::chmod(it->path().c_str(), 0700);
    }
    ::chmod(root_.c_str(), 0700);
    fs::remove_all(root_, ec);
  }

  StateStore OpenOrDie(const StateStoreOptions& options = {}) {
    std::string error;
    std::optional<StateStore> store = StateStore::Open(dir_, options, &error);
    EXPECT_TRUE(store) << error;
    if (!store) std::abort();
    EXPECT_EQ(error, "");
    return std::move(*store);
  }

  std::string root_;
  std::string dir_;
};

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

void WriteRaw(const std::string& path, const std::string& content) {
  std::ofstream out(path, std::ios::binary);
  out << content;
}

// File names in `dir` (not recursive), sorted.
std::vector<std::string> Names(const std::string& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

// Names in history/ without the index.
std::vector<std::string> Folders(const std::string& history) {
  std::vector<std::string> names = Names(history);
  std::erase(names, "index.json");
  return names;
}

// Names in `dir` that start with `prefix`.
std::vector<std::string> NamesStartingWith(const std::string& dir, const std::string& prefix) {
  std::vector<std::string> names;
  for (const std::string& n : Names(dir)) {
    if (n.rfind(prefix, 0) == 0) names.push_back(n);
  }
  return names;
}

// Every path under `dir` whose name looks like a temporary ("*.tmp-*").
std::vector<std::string> Temporaries(const std::string& dir) {
  std::vector<std::string> found;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.path().filename().string().find(".tmp-") != std::string::npos) {
      found.push_back(e.path().string());
    }
  }
  return found;
}

// A calibration document the codec (CalibrationDocumentFromJson) accepts.
json Calibration(double rms_px, const std::string& verdict) {
  return {{"schema", "calibd.calibration/1"},
          {"rms_px", rms_px},
          {"verdict", verdict},
          {"image_size", {1624, 1234}},
          {"board", {{"cols", 11}, {"rows", 8}, {"square_mm", 30.0}}},
          {"intrinsics", {{"fx", 1200.5}, {"fy", 1201.25}, {"cx", 812.0}, {"cy", 617.0}}},
          {"free_parameters", {"fx", "fy", "cx", "cy"}},
          {"camera_matrix", {{1200.5, 0, 812.0}, {0, 1201.25, 617.0}, {0, 0, 1}}},
          {"distortion", {-0.21, 0.05, 0.001, -0.0005, 0.0}}};
}

// A capture session (CaptureScheduler::SessionToJson's format) with `num_views` views.
json Session(int num_views) {
  json session = CaptureScheduler(BoardSpec{}, ImageSize{1624, 1234}, CaptureSchedulerOptions{})
                     .SessionToJson();
  for (int v = 0; v < num_views; ++v) {
    json corners = json::array();
    for (int r = 0; r < 8; ++r) {
      for (int c = 0; c < 11; ++c) corners.push_back({300.0 + 45 * c + 7 * v, 250.0 + 45 * r});
    }
    session["views"].push_back({{"frame_id", 10 + v},
                                {"timestamp_s", 0.5 * v},
                                {"image", "session_images/frame" + std::to_string(10 + v) + ".png"},
                                {"corners_px", corners},
                                {"num_frames_averaged", 1},
                                {"averaged_frame_ids", {10 + v}},
                                {"sharpness_per_px", 0.9},
                                {"motion_px_per_frame", 0.1},
                                {"reason", "first view"}});
  }
  session["frames_seen"] = 100 + num_views;
  return session;
}

std::string Yaml(double fx) {
  cv::FileStorage fs("out.yaml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY);
  fs << "camera_matrix" << (cv::Mat_<double>(3, 3) << fx, 0, 812, 0, fx, 617, 0, 0, 1);
  fs << "distortion_coefficients" << (cv::Mat_<double>(1, 5) << -0.21, 0.05, 0.001, 0, 0);
  return fs.releaseAndGetString();
}

// A clock the test moves by hand.
struct FakeClock {
  std::chrono::system_clock::time_point t;
  StateStoreOptions Options() {
    return {.now = [this] { return t; }};
  }
};

std::chrono::system_clock::time_point Utc(int y, int mo, int d, int h, int mi, int s, int ms) {
  std::tm tm{};
  tm.tm_year = y - 1900;
  tm.tm_mon = mo - 1;
  tm.tm_mday = d;
  tm.tm_hour = h;
  tm.tm_min = mi;
  tm.tm_sec = s;
  return std::chrono::system_clock::from_time_t(::timegm(&tm)) + std::chrono::milliseconds(ms);
}

TEST_F(StateStoreTest, OpenCreatesTheFolderAndParentsWithMode0750) {
  const mode_t old_umask = ::umask(022);
  dir_ = root_ + "/a/b/state";
  StateStore store = OpenOrDie();
  ::umask(old_umask);
  for (const std::string& d : {root_ + "/a", root_ + "/a/b", dir_, dir_ + "/history"}) {
    struct stat st;
    ASSERT_EQ(::stat(d.c_str(), &st), 0) << d;
    EXPECT_TRUE(S_ISDIR(st.st_mode)) << d;
    EXPECT_EQ(st.st_mode & 07777, 0750u) << d;
  }
  EXPECT_EQ(store.dir(), dir_);
  EXPECT_THAT(store.recovery().removed, IsEmpty());
  EXPECT_EQ(store.recovery().rolled_forward, "");
}

TEST_F(StateStoreTest, TrailingSlashIsIgnored) {
  std::string error;
  std::optional<StateStore> store = StateStore::Open(dir_ + "//", &error);
  ASSERT_TRUE(store) << error;
  EXPECT_EQ(store->SessionPath(), dir_ + "/session.json");
}

TEST_F(StateStoreTest, SessionRoundTripAndClear) {
  StateStore store = OpenOrDie();
  std::string error = "stale";
  EXPECT_EQ(store.LoadSession(&error), std::nullopt);
  EXPECT_EQ(error, "");  // none yet is not an error

  const json session = Session(1);
  ASSERT_TRUE(store.SaveSession(session, &error)) << error;
  std::optional<json> loaded = store.LoadSession(&error);
  ASSERT_TRUE(loaded) << error;
  EXPECT_EQ(*loaded, session);
  EXPECT_EQ(json::parse(ReadAll(dir_ + "/session.json")), session);

  ASSERT_TRUE(store.ClearSession(&error)) << error;
  EXPECT_FALSE(fs::exists(dir_ + "/session.json"));
  EXPECT_EQ(store.LoadSession(&error), std::nullopt);
  EXPECT_EQ(error, "");
  EXPECT_TRUE(store.ClearSession(&error)) << error;  // clearing nothing is fine
  EXPECT_THAT(Temporaries(dir_), IsEmpty());
}

TEST_F(StateStoreTest, SessionImagesAreWrittenAtomicallyAndClearedWithTheSession) {
  StateStore store = OpenOrDie();
  std::string error;
  const std::string bytes("\x89PNG fake image bytes\0with a zero", 33);
  ASSERT_TRUE(store.SaveSessionImage("frame12.png", bytes, &error)) << error;
  EXPECT_EQ(ReadAll(store.SessionImagesPath() + "/frame12.png"), bytes);
  EXPECT_EQ(store.SessionImagesPath(), dir_ + "/session_images");
  ASSERT_TRUE(store.SaveSessionImage("frame12.png", "replaced", &error)) << error;
  EXPECT_EQ(ReadAll(store.SessionImagesPath() + "/frame12.png"), "replaced");
  EXPECT_THAT(Temporaries(store.SessionImagesPath()), IsEmpty());
  // Only plain names: nothing is written outside the folder.
  for (const std::string bad : {"../escape.png", "a/b.png", "", ".hidden", "sp ace.png"}) {
    EXPECT_FALSE(store.SaveSessionImage(bad, "x", &error)) << bad;
    EXPECT_EQ(error,
              "session image name '" + bad + "': must be a plain file name ([A-Za-z0-9._-])");
  }
  EXPECT_FALSE(fs::exists(dir_ + "/escape.png"));
  // A write killed before its rename leaves a temporary: the next Open removes it.
  { std::ofstream(store.SessionImagesPath() + "/.frame13.tmp-999.png") << "half"; }
  ASSERT_TRUE(store.SaveSession({{"views", json::array()}}, &error)) << error;
  { StateStore moved = std::move(store); }
  StateStore reopened = OpenOrDie();
  EXPECT_THAT(Temporaries(reopened.SessionImagesPath()), IsEmpty());
  EXPECT_TRUE(fs::exists(reopened.SessionImagesPath() + "/frame12.png"));
  ASSERT_TRUE(reopened.ClearSession(&error)) << error;
  EXPECT_FALSE(fs::exists(reopened.SessionImagesPath()));
  EXPECT_FALSE(fs::exists(reopened.SessionPath()));
}

// A valid session the daemon must not resume (another board's) is moved aside whole, images
// first, never deleted; a second one the same second gets its own names; none is no error.
TEST_F(StateStoreTest, ASessionSetAsideKeepsItAndItsImagesUnderNewNames) {
  FakeClock clock{Utc(2026, 12, 25, 0, 30, 0, 0)};
  std::string error;
  std::optional<StateStore> opened = StateStore::Open(dir_, clock.Options(), &error);
  ASSERT_TRUE(opened) << error;
  StateStore& store = *opened;
  std::vector<std::string> moved = {"stale"};
  ASSERT_TRUE(store.SetSessionAside(".other-board-", &moved, &error)) << error;
  EXPECT_THAT(moved, IsEmpty()) << "nothing to move";
  const json session = Session(1);
  ASSERT_TRUE(store.SaveSessionImage("frame3.png", "png bytes", &error)) << error;
  ASSERT_TRUE(store.SaveSession(session, &error)) << error;
  ASSERT_TRUE(store.SetSessionAside(".other-board-", &moved, &error)) << error;
  ASSERT_EQ(moved.size(), 2u);
  EXPECT_EQ(moved[0], dir_ + "/session_images.other-board-20261225T003000.000Z");
  EXPECT_EQ(moved[1], dir_ + "/session.json.other-board-20261225T003000.000Z");
  EXPECT_EQ(ReadAll(moved[0] + "/frame3.png"), "png bytes");
  EXPECT_EQ(json::parse(ReadAll(moved[1])), session);
  EXPECT_FALSE(fs::exists(store.SessionPath()));
  EXPECT_FALSE(fs::exists(store.SessionImagesPath()));
  EXPECT_EQ(store.LoadSession(&error), std::nullopt);
  EXPECT_EQ(error, "");
  // Another at the same instant: a free name, the first left as it was.
  ASSERT_TRUE(store.SaveSession(session, &error)) << error;
  ASSERT_TRUE(store.SetSessionAside(".other-board-", &moved, &error)) << error;
  ASSERT_EQ(moved.size(), 1u);
  EXPECT_EQ(moved[0], dir_ + "/session.json.other-board-20261225T003000.000Z-1");
  EXPECT_TRUE(fs::exists(dir_ + "/session.json.other-board-20261225T003000.000Z"));
  // Set aside, they stay: a reopened store neither removes nor reads them.
  { StateStore closed = std::move(store); }
  StateStore reopened = OpenOrDie();
  EXPECT_TRUE(fs::exists(dir_ + "/session_images.other-board-20261225T003000.000Z/frame3.png"));
  EXPECT_EQ(reopened.LoadSession(&error), std::nullopt);
  EXPECT_EQ(error, "");
}

TEST_F(StateStoreTest, ActivationKeepsTheViewsImagesAfterTheSessionIsCleared) {
  StateStore store = OpenOrDie();
  std::string error;
  ASSERT_TRUE(store.SaveSessionImage("frame1.png", "one", &error)) << error;
  ASSERT_TRUE(store.SaveSessionImage("frame2.png", "two", &error)) << error;
  const auto id =
      store.Activate(Calibration(0.1, "pass"), "%YAML:1.0\n", &error, {"frame1.png", "frame2.png"});
  ASSERT_TRUE(id) << error;
  const std::string folder = store.CalibrationFolder(*id);
  EXPECT_EQ(folder, dir_ + "/history/" + *id);
  EXPECT_EQ(ReadAll(folder + "/session_images/frame1.png"), "one");
  EXPECT_EQ(ReadAll(dir_ + "/active/session_images/frame2.png"), "two");
  ASSERT_TRUE(store.ClearSession(&error)) << error;
  EXPECT_EQ(ReadAll(folder + "/session_images/frame1.png"), "one");
  // A missing image fails the activation, naming it; the active calibration stays.
  EXPECT_FALSE(store.Activate(Calibration(0.2, "pass"), "%YAML:1.0\n", &error, {"frame9.png"}));
  EXPECT_EQ(error,
            "Activate: session image 'frame9.png': no such file in " + dir_ + "/session_images");
  EXPECT_FALSE(store.Activate(Calibration(0.2, "pass"), "%YAML:1.0\n", &error, {"../x"}));
  EXPECT_EQ(store.ActiveId(&error), id);
  EXPECT_EQ(store.History().size(), 1u);
}

TEST_F(StateStoreTest, SessionResumesAfterReopen) {
  json session = Session(0);
  for (int round = 0; round < 3; ++round) {
    StateStore store = OpenOrDie();
    std::string error;
    std::optional<json> loaded = store.LoadSession(&error);
    ASSERT_EQ(error, "");
    if (round == 0) {
      EXPECT_EQ(loaded, std::nullopt);
    } else {
      ASSERT_TRUE(loaded);
      EXPECT_EQ(*loaded, session);
      EXPECT_EQ((*loaded)["views"].size(), static_cast<size_t>(round));
    }
    session["views"].push_back(Session(round + 1)["views"][round]);
    ASSERT_TRUE(store.SaveSession(session, &error)) << error;
  }
}

TEST_F(StateStoreTest, CorruptSessionIsMovedAsideWithTheError) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 123)};
  StateStore store = OpenOrDie(clock.Options());
  const std::string path = store.SessionPath();
  const std::string broken = R"({"views": [{"image": "f1.png"}, {"ima)";
  WriteRaw(path, broken);

  std::string error;
  EXPECT_EQ(store.LoadSession(&error), std::nullopt);
  const std::string aside = path + ".corrupt-20261213T181500.123Z";
  EXPECT_THAT(error, HasSubstr("'" + path + "' is not valid JSON"));
  EXPECT_THAT(error, HasSubstr("parse_error"));
  EXPECT_THAT(error, HasSubstr("moved aside to '" + aside + "'"));
  EXPECT_FALSE(fs::exists(path));
  EXPECT_EQ(ReadAll(aside), broken);  // nothing lost

  // The next load finds no session; a second corrupt file in the same millisecond gets its own
  // name instead of replacing the first.
  EXPECT_EQ(store.LoadSession(&error), std::nullopt);
  EXPECT_EQ(error, "");
  WriteRaw(path, "");
  EXPECT_EQ(store.LoadSession(&error), std::nullopt);
  EXPECT_THAT(error, HasSubstr(aside + "-1"));
  EXPECT_EQ(ReadAll(aside), broken);
  EXPECT_EQ(ReadAll(aside + "-1"), "");
}

TEST_F(StateStoreTest, CorruptFileIsNotALeftover) {
  ASSERT_EQ(::mkdir(dir_.c_str(), 0750), 0);
  WriteRaw(dir_ + "/session.json.corrupt-20261213T181500.123Z", "{");
  StateStore store = OpenOrDie();
  EXPECT_THAT(store.recovery().removed, IsEmpty());
  EXPECT_TRUE(fs::exists(dir_ + "/session.json.corrupt-20261213T181500.123Z"));
}

TEST_F(StateStoreTest, CandidateRoundTripAndOutOfRangeNumberIsCorrupt) {
  FakeClock clock{Utc(2026, 1, 2, 3, 4, 5, 6)};
  StateStore store = OpenOrDie(clock.Options());
  std::string error;
  EXPECT_EQ(store.LoadCandidate(&error), std::nullopt);
  EXPECT_EQ(error, "");
  const json candidate = Calibration(0.31, "fail");
  ASSERT_TRUE(store.SaveCandidate(candidate, &error)) << error;
  std::optional<json> loaded = store.LoadCandidate(&error);
  ASSERT_TRUE(loaded) << error;
  EXPECT_EQ(*loaded, candidate);
  // The candidate is independent of the session and of activation.
  EXPECT_EQ(store.LoadSession(&error), std::nullopt);
  EXPECT_EQ(store.LoadActive(&error), std::nullopt);
  EXPECT_EQ(error, "");

  // Valid syntax, but a number nlohmann refuses (out_of_range.406): still "not our JSON".
  WriteRaw(store.CandidatePath(), R"({"rms_px": 1e999})");
  EXPECT_EQ(store.LoadCandidate(&error), std::nullopt);
  EXPECT_THAT(error, HasSubstr(store.CandidatePath()));
  EXPECT_THAT(error, HasSubstr("out_of_range"));
  EXPECT_TRUE(fs::exists(store.CandidatePath() + ".corrupt-20260102T030405.006Z"));

  ASSERT_TRUE(store.SaveCandidate(candidate, &error)) << error;
  ASSERT_TRUE(store.ClearCandidate(&error)) << error;
  EXPECT_EQ(store.LoadCandidate(&error), std::nullopt);
  EXPECT_EQ(error, "");
}

TEST_F(StateStoreTest, NothingActiveYet) {
  StateStore store = OpenOrDie();
  std::string error = "stale";
  EXPECT_EQ(store.LoadActive(&error), std::nullopt);
  EXPECT_EQ(error, "");
  EXPECT_EQ(store.ActiveId(&error), std::nullopt);
  EXPECT_EQ(error, "");
  EXPECT_EQ(store.LoadActiveYaml(&error), std::nullopt);
  EXPECT_EQ(error, "");
  EXPECT_THAT(store.History(), IsEmpty());
  EXPECT_EQ(error, "");
}

TEST_F(StateStoreTest, ActivationKeepsHistoryNewestFirst) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 123)};
  StateStore store = OpenOrDie(clock.Options());
  std::string error;
  const double rms[] = {0.31, 0.22, 0.27};
  const char* verdicts[] = {"pass", "pass", "fail"};
  std::vector<std::string> ids;
  for (int i = 0; i < 3; ++i) {
    std::optional<std::string> id =
        store.Activate(Calibration(rms[i], verdicts[i]), Yaml(1200 + i), &error);
    ASSERT_TRUE(id) << error;
    EXPECT_EQ(error, "");
    ids.push_back(*id);
    clock.t += std::chrono::seconds(61);
  }
  EXPECT_EQ(ids[0], "20261213T181500.123Z");
  EXPECT_EQ(ids[1], "20261213T181601.123Z");
  EXPECT_EQ(ids[2], "20261213T181702.123Z");

  const std::vector<ActivationRecord> history = store.History();
  EXPECT_EQ(error, "");
  ASSERT_EQ(history.size(), 3u);
  EXPECT_EQ(store.HistorySize(), 3u);
  for (int i = 0; i < 3; ++i) {
    const ActivationRecord& e = history[i];
    const int k = 2 - i;  // newest first
    EXPECT_EQ(e.id, ids[k]);
    ASSERT_TRUE(e.rms_px);
    EXPECT_EQ(*e.rms_px, rms[k]);
    EXPECT_EQ(e.verdict, verdicts[k]);
    EXPECT_EQ(e.active, i == 0) << e.id;
  }
  EXPECT_EQ(history[2].activated_at, "2026-12-13T18:15:00.123Z");

  std::optional<json> active = store.LoadActive(&error);
  ASSERT_TRUE(active) << error;
  json expected = Calibration(0.27, "fail");
  expected["id"] = ids[2];
  expected["activated_at"] = "2026-12-13T18:17:02.123Z";
  EXPECT_EQ(*active, expected);
  // Readers outside the daemon go through the symlink.
  EXPECT_EQ(json::parse(ReadAll(store.ActiveJsonPath())), expected);
  EXPECT_EQ(fs::read_symlink(dir_ + "/active").string(), "history/" + ids[2]);
  EXPECT_EQ(ReadAll(store.ActiveYamlPath()),
            Yaml(1202) + "# calibd calibration id: " + ids[2] + "\n");
  // Earlier folders are untouched.
  EXPECT_EQ(json::parse(ReadAll(store.CalibrationJsonPath(ids[0])))["rms_px"], 0.31);
  EXPECT_EQ(ReadAll(dir_ + "/history/" + ids[0] + "/complete"), ids[0] + "\n");
  EXPECT_THAT(Temporaries(dir_), IsEmpty());
  EXPECT_EQ(Names(dir_), (std::vector<std::string>{"active", "history", "lock"}));
}

TEST_F(StateStoreTest, StoredYamlStillReadsWithOpenCv) {
  StateStore store = OpenOrDie();
  std::string error;
  ASSERT_TRUE(store.Activate(Calibration(0.2, "pass"), Yaml(1234.5), &error)) << error;
  std::optional<std::string> yaml = store.LoadActiveYaml(&error);
  ASSERT_TRUE(yaml) << error;
  cv::FileStorage fs(*yaml, cv::FileStorage::READ | cv::FileStorage::MEMORY);
  ASSERT_TRUE(fs.isOpened());
  cv::Mat k;
  fs["camera_matrix"] >> k;
  ASSERT_EQ(k.rows, 3);
  EXPECT_EQ(k.at<double>(0, 0), 1234.5);
  cv::FileStorage from_file(store.ActiveYamlPath(), cv::FileStorage::READ);
  ASSERT_TRUE(from_file.isOpened());
  cv::Mat d;
  from_file["distortion_coefficients"] >> d;
  EXPECT_EQ(d.cols, 5);
}

TEST_F(StateStoreTest, IdsStayUniqueAndOrderedWhenTheClockStallsOrStepsBack) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 123)};
  StateStore store = OpenOrDie(clock.Options());
  std::string error;
  std::vector<std::string> ids;
  for (int i = 0; i < 12; ++i) {  // all in one millisecond
    std::optional<std::string> id = store.Activate(Calibration(i, "pass"), Yaml(i + 1), &error);
    ASSERT_TRUE(id) << error;
    ids.push_back(*id);
  }
  EXPECT_EQ(ids[0], "20261213T181500.123Z");
  EXPECT_EQ(ids[1], "20261213T181500.123Z-1");
  EXPECT_EQ(ids[11], "20261213T181500.123Z-11");
  clock.t -= std::chrono::hours(1);  // an NTP step back
  std::optional<std::string> after_step = store.Activate(Calibration(99, "pass"), Yaml(7), &error);
  ASSERT_TRUE(after_step) << error;
  EXPECT_EQ(*after_step, "20261213T181500.123Z-12");
  std::optional<json> active = store.LoadActive(&error);
  ASSERT_TRUE(active) << error;
  EXPECT_EQ((*active)["activated_at"], "2026-12-13T17:15:00.123Z");  // the real clock

  const std::vector<ActivationRecord> history = store.History();
  ASSERT_EQ(history.size(), 13u);
  EXPECT_EQ(history[0].id, *after_step);
  EXPECT_TRUE(history[0].active);
  EXPECT_EQ(history[1].id, ids[11]);  // "-11" after "-2" (numeric, not text, order)
  EXPECT_EQ(history[2].id, ids[10]);
  EXPECT_EQ(history[12].id, ids[0]);
}

TEST_F(StateStoreTest, ActivateReplacesAStaleIdAndRejectsBadInput) {
  StateStore store = OpenOrDie();
  std::string error;
  json with_id = Calibration(0.2, "pass");
  with_id["id"] = "something-old";
  std::optional<std::string> id = store.Activate(with_id, Yaml(1), &error);
  ASSERT_TRUE(id) << error;
  EXPECT_EQ((*store.LoadActive(&error))["id"], *id);

  EXPECT_EQ(store.Activate(json::array({1, 2}), Yaml(1), &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("must be a JSON object, got array"));
  EXPECT_EQ(store.Activate(Calibration(0.1, "pass"), "", &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("YAML text is empty"));
  EXPECT_EQ(store.History().size(), 1u);
  EXPECT_EQ(*store.ActiveId(&error), *id);
}

TEST_F(StateStoreTest, LoadActiveAfterReopening) {
  std::string id;
  json expected;
  {
    StateStore store = OpenOrDie();
    std::string error;
    ASSERT_TRUE(store.Activate(Calibration(0.4, "pass"), Yaml(1), &error)) << error;
    std::optional<std::string> second = store.Activate(Calibration(0.3, "pass"), Yaml(2), &error);
    ASSERT_TRUE(second) << error;
    id = *second;
    expected = *store.LoadActive(&error);
  }
  StateStore store = OpenOrDie();
  EXPECT_THAT(store.recovery().removed, IsEmpty());
  EXPECT_EQ(store.recovery().rolled_forward, "");
  std::string error;
  std::optional<json> active = store.LoadActive(&error);
  ASSERT_TRUE(active) << error;
  EXPECT_EQ(*active, expected);
  EXPECT_EQ((*active)["id"], id);
  EXPECT_EQ(store.History().size(), 2u);
}

TEST_F(StateStoreTest, LoadCalibrationByIdAndBadIds) {
  StateStore store = OpenOrDie();
  std::string error;
  std::optional<std::string> id = store.Activate(Calibration(0.4, "pass"), Yaml(1), &error);
  ASSERT_TRUE(id) << error;
  std::optional<json> j = store.LoadCalibration(*id, &error);
  ASSERT_TRUE(j) << error;
  EXPECT_EQ((*j)["rms_px"], 0.4);
  EXPECT_EQ(store.LoadCalibration("../../etc/passwd", &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("'../../etc/passwd' is not a calibration id"));
  EXPECT_EQ(store.LoadCalibration("20001213T181500.123Z", &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr(dir_ + "/history/20001213T181500.123Z"));
}

TEST_F(StateStoreTest, AnEntryDamagedWhileOpenIsSetAsideAtTheNextOpen) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 0)};
  std::optional<StateStore> store(OpenOrDie(clock.Options()));
  std::string error;
  std::vector<std::string> ids;
  for (int i = 0; i < 3; ++i) {
    ids.push_back(*store->Activate(Calibration(0.1 * (i + 1), "pass"), Yaml(i + 1), &error));
    clock.t += std::chrono::seconds(1);
  }
  const std::string broken = store->CalibrationJsonPath(ids[1]);  // a disk fault, say
  WriteRaw(broken, "{\"id\": ");
  // History() reads no file: it still lists the entry, from the index.
  EXPECT_EQ(store->History().size(), 3u);
  store.reset();
  store.emplace(OpenOrDie(clock.Options()));
  ASSERT_EQ(store->recovery().set_aside.size(), 1u);
  EXPECT_THAT(store->recovery().set_aside[0], HasSubstr("'" + broken + "' is not valid JSON"));
  EXPECT_THAT(store->recovery().set_aside[0],
              HasSubstr("set aside to '" + dir_ + "/history/" + ids[1] + ".damaged-"));
  EXPECT_EQ(store->recovery().damaged_active, "");  // not the active one
  const std::vector<ActivationRecord> history = store->History();
  ASSERT_EQ(history.size(), 2u);
  EXPECT_EQ(history[0].id, ids[2]);
  EXPECT_EQ(history[1].id, ids[0]);
  EXPECT_EQ(store->HistorySize(), 2u);
  // Never deleted.
  const std::vector<std::string> aside = NamesStartingWith(dir_ + "/history", ids[1] + ".damaged-");
  ASSERT_EQ(aside.size(), 1u);
  EXPECT_EQ(ReadAll(dir_ + "/history/" + aside[0] + "/calibration.json"), "{\"id\": ");
}

TEST_F(StateStoreTest, OpenOnAFileNamesIt) {
  WriteRaw(dir_, "not a folder");
  std::string error;
  EXPECT_EQ(StateStore::Open(dir_, &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("'" + dir_ + "' exists but is not a directory"));

  // Below a file: mkdir fails with ENOTDIR.
  error.clear();
  EXPECT_EQ(StateStore::Open(dir_ + "/sub", &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("'" + dir_ + "/sub'"));
  EXPECT_THAT(error, HasSubstr(std::strerror(ENOTDIR)));
}

TEST_F(StateStoreTest, OpenWhereNothingCanBeCreatedNamesThePath) {
  // /proc refuses new entries even to root.
  std::string error;
  EXPECT_EQ(StateStore::Open("/proc/calibd_state_store_test/state", &error), std::nullopt);
  EXPECT_THAT(error,
              HasSubstr("cannot create the state directory '/proc/calibd_state_store_test'"));
  EXPECT_THAT(error, HasSubstr(": "));
  EXPECT_EQ(StateStore::Open("", &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("empty path"));
}

TEST_F(StateStoreTest, UnwritableDirIsRefused) {
  if (::geteuid() == 0) {
    GTEST_SKIP() << "running as root: chmod 0500 does not stop root's writes (the directory-in-"
                    "the-way and RLIMIT_FSIZE tests cover write failures as root)";
  }
  ASSERT_EQ(::mkdir(dir_.c_str(), 0700), 0);
  ASSERT_EQ(::chmod(dir_.c_str(), 0500), 0);
  std::string error;
  EXPECT_EQ(StateStore::Open(dir_, &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("'" + dir_ + "' is not writable: " + std::strerror(EACCES)));

  // Made unwritable while open: saving fails and names the file.
  ASSERT_EQ(::chmod(dir_.c_str(), 0700), 0);
  StateStore store = OpenOrDie();
  ASSERT_EQ(::chmod(dir_.c_str(), 0500), 0);
  EXPECT_FALSE(store.SaveSession({{"views", 1}}, &error));
  EXPECT_THAT(error, HasSubstr(dir_ + "/.session.json.tmp-"));
  EXPECT_THAT(error, HasSubstr(std::strerror(EACCES)));
}

TEST_F(StateStoreTest, HistoryOrActiveOfTheWrongKindIsRefusedAtOpen) {
  ASSERT_EQ(::mkdir(dir_.c_str(), 0750), 0);
  WriteRaw(dir_ + "/history", "");
  std::string error;
  EXPECT_EQ(StateStore::Open(dir_, &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("'" + dir_ + "/history' exists but is not a directory"));

  fs::remove(dir_ + "/history");
  ASSERT_EQ(::mkdir((dir_ + "/active").c_str(), 0750), 0);
  EXPECT_EQ(StateStore::Open(dir_, &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("'" + dir_ + "/active' is not a symlink"));

  fs::remove(dir_ + "/active");
  fs::create_symlink("/etc", dir_ + "/active");
  EXPECT_EQ(StateStore::Open(dir_, &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("links to '/etc', not to history/<id>"));
}

TEST_F(StateStoreTest, SaveOntoADirectoryFailsAndLeavesNoTemporary) {
  // Runs as root too: rename() over a directory fails whatever the permissions.
  StateStore store = OpenOrDie();
  ASSERT_EQ(::mkdir(store.SessionPath().c_str(), 0750), 0);
  std::string error;
  EXPECT_FALSE(store.SaveSession({{"views", json::array()}}, &error));
  EXPECT_THAT(error, HasSubstr("'" + store.SessionPath() + "'"));
  EXPECT_THAT(error, HasSubstr(std::strerror(EISDIR)));
  EXPECT_THAT(Temporaries(dir_), IsEmpty());

  EXPECT_EQ(store.LoadSession(&error), std::nullopt);
  EXPECT_THAT(error, HasSubstr(store.SessionPath()));
  EXPECT_THAT(error, HasSubstr(std::strerror(EISDIR)));
}

TEST_F(StateStoreTest, SwitchFailureRemovesTheNewFolderAndKeepsTheActive) {
  StateStore store = OpenOrDie();
  std::string error;
  std::optional<std::string> first = store.Activate(Calibration(0.3, "pass"), Yaml(1), &error);
  ASSERT_TRUE(first) << error;
  // Something replaced the link with a non-empty folder: rename(symlink, dir) fails (EISDIR).
  ASSERT_TRUE(fs::remove(dir_ + "/active"));
  ASSERT_EQ(::mkdir((dir_ + "/active").c_str(), 0750), 0);
  WriteRaw(dir_ + "/active/x", "");
  EXPECT_EQ(store.Activate(Calibration(0.2, "pass"), Yaml(2), &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("cannot rename the new symlink over '" + dir_ + "/active'"));
  EXPECT_THAT(error, HasSubstr(std::strerror(EISDIR)));
  EXPECT_EQ(Folders(dir_ + "/history"), std::vector<std::string>{*first});
  EXPECT_THAT(Temporaries(dir_), IsEmpty());
}

// RLIMIT_FSIZE makes write() fail with EFBIG part-way through a file, as a full disk would
// (ENOSPC), and it binds root too.
class FileSizeLimit {
 public:
  explicit FileSizeLimit(rlim_t bytes) {
    old_handler_ = ::signal(SIGXFSZ, SIG_IGN);  // else the kernel kills us instead of EFBIG
    ::getrlimit(RLIMIT_FSIZE, &old_);
    rlimit limited = old_;
    limited.rlim_cur = bytes;
    ok_ = ::setrlimit(RLIMIT_FSIZE, &limited) == 0;
  }
  ~FileSizeLimit() {
    ::setrlimit(RLIMIT_FSIZE, &old_);
    ::signal(SIGXFSZ, old_handler_);
  }
  bool ok() const { return ok_; }

 private:
  rlimit old_{};
  sighandler_t old_handler_;
  bool ok_ = false;
};

TEST_F(StateStoreTest, DiskFullDuringActivateKeepsTheOldStateAndNoPartialFiles) {
  StateStore store = OpenOrDie();
  std::string error;
  std::optional<std::string> first = store.Activate(Calibration(0.3, "pass"), Yaml(1), &error);
  ASSERT_TRUE(first) << error;
  const json old_session = Session(3);
  ASSERT_TRUE(store.SaveSession(old_session, &error)) << error;

  json big = Calibration(0.2, "pass");
  big["views"] = json::array();
  for (int i = 0; i < 2000; ++i) {
    big["views"].push_back(
        {{"image", "f.png"}, {"used", false}, {"reason", "no board"}, {"rms_px", i * 0.001}});
  }
  {
    FileSizeLimit limit(16 * 1024);
    ASSERT_TRUE(limit.ok()) << std::strerror(errno);
    EXPECT_EQ(store.Activate(big, Yaml(2), &error), std::nullopt);
    EXPECT_THAT(error, HasSubstr("cannot write '" + dir_ + "/history/"));
    EXPECT_THAT(error, HasSubstr(".calibration.json.tmp-"));
    EXPECT_THAT(error, HasSubstr(std::strerror(EFBIG)));
    EXPECT_FALSE(store.SaveSession(big, &error));
    EXPECT_THAT(error, HasSubstr("cannot write '" + dir_ + "/.session.json.tmp-"));
    EXPECT_THAT(error, HasSubstr(std::strerror(EFBIG)));
  }
  EXPECT_EQ(Folders(dir_ + "/history"), std::vector<std::string>{*first});
  EXPECT_THAT(Temporaries(dir_), IsEmpty());
  EXPECT_EQ(*store.ActiveId(&error), *first);
  EXPECT_EQ(*store.LoadSession(&error), old_session);
  // And it works again once there is room.
  EXPECT_TRUE(store.Activate(big, Yaml(2), &error)) << error;
}

TEST_F(StateStoreTest, NonUtf8StringIsAnErrorNotAThrow) {
  StateStore store = OpenOrDie();
  std::string error;
  EXPECT_FALSE(store.SaveSession({{"image", std::string("f\xff.png")}}, &error));
  EXPECT_THAT(error, HasSubstr("cannot serialize the JSON for '" + store.SessionPath() + "'"));
  EXPECT_FALSE(fs::exists(store.SessionPath()));
  json calibration = Calibration(0.1, "pass");
  calibration["note"] = std::string("\xc3");
  EXPECT_EQ(store.Activate(calibration, Yaml(1), &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("cannot serialize"));
  EXPECT_THAT(Folders(dir_ + "/history"), IsEmpty());
}

TEST_F(StateStoreTest, CrashLeftoversAreCleanedAtOpenAndTheActiveStays) {
  std::string active_id;
  json active_json;
  {
    StateStore store = OpenOrDie();
    std::string error;
    active_id = *store.Activate(Calibration(0.3, "pass"), Yaml(1), &error);
    active_json = *store.LoadActive(&error);
    ASSERT_TRUE(store.SaveSession(Session(3), &error)) << error;
  }
  // What a kill -9 at various instants leaves behind:
  const std::string h = dir_ + "/history/";
  WriteRaw(dir_ + "/.session.json.tmp-4242.json", R"({"views": [1, 2)");          // mid-write
  fs::create_symlink("history/29991213T181500.123Z", dir_ + "/active.tmp-4243");  // pre-rename
  // A newer activation killed before its marker, with a temporary inside.
  fs::create_directory(h + "29991213T181500.123Z");
  WriteRaw(h + "29991213T181500.123Z/calibration.json", R"({"id": "29991213T181500.123Z"})");
  WriteRaw(h + "29991213T181500.123Z/.calibration.yaml.tmp-4243.yaml", "%YAML:1.0\n");
  // An older one killed just after mkdir.
  fs::create_directory(h + "20001213T181500.123Z");
  // Not ours: a folder whose name is no id is never touched.
  fs::create_directory(h + "notes");
  WriteRaw(h + "notes/readme.txt", "keep me");

  StateStore store = OpenOrDie();
  EXPECT_EQ(store.HistorySize(), 1u);  // neither unfinished folder, nor "notes"
  EXPECT_THAT(store.recovery().removed,
              UnorderedElementsAre(dir_ + "/.session.json.tmp-4242.json", dir_ + "/active.tmp-4243",
                                   h + "29991213T181500.123Z", h + "20001213T181500.123Z"));
  EXPECT_EQ(store.recovery().rolled_forward, "");
  EXPECT_EQ(Folders(dir_ + "/history"), (std::vector<std::string>{active_id, "notes"}));
  EXPECT_EQ(ReadAll(h + "notes/readme.txt"), "keep me");
  EXPECT_THAT(Temporaries(dir_), IsEmpty());
  std::string error;
  std::optional<json> active = store.LoadActive(&error);
  ASSERT_TRUE(active) << error;
  EXPECT_EQ(*active, active_json);
  EXPECT_EQ(*store.LoadSession(&error), Session(3));
  const std::vector<ActivationRecord> history = store.History();
  ASSERT_EQ(history.size(), 1u);
  EXPECT_TRUE(history[0].active);
}

TEST_F(StateStoreTest, ActivationKilledAfterItsMarkerIsFinishedAtOpen) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 0)};
  std::string first;
  {
    StateStore store = OpenOrDie(clock.Options());
    std::string error;
    first = *store.Activate(Calibration(0.3, "pass"), Yaml(1), &error);
  }
  // A complete folder, newer than the active one, that `active` does not name yet.
  const std::string id = "20261213T181501.000Z";
  const std::string folder = dir_ + "/history/" + id;
  fs::create_directory(folder);
  json j = Calibration(0.2, "pass");
  j["id"] = id;
  j["activated_at"] = "2026-12-13T18:15:01.000Z";
  WriteRaw(folder + "/calibration.json", j.dump(2));
  WriteRaw(folder + "/calibration.yaml", Yaml(2) + "# calibd calibration id: " + id + "\n");
  WriteRaw(folder + "/complete", id + "\n");

  std::optional<StateStore> store(OpenOrDie(clock.Options()));
  EXPECT_EQ(store->recovery().rolled_forward, id);
  std::string error;
  EXPECT_EQ(*store->ActiveId(&error), id);
  EXPECT_EQ(*store->LoadActive(&error), j);
  const std::vector<ActivationRecord> history = store->History();
  ASSERT_EQ(history.size(), 2u);
  EXPECT_EQ(history[0].id, id);
  EXPECT_TRUE(history[0].active);
  EXPECT_EQ(history[1].id, first);
  EXPECT_FALSE(history[1].active);
  // An older complete folder is just history: nothing to roll forward.
  store.reset();
  store.emplace(OpenOrDie(clock.Options()));
  EXPECT_EQ(store->recovery().rolled_forward, "");
  EXPECT_THAT(store->recovery().removed, IsEmpty());
}

TEST_F(StateStoreTest, ASecondOpenIsRefusedWhileTheFirstLives) {
  std::optional<StateStore> first;
  {
    std::string error;
    first = StateStore::Open(dir_, &error);
    ASSERT_TRUE(first) << error;
  }
  StateStore moved = std::move(*first);  // the lock moves with the store
  first.reset();
  std::string error;
  EXPECT_EQ(StateStore::Open(dir_, &error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("'" + dir_ + "' is in use by another calibd (pid " +
                               std::to_string(::getpid()) + ", lock '" + dir_ + "/lock')"));
  { StateStore gone = std::move(moved); }
  std::optional<StateStore> again = StateStore::Open(dir_, &error);
  EXPECT_TRUE(again) << error;
}

// ---------------------------------------------------------------------------------------
// Every file is input: wrong types, wrong shapes, sizes, kinds of file.

TEST_F(StateStoreTest, WrongTypedFilesAreSetAsideNamingTheFileAndTheField) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 123)};
  StateStore store = OpenOrDie(clock.Options());
  json bad_rms = Calibration(0.2, "pass");
  bad_rms["rms_px"] = "bad";
  json bad_board = Calibration(0.2, "pass");
  bad_board["board"]["cols"] = 1e300;
  json bad_corner = Session(2);
  bad_corner["views"][1]["corners_px"][5] = {1.0};
  json outside = Session(1);
  outside["views"][0]["corners_px"][0] = {1e300, 5.0};
  json negative_id = Session(1);
  negative_id["views"][0]["frame_id"] = -4;
  struct Case {
    std::string path;
    std::string content;
    std::string field;
    std::function<bool(std::string*)> load;
  };
  auto candidate = [&](std::string* e) { return store.LoadCandidate(e).has_value(); };
  auto session = [&](std::string* e) { return store.LoadSession(e).has_value(); };
  auto trend = [&](std::string* e) { return store.LoadVerificationTrend(e).has_value(); };
  const std::string c = store.CandidatePath(), s = store.SessionPath(),
                    t = store.VerificationTrendPath();
  const std::vector<Case> cases = {
      {c, R"({"rms_px":"bad"})", "is not a calibration: schema: missing", candidate},
      {c, bad_rms.dump(), "is not a calibration: rms_px: expected a number, got \"bad\"",
       candidate},
      {c, "[1,2,3]", "is not a calibration: document: expected a JSON object", candidate},
      {c, bad_board.dump(), "board.cols: expected an integer, got 1e+300", candidate},
      {s, "[1,2,3]", "is not a capture session: expected a JSON object, got an array of 3",
       session},
      {s, "5", "is not a capture session: expected a JSON object, got 5", session},
      {s, bad_corner.dump(), "views[1].corners_px[5]: expected [u, v]", session},
      {s, outside.dump(), "views[0].corners_px[0]: outside the 1624x1234 image", session},
      {s, negative_id.dump(), "views[0].frame_id: expected an integer >= 0, got -4", session},
      {t, R"({"verifications":[5]})", "is not a verification trend: schema: must be", trend},
      {t, R"({"schema":"calibd.verification_trend/1","verifications":[5]})",
       "verifications[0]: expected an object, got 5", trend},
      {t, R"({"schema":"calibd.verification_trend/1","verifications":{}})",
       "verifications: expected an array, got an object of 0 keys", trend},
      {t, R"({"schema":"calibd.verification_trend/1","verifications":[{"residual_ratio":"x"}]})",
       "verifications[0].residual_ratio: expected a number, got \"x\"", trend},
  };
  for (const Case& k : cases) {
    SCOPED_TRACE(k.content.substr(0, 100));
    WriteRaw(k.path, k.content);
    std::string error;
    EXPECT_FALSE(k.load(&error));
    EXPECT_THAT(error, HasSubstr("'" + k.path + "' "));
    EXPECT_THAT(error, HasSubstr(k.field));
    const std::string aside = k.path + ".corrupt-20261213T181500.123Z";
    EXPECT_THAT(error, HasSubstr("moved aside to '" + aside));
    EXPECT_FALSE(fs::exists(k.path));
    // Set aside, never deleted; the next load finds none and says nothing.
    const std::vector<std::string> kept =
        NamesStartingWith(dir_, fs::path(k.path).filename().string() + ".corrupt-");
    ASSERT_EQ(kept.size(), 1u);
    EXPECT_EQ(ReadAll(dir_ + "/" + kept[0]), k.content);
    fs::remove(dir_ + "/" + kept[0]);
    EXPECT_FALSE(k.load(&error));
    EXPECT_EQ(error, "");
  }
}

TEST_F(StateStoreTest, ValidTrendIsReadWithItsKnownFieldsOnly) {
  StateStore store = OpenOrDie();
  WriteRaw(store.VerificationTrendPath(),
           R"({"schema":"calibd.verification_trend/1","verifications":[)"
           R"({"verdict":"ok","verified_at":"2026-12-13T18:15:00.000Z","views":5,)"
           R"("residual_rms_px":0.2,"residuals":{"rms_px":"not read"}},{"verdict":null}]})");
  std::string error;
  const std::optional<std::vector<json>> trend = store.LoadVerificationTrend(&error);
  ASSERT_TRUE(trend) << error;
  ASSERT_EQ(trend->size(), 2u);
  EXPECT_EQ((*trend)[0], (json{{"verdict", "ok"},
                               {"verified_at", "2026-12-13T18:15:00.000Z"},
                               {"views", 5},
                               {"residual_rms_px", 0.2}}));
  EXPECT_EQ((*trend)[1], (json{{"verdict", nullptr}}));
}

TEST_F(StateStoreTest, FilesOverTheirLimitAreSetAsideNamingSizeAndLimit) {
  FakeClock clock{Utc(2026, 1, 2, 3, 4, 5, 6)};
  StateStore store = OpenOrDie(clock.Options());
  // Sparse: the size is what counts, and the store must not read it all to find out.
  struct Case {
    std::string path;
    size_t limit;
    std::function<bool(std::string*)> load;
  };
  const std::vector<Case> cases = {
      {store.CandidatePath(), kMaxCandidateBytes,
       [&](std::string* e) { return store.LoadCandidate(e).has_value(); }},
      {store.SessionPath(), kMaxSessionBytes,
       [&](std::string* e) { return store.LoadSession(e).has_value(); }},
      {store.VerificationTrendPath(), kMaxVerificationTrendBytes,
       [&](std::string* e) { return store.LoadVerificationTrend(e).has_value(); }},
  };
  for (const Case& k : cases) {
    SCOPED_TRACE(k.path);
    WriteRaw(k.path, "{");
    fs::resize_file(k.path, k.limit + 1);
    std::string error;
    EXPECT_FALSE(k.load(&error));
    EXPECT_THAT(error,
                HasSubstr("'" + k.path + "' is " + std::to_string(k.limit + 1) +
                          " bytes, over the limit of " + std::to_string(k.limit) + " bytes"));
    EXPECT_THAT(error, HasSubstr("moved aside to '" + k.path + ".corrupt-20260102T030405.006Z'"));
    EXPECT_EQ(fs::file_size(k.path + ".corrupt-20260102T030405.006Z"), k.limit + 1);
  }
  // The writers refuse what the readers would set aside.
  std::string error;
  EXPECT_FALSE(store.SaveSession({{"note", std::string(kMaxSessionBytes, 'x')}}, &error));
  EXPECT_THAT(error, HasSubstr("over the limit of " + std::to_string(kMaxSessionBytes)));
  EXPECT_FALSE(fs::exists(store.SessionPath()));
}

TEST_F(StateStoreTest, AFifoOrDirectoryInPlaceOfAFileIsAnErrorNotAHang) {
  StateStore store = OpenOrDie();
  ASSERT_EQ(::mkfifo(store.CandidatePath().c_str(), 0600), 0) << std::strerror(errno);
  std::string error;
  EXPECT_EQ(store.LoadCandidate(&error), std::nullopt);  // O_NONBLOCK: returns at once
  EXPECT_EQ(error, "cannot read '" + store.CandidatePath() + "': not a regular file");
  EXPECT_TRUE(fs::is_fifo(store.CandidatePath()));  // not ours to move
}

TEST_F(StateStoreTest, ErrorsEscapeAndCutTheFilesBytes) {
  StateStore store = OpenOrDie();
  const std::string garbage = "\x01\x02\xff\xfe{\"a\": \"" + std::string(10000, 'z');
  WriteRaw(store.CandidatePath(), garbage);
  std::string error;
  EXPECT_EQ(store.LoadCandidate(&error), std::nullopt);
  EXPECT_LT(error.size(), 700u) << error;
  for (char ch : error) EXPECT_TRUE(ch >= 0x20 && ch < 0x7f) << "byte " << int(ch) << ": " << error;
  // A wrong-typed value is quoted, cut, never copied whole.
  json big = Calibration(0.2, "pass");
  big["method"] = std::string(5000, 'm') + "\xc3\xa9";
  WriteRaw(store.CandidatePath(), big.dump());
  big["method"] = 5;
  big["verdict"] = std::string(3000, 'v');
  big["rms_px"] = big["verdict"];
  WriteRaw(store.CandidatePath(), big.dump());
  EXPECT_EQ(store.LoadCandidate(&error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("method: expected a string, got 5"));
  WriteRaw(store.CandidatePath(), json({{"schema", std::string(3000, 's')}}).dump());
  EXPECT_EQ(store.LoadCandidate(&error), std::nullopt);
  EXPECT_THAT(error, HasSubstr("... (3000 bytes)"));
  EXPECT_LT(error.size(), 400u) << error;
}

TEST_F(StateStoreTest, WritersRefuseDocumentsTheReadersWouldSetAside) {
  StateStore store = OpenOrDie();
  std::string error;
  EXPECT_FALSE(store.SaveCandidate({{"rms_px", 0.1}}, &error));
  EXPECT_THAT(error, HasSubstr("not a calibration: schema: missing"));
  EXPECT_FALSE(fs::exists(store.CandidatePath()));
  json bad = Calibration(0.1, "pass");
  bad["intrinsics"]["fx"] = "1200";
  EXPECT_EQ(store.Activate(bad, Yaml(1), &error), std::nullopt);
  EXPECT_EQ(error, "Activate: not a calibration: intrinsics.fx: expected a number, got \"1200\"");
  EXPECT_THAT(Folders(dir_ + "/history"), IsEmpty());
}

// ---------------------------------------------------------------------------------------
// A damaged active calibration is replaced by the newest intact one.

TEST_F(StateStoreTest, DamagedActiveIsReplacedByTheNewestIntactOneAtOpen) {
  struct Damage {
    std::string name;
    std::function<void(const std::string& folder)> apply;
  };
  const std::vector<Damage> damages = {
      {"truncated JSON",
       [](const std::string& f) { fs::resize_file(f + "/calibration.json", 64); }},
      {"garbage JSON", [](const std::string& f) { WriteRaw(f + "/calibration.json", "\x7f\x80"); }},
      {"string rms_px",
       [](const std::string& f) {
         json j = json::parse(ReadAll(f + "/calibration.json"));
         j["rms_px"] = "0.2";
         WriteRaw(f + "/calibration.json", j.dump());
       }},
      {"marker removed", [](const std::string& f) { fs::remove(f + "/complete"); }},
      {"JSON removed", [](const std::string& f) { fs::remove(f + "/calibration.json"); }},
      {"YAML removed", [](const std::string& f) { fs::remove(f + "/calibration.yaml"); }},
      {"YAML truncated",
       [](const std::string& f) { fs::resize_file(f + "/calibration.yaml", 20); }},
      {"folder removed", [](const std::string& f) { fs::remove_all(f); }},
  };
  for (const Damage& d : damages) {
    SCOPED_TRACE(d.name);
    fs::remove_all(dir_);
    FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 0)};
    std::vector<std::string> ids;
    json second;
    {
      StateStore store = OpenOrDie(clock.Options());
      std::string error;
      for (int i = 0; i < 3; ++i) {
        ids.push_back(*store.Activate(Calibration(0.1 * (i + 1), "pass"), Yaml(i + 1), &error));
        if (i == 1) second = *store.LoadActive(&error);  // the second one's file
        clock.t += std::chrono::seconds(1);
      }
    }
    d.apply(dir_ + "/history/" + ids[2]);
    StateStore store = OpenOrDie(clock.Options());
    EXPECT_EQ(store.recovery().damaged_active, ids[2]);
    EXPECT_EQ(store.recovery().active_now, ids[1]);
    EXPECT_EQ(store.recovery().rolled_forward, "");
    std::string error;
    EXPECT_EQ(store.ActiveId(&error), ids[1]);  // by the same atomic switch as Activate
    ASSERT_TRUE(store.Active());
    EXPECT_EQ(store.Active()->id, ids[1]);
    EXPECT_EQ(store.Active()->rms_px, 0.2);
    EXPECT_EQ(*store.LoadActive(&error), second) << error;
    EXPECT_EQ(ReadAll(store.ActiveYamlPath()),
              Yaml(2) + "# calibd calibration id: " + ids[1] + "\n");
    const std::vector<ActivationRecord> history = store.History();
    ASSERT_EQ(history.size(), 2u);  // intact entries only
    EXPECT_EQ(history[0].id, ids[1]);
    EXPECT_TRUE(history[0].active);
    const bool folder_left = d.name != "folder removed";
    EXPECT_EQ(store.recovery().set_aside.size(), folder_left ? 1u : 0u);
    EXPECT_EQ(NamesStartingWith(dir_ + "/history", ids[2] + ".damaged-").size(),
              folder_left ? 1u : 0u);
    for (const std::string& line : store.recovery().set_aside) {
      EXPECT_THAT(line, HasSubstr(dir_ + "/history/" + ids[2]));
      for (char ch : line) EXPECT_TRUE(ch >= 0x20 && ch < 0x7f) << line;
    }
    // A new activation after the damage is newer than everything, set-aside folders included.
    std::optional<std::string> next = store.Activate(Calibration(0.4, "pass"), Yaml(4), &error);
    ASSERT_TRUE(next) << error;
    EXPECT_EQ(store.History().front().id, *next);
  }
}

TEST_F(StateStoreTest, WithNoIntactCalibrationLeftNothingIsActive) {
  std::string id;
  {
    StateStore store = OpenOrDie();
    std::string error;
    id = *store.Activate(Calibration(0.1, "pass"), Yaml(1), &error);
  }
  WriteRaw(dir_ + "/history/" + id + "/calibration.json", R"({"rms_px": "bad"})");
  StateStore store = OpenOrDie();
  EXPECT_EQ(store.recovery().damaged_active, id);
  EXPECT_EQ(store.recovery().active_now, "");
  std::string error = "stale";
  EXPECT_EQ(store.ActiveId(&error), std::nullopt);
  EXPECT_EQ(error, "");
  EXPECT_FALSE(fs::is_symlink(dir_ + "/active"));
  EXPECT_EQ(store.Active(), nullptr);
  EXPECT_THAT(store.History(), IsEmpty());
  ASSERT_EQ(store.recovery().set_aside.size(), 1u);
  EXPECT_THAT(store.recovery().set_aside[0], HasSubstr("is not a calibration: schema: missing"));
  EXPECT_EQ(NamesStartingWith(dir_ + "/history", id + ".damaged-").size(), 1u);
}

// ---------------------------------------------------------------------------------------
// The history index and the retention.

std::vector<std::string> IndexIds(const std::string& dir) {
  std::vector<std::string> ids;
  const json index = json::parse(ReadAll(dir + "/history/index.json"));
  for (const json& e : index["entries"]) {
    ids.push_back(e["id"].get<std::string>());
  }
  return ids;
}

std::vector<std::string> HistoryIds(const StateStore& store) {
  std::vector<std::string> ids;
  for (const ActivationRecord& r : store.History()) ids.push_back(r.id);
  return ids;
}

TEST_F(StateStoreTest, TheIndexListsTheIntactFoldersAndIsRebuiltWhenMissingOrBad) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 0)};
  std::vector<std::string> ids;
  {
    StateStore store = OpenOrDie(clock.Options());
    std::string error;
    for (int i = 0; i < 4; ++i) {
      ids.insert(ids.begin(), *store.Activate(Calibration(0.1, "pass"), Yaml(i + 1), &error));
      clock.t += std::chrono::seconds(1);
    }
    EXPECT_EQ(IndexIds(dir_), ids);
    EXPECT_EQ(HistoryIds(store), ids);
  }
  const std::string index = dir_ + "/history/index.json";
  const std::vector<std::string> bad = {
      "", "{\"entries\": [", "[1]", R"({"schema":"calibd.history_index/1","entries":[{"id":5}]})",
      R"({"schema":"calibd.history_index/1","entries":{}})"};
  for (const std::string& content : bad) {
    SCOPED_TRACE(content);
    WriteRaw(index, content);
    StateStore store = OpenOrDie(clock.Options());
    EXPECT_THAT(store.recovery().index_rebuilt, HasSubstr("'" + index + "'"));
    EXPECT_THAT(store.recovery().index_rebuilt,
                HasSubstr("moved aside to '" + index + ".corrupt-"));
    EXPECT_EQ(HistoryIds(store), ids);
    EXPECT_EQ(IndexIds(dir_), ids);
    for (const std::string& n : NamesStartingWith(dir_ + "/history", "index.json.corrupt-")) {
      fs::remove(dir_ + "/history/" + n);
    }
  }
  fs::remove(index);
  {
    StateStore store = OpenOrDie(clock.Options());
    EXPECT_EQ(store.recovery().index_rebuilt, "'" + index + "' is missing");
    EXPECT_EQ(IndexIds(dir_), ids);
  }
  // An operator removed an old folder: the index follows, nothing is set aside.
  fs::remove_all(dir_ + "/history/" + ids[3]);
  StateStore store = OpenOrDie(clock.Options());
  EXPECT_EQ(store.recovery().index_rebuilt, "");
  EXPECT_THAT(store.recovery().set_aside, IsEmpty());
  ids.pop_back();
  EXPECT_EQ(HistoryIds(store), ids);
  EXPECT_EQ(IndexIds(dir_), ids);
}

TEST_F(StateStoreTest, OpenReadsOnlyTheFoldersTheIndexDoesNotVouchFor) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 0)};
  std::vector<std::string> ids;
  {
    StateStore store = OpenOrDie(clock.Options());
    std::string error;
    for (int i = 0; i < 3; ++i) {
      ids.push_back(*store.Activate(Calibration(0.1, "pass"), Yaml(i + 1), &error));
      clock.t += std::chrono::seconds(1);
    }
  }
  // Same size, same mtime, other bytes: only a read would notice, and Open does not read it.
  const std::string path = dir_ + "/history/" + ids[0] + "/calibration.json";
  struct stat st;
  ASSERT_EQ(::stat(path.c_str(), &st), 0);
  WriteRaw(path, std::string(static_cast<size_t>(st.st_size), ' '));
  const timespec times[2] = {st.st_atim, st.st_mtim};
  ASSERT_EQ(::utimensat(AT_FDCWD, path.c_str(), times, 0), 0);
  {
    StateStore store = OpenOrDie(clock.Options());
    EXPECT_THAT(store.recovery().set_aside, IsEmpty());
    EXPECT_EQ(store.HistorySize(), 3u);
  }
  // A changed stamp makes Open check the folder again.
  WriteRaw(path, " ");
  StateStore store = OpenOrDie(clock.Options());
  ASSERT_EQ(store.recovery().set_aside.size(), 1u);
  EXPECT_THAT(store.recovery().set_aside[0], HasSubstr("'" + path + "' is not valid JSON"));
  EXPECT_EQ(store.HistorySize(), 2u);
}

TEST_F(StateStoreTest, RetentionKeepsTheNewestAndNeverTheActiveAway) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 0)};
  StateStoreOptions options = clock.Options();
  options.history_keep = 3;
  std::vector<std::string> ids;
  fs::create_directories(dir_ + "/history/notes");  // not ours: never touched
  {
    StateStore store = OpenOrDie(options);
    std::string error;
    for (int i = 0; i < 6; ++i) {
      std::optional<std::string> id = store.Activate(Calibration(0.1, "pass"), Yaml(i + 1), &error);
      ASSERT_TRUE(id) << error;
      EXPECT_EQ(error, "");
      ids.push_back(*id);
      clock.t += std::chrono::seconds(1);
      EXPECT_EQ(store.HistorySize(), std::min<size_t>(i + 1, 3));
      EXPECT_EQ(HistoryIds(store).front(), *id);
      EXPECT_TRUE(store.History().front().active);
    }
    EXPECT_EQ(Folders(dir_ + "/history"),
              (std::vector<std::string>{ids[3], ids[4], ids[5], "notes"}));
    EXPECT_EQ(IndexIds(dir_), (std::vector<std::string>{ids[5], ids[4], ids[3]}));
  }
  // Keeping one keeps the active one only; applied at Open too.
  options.history_keep = 1;
  StateStore store = OpenOrDie(options);
  EXPECT_EQ(store.recovery().pruned, (std::vector<std::string>{ids[4], ids[3]}));
  EXPECT_EQ(Folders(dir_ + "/history"), (std::vector<std::string>{ids[5], "notes"}));
  std::string error;
  EXPECT_EQ(store.ActiveId(&error), ids[5]);
  EXPECT_EQ(IndexIds(dir_), std::vector<std::string>{ids[5]});
}

TEST_F(StateStoreTest, RetentionNeverRemovesDamagedFolders) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 0)};
  StateStoreOptions options = clock.Options();
  options.history_keep = 1;
  std::string first;
  {
    StateStore store = OpenOrDie(options);
    std::string error;
    first = *store.Activate(Calibration(0.1, "pass"), Yaml(1), &error);
  }
  WriteRaw(dir_ + "/history/" + first + "/calibration.yaml", "truncated");
  StateStore store = OpenOrDie(options);
  std::string error;
  clock.t += std::chrono::seconds(1);
  ASSERT_TRUE(store.Activate(Calibration(0.2, "pass"), Yaml(2), &error)) << error;
  clock.t += std::chrono::seconds(1);
  ASSERT_TRUE(store.Activate(Calibration(0.3, "pass"), Yaml(3), &error)) << error;
  EXPECT_EQ(store.HistorySize(), 1u);
  EXPECT_EQ(NamesStartingWith(dir_ + "/history", first + ".damaged-").size(), 1u);
}

TEST_F(StateStoreTest, InvalidOptionsAreRefusedAtOpen) {
  for (int keep : {0, -1, kMaxHistoryKeep + 1}) {
    StateStoreOptions options;
    options.history_keep = keep;
    EXPECT_EQ(options.Validate(),
              std::vector<std::string>{"history_keep = " + std::to_string(keep) +
                                       ": must be in [1, 10000]"});
    std::string error;
    EXPECT_EQ(StateStore::Open(dir_, options, &error), std::nullopt);
    EXPECT_EQ(error, "state store options: history_keep = " + std::to_string(keep) +
                         ": must be in [1, 10000]");
  }
  EXPECT_THAT(StateStoreOptions{}.Validate(), IsEmpty());
  EXPECT_EQ(StateStoreOptions{}.history_keep, 100);
}

}  // namespace
}  // namespace calibd

namespace calibd {
namespace {

TEST_F(StateStoreTest, TheVerificationTrendIsSavedBoundedAndReadBackAsWritten) {
  StateStore store = OpenOrDie();
  std::vector<json> summaries;
  for (size_t i = 0; i < kMaxVerificationTrendEntries + 20; ++i) {
    summaries.push_back({{"verdict", i % 2 ? "pass" : "drift"},
                         {"verified_at", "t" + std::to_string(i)},
                         {"views", 5},
                         {"residual_rms_px", 0.1 * static_cast<double>(i % 7)}});
  }
  std::string error;
  ASSERT_TRUE(store.SaveVerificationTrend(summaries, &error)) << error;
  const std::optional<std::vector<json>> trend = store.LoadVerificationTrend(&error);
  ASSERT_TRUE(trend) << error;
  ASSERT_EQ(trend->size(), kMaxVerificationTrendEntries);  // the newest kept, oldest first
  EXPECT_EQ(trend->front()["verified_at"], "t20");
  EXPECT_EQ(trend->back(), summaries.back());
}

TEST_F(StateStoreTest, ATrendEntryTheReaderWouldRefuseIsNotWritten) {
  StateStore store = OpenOrDie();
  std::string error;
  ASSERT_TRUE(store.SaveVerificationTrend({{{"verdict", "pass"}}}, &error)) << error;
  EXPECT_FALSE(store.SaveVerificationTrend({{{"verdict", "pass"}}, {{"views", "five"}}}, &error));
  EXPECT_NE(error.find("verifications[1].views"), std::string::npos) << error;
  // The earlier file stands.
  const std::optional<std::vector<json>> trend = store.LoadVerificationTrend(&error);
  ASSERT_TRUE(trend) << error;
  EXPECT_EQ(trend->size(), 1u);
}

}  // namespace
}  // namespace calibd
