// StateStore: round trips, resume, corrupt files set aside, activation history, crash
// leftovers cleaned at Open, locking, and write failures that really happen as root
// (a directory in the way, RLIMIT_FSIZE as a full disk). The kill -9 test is
// state_store_crash_test.cpp.
#include "daemon/state_store.h"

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

json Calibration(double rms_px, const std::string& verdict) {
  return {{"schema", "calibd.calibration/1"},
          {"rms_px", rms_px},
          {"verdict", verdict},
          {"camera_matrix", {{1200.5, 0, 812.0}, {0, 1201.25, 617.0}, {0, 0, 1}}},
          {"distortion", {-0.21, 0.05, 0.001, -0.0005, 0.0}}};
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

  const json session = {{"views", {{{"image", "f1.png"}, {"corners", {{1.5, 2.25}, {3, 4}}}}}},
                        {"num_views", 1}};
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
  EXPECT_EQ(store.History(&error).size(), 1u);
}

TEST_F(StateStoreTest, SessionResumesAfterReopen) {
  json session = {{"views", json::array()}};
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
    session["views"].push_back({{"image", "f" + std::to_string(round) + ".png"}});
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
  EXPECT_THAT(store.History(&error), IsEmpty());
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

  const std::vector<ActivationRecord> history = store.History(&error);
  EXPECT_EQ(error, "");
  ASSERT_EQ(history.size(), 3u);
  EXPECT_EQ(store.HistorySize(&error), 3u);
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

  const std::vector<ActivationRecord> history = store.History(&error);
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
  EXPECT_EQ(store.History(&error).size(), 1u);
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
  EXPECT_EQ(store.History(&error).size(), 2u);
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

TEST_F(StateStoreTest, HistoryNamesAnUnreadableEntryAndKeepsTheOthers) {
  FakeClock clock{Utc(2026, 12, 13, 18, 15, 0, 0)};
  StateStore store = OpenOrDie(clock.Options());
  std::string error;
  std::vector<std::string> ids;
  for (int i = 0; i < 3; ++i) {
    ids.push_back(*store.Activate(Calibration(0.1 * (i + 1), "pass"), Yaml(i + 1), &error));
    clock.t += std::chrono::seconds(1);
  }
  const std::string broken = store.CalibrationJsonPath(ids[1]);  // a disk fault, say
  WriteRaw(broken, "{\"id\": ");
  const std::vector<ActivationRecord> history = store.History(&error);
  EXPECT_THAT(error, HasSubstr("'" + broken + "' is not valid JSON"));
  ASSERT_EQ(history.size(), 2u);
  EXPECT_EQ(history[0].id, ids[2]);
  EXPECT_EQ(history[1].id, ids[0]);
  EXPECT_TRUE(fs::exists(broken));  // history is never modified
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
  EXPECT_EQ(Names(dir_ + "/history"), std::vector<std::string>{*first});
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
  const json old_session = {{"views", {1, 2, 3}}};
  ASSERT_TRUE(store.SaveSession(old_session, &error)) << error;

  json big = Calibration(0.2, "pass");
  big["views"] = json::array();
  for (int i = 0; i < 2000; ++i)
    big["views"].push_back({{"image", "f.png"}, {"rms_px", i * 0.001}});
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
  EXPECT_EQ(Names(dir_ + "/history"), std::vector<std::string>{*first});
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
  EXPECT_THAT(Names(dir_ + "/history"), IsEmpty());
}

TEST_F(StateStoreTest, CrashLeftoversAreCleanedAtOpenAndTheActiveStays) {
  std::string active_id;
  json active_json;
  {
    StateStore store = OpenOrDie();
    std::string error;
    active_id = *store.Activate(Calibration(0.3, "pass"), Yaml(1), &error);
    active_json = *store.LoadActive(&error);
    ASSERT_TRUE(store.SaveSession({{"views", 3}}, &error)) << error;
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
  std::string count_error;
  EXPECT_EQ(store.HistorySize(&count_error), 1u);  // neither unfinished folder, nor "notes"
  EXPECT_THAT(store.recovery().removed,
              UnorderedElementsAre(dir_ + "/.session.json.tmp-4242.json", dir_ + "/active.tmp-4243",
                                   h + "29991213T181500.123Z", h + "20001213T181500.123Z"));
  EXPECT_EQ(store.recovery().rolled_forward, "");
  EXPECT_EQ(Names(dir_ + "/history"), (std::vector<std::string>{active_id, "notes"}));
  EXPECT_EQ(ReadAll(h + "notes/readme.txt"), "keep me");
  EXPECT_THAT(Temporaries(dir_), IsEmpty());
  std::string error;
  std::optional<json> active = store.LoadActive(&error);
  ASSERT_TRUE(active) << error;
  EXPECT_EQ(*active, active_json);
  EXPECT_EQ(*store.LoadSession(&error), (json{{"views", 3}}));
  const std::vector<ActivationRecord> history = store.History(&error);
  EXPECT_EQ(error, "");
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
  WriteRaw(folder + "/calibration.yaml", Yaml(2));
  WriteRaw(folder + "/complete", id + "\n");

  std::optional<StateStore> store(OpenOrDie(clock.Options()));
  EXPECT_EQ(store->recovery().rolled_forward, id);
  std::string error;
  EXPECT_EQ(*store->ActiveId(&error), id);
  EXPECT_EQ(*store->LoadActive(&error), j);
  const std::vector<ActivationRecord> history = store->History(&error);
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

}  // namespace
}  // namespace calibd
