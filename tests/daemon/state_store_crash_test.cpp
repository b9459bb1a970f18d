// kill -9 at random instants while a child process saves: after every kill the state
// directory must hold either the old or the new state, never a partial one. Each round forks a
// child that opens the store and loops SaveSession() + Activate() with content of realistic
// size (a calibration JSON of 50-200 KB); the parent lets it finish a random number (0-5) of
// steps, SIGKILLs it after a further random delay, then opens the store itself and checks: the
// active calibration loads, its JSON is exactly one the child wrote completely (the last finished
// one, or the one in flight), its YAML is complete and carries the same id, the session likewise,
// history grew by the finished activations (up to the retention, which runs after every
// activation and so is killed too), the history index lists exactly the intact folders, and
// nothing is left over. The child reports each
// write's begin and end on a pipe, so the test counts how many kills landed inside a write and
// asserts some did.
//
// The delay is uniform in [0, window): window is 30 ms, or 1.25 x the longest write the child
// has reported so far if that is longer. An Activate() is 7 fsyncs; on a loaded machine it
// takes 50-100 ms, and a fixed 0-30 ms would never reach its last steps (marker, switch).
#include "daemon/state_store.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <climits>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "core/capture_scheduler.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

constexpr int kRounds = 40;
constexpr uint32_t kSeed = 20261213;
constexpr int64_t kMinKillWindowUs = 30000;
constexpr int kMaxStepsBeforeDelay = 5;
// Small, so that the retention removes folders in most rounds and kills land inside it.
constexpr int kHistoryKeep = 4;

// Deterministic content for a sequence number, so the parent can tell a complete write from
// anything else by regenerating it.
json CalibrationFor(uint32_t seq) {
  std::mt19937 rng(seq);
  std::uniform_real_distribution<double> residual(-0.5, 0.5);
  const int num_views = 32 + static_cast<int>(seq % 90);  // 50-190 KB as written
  json views = json::array();
  for (int v = 0; v < num_views; ++v) {
    json residuals = json::array();
    for (int i = 0; i < 44; ++i) residuals.push_back(residual(rng));
    views.push_back({{"image", "frame_" + std::to_string(v) + ".png"},
                     {"used", true},
                     {"num_corners", 44},
                     {"rms_px", 0.1 + residual(rng) * 0.1},
                     {"rvec", {residual(rng), residual(rng), residual(rng)}},
                     {"tvec_mm", {residual(rng) * 100, residual(rng) * 100, 600 + residual(rng)}},
                     {"residuals_px", residuals}});
  }
  return {{"schema", "calibd.calibration/1"},
          {"seq", seq},
          {"rms_px", 0.2 + residual(rng) * 0.1},
          {"verdict", seq % 3 == 0 ? "fail" : "pass"},
          {"image_size", {1624, 1234}},
          {"board", {{"cols", 11}, {"rows", 4}, {"square_mm", 30.0}}},
          {"intrinsics", {{"fx", 1200.0}, {"fy", 1200.0}, {"cx", 812.0}, {"cy", 617.0}}},
          {"free_parameters", {"fx", "fy", "cx", "cy"}},
          {"camera_matrix", {{1200 + residual(rng), 0, 812}, {0, 1200, 617}, {0, 0, 1}}},
          {"views", views}};
}

std::string YamlFor(uint32_t seq) {
  std::mt19937 rng(seq ^ 0x9e3779b9u);
  std::string yaml = "%YAML:1.0\n---\nseq: " + std::to_string(seq) +
                     "\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
                     "   data: [ 1200., 0., 812., 0., 1200., 617., 0., 0., 1. ]\n"
                     "per_view_rms_px: [";
  for (int i = 0; i < 25 + static_cast<int>(seq % 90); ++i) {
    yaml += (i ? ", " : " ") + std::to_string(rng() % 100000) + "e-6";
  }
  return yaml + " ]\n";
}

// A capture session as CaptureScheduler::SessionToJson writes it (what LoadSession accepts).
json SessionFor(uint32_t seq) {
  std::mt19937 rng(seq + 7);
  json session = CaptureScheduler(BoardSpec{}, ImageSize{1624, 1234}, CaptureSchedulerOptions{})
                     .SessionToJson();
  for (uint32_t v = 0; v < 5 + seq % 40; ++v) {
    json corners = json::array();
    for (int i = 0; i < 88; ++i) corners.push_back({rng() % 1624, rng() % 1234});
    session["views"].push_back({{"frame_id", v},
                                {"timestamp_s", 0.1 * v},
                                {"image", "frame_" + std::to_string(v) + ".png"},
                                {"corners_px", corners},
                                {"num_frames_averaged", 1},
                                {"averaged_frame_ids", {v}},
                                {"sharpness_per_px", 0.5},
                                {"motion_px_per_frame", 0.1},
                                {"reason", "first view"}});
  }
  session["frames_seen"] = seq;  // the sequence number, for the parent to regenerate it
  return session;
}

// One progress record from the child, written atomically to a pipe (8 bytes < PIPE_BUF).
enum Kind : uint32_t { kReady = 1, kSessionBegin, kSessionEnd, kActivateBegin, kActivateEnd };
struct Record {
  uint32_t kind;
  uint32_t seq;
  int64_t t_us;  // CLOCK_MONOTONIC in the child
};
static_assert(sizeof(Record) <= PIPE_BUF);

int64_t MonotonicUs() {
  timespec ts;
  ::clock_gettime(CLOCK_MONOTONIC, &ts);
  return int64_t{ts.tv_sec} * 1000000 + ts.tv_nsec / 1000;
}

void Report(int fd, Kind kind, uint32_t seq) {
  const Record r{kind, seq, MonotonicUs()};
  while (::write(fd, &r, sizeof r) < 0 && errno == EINTR) {
  }
}

// The child: store calls and _exit only.
[[noreturn]] void Child(const std::string& dir, uint32_t first_seq, int fd) {
  std::string error;
  StateStoreOptions options;
  options.history_keep = kHistoryKeep;
  std::optional<StateStore> store = StateStore::Open(dir, options, &error);
  if (!store) {
    std::fprintf(stderr, "child: %s\n", error.c_str());
    ::_exit(2);
  }
  Report(fd, kReady, 0);
  for (uint32_t seq = first_seq;; ++seq) {
    const json session = SessionFor(seq);
    const json calibration = CalibrationFor(seq);
    const std::string yaml = YamlFor(seq);
    Report(fd, kSessionBegin, seq);
    if (!store->SaveSession(session, &error)) ::_exit(3);
    Report(fd, kSessionEnd, seq);
    Report(fd, kActivateBegin, seq);
    // A warning (retention or index not written) would be a failure here too.
    if (!store->Activate(calibration, yaml, &error) || !error.empty()) ::_exit(4);
    Report(fd, kActivateEnd, seq);
  }
}

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// Activation order of two ids: stamp, then numeric suffix ("-10" after "-9").
std::pair<std::string, long> IdKey(const std::string& id) {
  const size_t dash = id.find('-');
  if (dash == std::string::npos) return {id, 0};
  return {id.substr(0, dash), std::stol(id.substr(dash + 1))};
}

// What a kill left on disk before Open cleans it: temporaries, unfinished folders, or a
// complete folder that `active` does not name yet.
struct Leftovers {
  int temporaries = 0;         // ".*.tmp-*" or "active.tmp-*" in DIR
  int unfinished_folders = 0;  // history/<id> without its marker
  int unswitched_folders = 0;  // complete, newer than the active one
  int total() const { return temporaries + unfinished_folders + unswitched_folders; }
};

bool IsId(const std::string& name) {
  return name.size() >= 20 && name[8] == 'T' && name[15] == '.' && name[19] == 'Z' &&
         name.find(".damaged-") == std::string::npos;
}

Leftovers FindLeftovers(const std::string& dir) {
  Leftovers n;
  for (const std::string& folder : {dir, dir + "/history"}) {
    for (const auto& e : fs::directory_iterator(folder)) {
      if (e.path().filename().string().find(".tmp-") != std::string::npos) ++n.temporaries;
    }
  }
  std::error_code ec;
  const fs::path link = fs::read_symlink(dir + "/active", ec);
  const std::optional<std::pair<std::string, long>> active =
      ec ? std::nullopt : std::optional(IdKey(link.filename().string()));
  for (const auto& e : fs::directory_iterator(dir + "/history")) {
    const std::string id = e.path().filename().string();
    if (!e.is_directory() || !IsId(id)) continue;
    if (!fs::exists(e.path() / "complete")) {
      ++n.unfinished_folders;
    } else if (!active || *active < IdKey(id)) {
      ++n.unswitched_folders;
    }
  }
  return n;
}

// The complete folders in history/, newest first.
std::vector<std::string> CompleteFolders(const std::string& dir) {
  std::vector<std::string> ids;
  for (const auto& e : fs::directory_iterator(dir + "/history")) {
    const std::string id = e.path().filename().string();
    if (e.is_directory() && IsId(id) && fs::exists(e.path() / "complete")) ids.push_back(id);
  }
  std::sort(ids.begin(), ids.end(),
            [](const std::string& a, const std::string& b) { return IdKey(b) < IdKey(a); });
  return ids;
}

// The state a writer is at when killed: the last write of this kind that finished, and the
// one in flight (if the kill landed between its begin and end).
struct Progress {
  std::optional<uint32_t> done;
  std::optional<uint32_t> in_flight;
};

class StateStoreCrashTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/calibd_state_store_crash_XXXXXX";
    ASSERT_NE(::mkdtemp(tmpl), nullptr) << std::strerror(errno);
    root_ = tmpl;
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(root_, ec);
  }
  std::string root_;
};

TEST_F(StateStoreCrashTest, KillNineAtRandomInstantsLeavesOldOrNewState) {
  const std::string dir = root_ + "/state";
  std::mt19937 rng(kSeed);
  std::uniform_int_distribution<int> steps(0, kMaxStepsBeforeDelay);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  int64_t window_us = kMinKillWindowUs;
  int64_t longest_write_us = 0;

  Progress session;
  Progress activation;
  size_t history_size = 0;
  int interrupted = 0, interrupted_session = 0, interrupted_activation = 0;
  int rounds_with_leftovers = 0, rolled_forward = 0, switched_before_kill = 0;
  Leftovers seen;
  uint64_t completed_writes = 0;
  const auto start = std::chrono::steady_clock::now();

  for (int round = 0; round < kRounds; ++round) {
    SCOPED_TRACE("round " + std::to_string(round));
    int fds[2];
    ASSERT_EQ(::pipe2(fds, O_CLOEXEC), 0) << std::strerror(errno);
    const uint32_t first_seq = static_cast<uint32_t>(round) * 100000;
    // The gtest process has no threads, so fork() is safe; the child only calls the store.
    const pid_t pid = ::fork();
    ASSERT_GE(pid, 0) << std::strerror(errno);
    if (pid == 0) {
      ::close(fds[0]);
      Child(dir, first_seq, fds[1]);
    }
    ::close(fds[1]);
    Record ready{};
    ASSERT_EQ(::read(fds[0], &ready, sizeof ready), static_cast<ssize_t>(sizeof ready))
        << "the child died before opening the store";
    ASSERT_EQ(ready.kind, kReady);
    // Records read before the kill are replayed below with the rest.
    std::vector<Record> records;
    for (int k = steps(rng); k > 0; --k) {
      Record r{};
      if (::read(fds[0], &r, sizeof r) != static_cast<ssize_t>(sizeof r)) break;
      records.push_back(r);
    }
    std::this_thread::sleep_for(
        std::chrono::microseconds(static_cast<int64_t>(unit(rng) * window_us)));
    ASSERT_EQ(::kill(pid, SIGKILL), 0) << std::strerror(errno);
    int status = 0;
    ASSERT_EQ(::waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL)
        << "the child exited by itself, status " << status << " (a store call failed)";

    // Replay the child's progress.
    session.in_flight.reset();
    activation.in_flight.reset();
    std::optional<uint32_t> session_begin, activation_begin;
    for (Record r{}; ::read(fds[0], &r, sizeof r) == static_cast<ssize_t>(sizeof r);) {
      records.push_back(r);
    }
    int64_t begin_us = 0;
    for (const Record& r : records) {
      switch (r.kind) {
        case kSessionBegin:
          session_begin = r.seq;
          begin_us = r.t_us;
          break;
        case kSessionEnd:
          session.done = r.seq;
          session_begin.reset();
          ++completed_writes;
          break;
        case kActivateBegin:
          activation_begin = r.seq;
          begin_us = r.t_us;
          break;
        case kActivateEnd:
          activation.done = r.seq;
          activation_begin.reset();
          ++history_size;
          ++completed_writes;
          break;
        default:
          FAIL() << "unknown record " << r.kind;
      }
      if (r.kind == kSessionEnd || r.kind == kActivateEnd) {
        longest_write_us = std::max(longest_write_us, r.t_us - begin_us);
      }
    }
    window_us = std::max(kMinKillWindowUs, longest_write_us * 5 / 4);
    ::close(fds[0]);
    session.in_flight = session_begin;
    activation.in_flight = activation_begin;
    if (session_begin || activation_begin) ++interrupted;
    if (session_begin) ++interrupted_session;
    if (activation_begin) ++interrupted_activation;
    const Leftovers leftovers = FindLeftovers(dir);
    if (leftovers.total() > 0) ++rounds_with_leftovers;
    seen.temporaries += leftovers.temporaries;
    seen.unfinished_folders += leftovers.unfinished_folders;
    seen.unswitched_folders += leftovers.unswitched_folders;

    std::string error;
    StateStoreOptions options;
    options.history_keep = kHistoryKeep;
    std::optional<StateStore> store = StateStore::Open(dir, options, &error);
    ASSERT_TRUE(store) << error;
    if (!store->recovery().rolled_forward.empty()) ++rolled_forward;
    ASSERT_TRUE(store->recovery().set_aside.empty()) << store->recovery().set_aside[0];
    ASSERT_EQ(store->recovery().damaged_active, "");

    // The active calibration: the last finished activation or the one in flight.
    std::optional<json> active = store->LoadActive(&error);
    if (!active) {
      ASSERT_EQ(error, "");
      ASSERT_FALSE(activation.done) << "no active calibration after a finished activation";
    } else {
      const uint32_t seq = (*active)["seq"].get<uint32_t>();
      ASSERT_TRUE(seq == activation.done || seq == activation.in_flight)
          << "active seq " << seq << " is neither the last finished activation nor the one "
          << "in flight";
      if (seq == activation.in_flight) {
        if (store->recovery().rolled_forward.empty()) ++switched_before_kill;
        ++history_size;  // the kill came after its switch (or its marker: rolled forward)
        activation.done = seq;
      }
      const std::string id = (*active)["id"].get<std::string>();
      json content = *active;
      content.erase("id");
      content.erase("activated_at");
      ASSERT_EQ(content, CalibrationFor(seq)) << "active JSON is not what the child wrote";
      const std::string yaml = ReadAll(store->ActiveYamlPath());
      ASSERT_EQ(yaml, YamlFor(seq) + "# calibd calibration id: " + id + "\n");
      std::optional<std::string> yaml_loaded = store->LoadActiveYaml(&error);
      ASSERT_TRUE(yaml_loaded) << error;
      ASSERT_EQ(*yaml_loaded, yaml);
    }

    // The session: likewise.
    std::optional<json> loaded = store->LoadSession(&error);
    ASSERT_EQ(error, "");
    if (!loaded) {
      ASSERT_FALSE(session.done);
    } else {
      const uint32_t seq = (*loaded)["frames_seen"].get<uint32_t>();
      ASSERT_TRUE(seq == session.done || seq == session.in_flight) << "session seq " << seq;
      ASSERT_EQ(*loaded, SessionFor(seq));
      session.done = seq;
    }

    const std::vector<ActivationRecord> history = store->History();
    const size_t kept = std::min<size_t>(history_size, kHistoryKeep);
    ASSERT_EQ(history.size(), kept);
    ASSERT_EQ(store->HistorySize(), kept);
    if (!history.empty()) {
      ASSERT_TRUE(history[0].active);
    }
    ASSERT_EQ(FindLeftovers(dir).total(), 0) << "Open left something behind";
    // The index on disk lists exactly the intact folders, newest first, as History() does.
    std::vector<std::string> indexed, listed;
    const json index = json::parse(ReadAll(dir + "/history/index.json"));
    for (const json& e : index["entries"]) {
      indexed.push_back(e["id"].get<std::string>());
    }
    for (const ActivationRecord& r : history) listed.push_back(r.id);
    ASSERT_EQ(indexed, listed);
    ASSERT_EQ(CompleteFolders(dir), listed);
  }
  const double elapsed_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();

  std::printf(
      "state_store crash test: %d rounds in %.2f s; %llu writes completed; %d kills landed "
      "inside a write (%d in SaveSession, %d in Activate); %d rounds left something for Open "
      "to clean (%d temporaries, %d unfinished folders, %d complete but unswitched = rolled "
      "forward %d); %d kills came after the switch but before Activate returned; longest "
      "write %.1f ms, final kill window %.1f ms; history %zu\n",
      kRounds, elapsed_s, static_cast<unsigned long long>(completed_writes), interrupted,
      interrupted_session, interrupted_activation, rounds_with_leftovers, seen.temporaries,
      seen.unfinished_folders, seen.unswitched_folders, rolled_forward, switched_before_kill,
      longest_write_us / 1000.0, window_us / 1000.0, history_size);
  ::testing::Test::RecordProperty("rounds", kRounds);
  ::testing::Test::RecordProperty("kills_inside_a_write", interrupted);
  ::testing::Test::RecordProperty("rounds_with_leftovers", rounds_with_leftovers);
  // The test only means something if kills really hit the write window.
  EXPECT_GE(interrupted, kRounds / 10);
  EXPECT_GE(rounds_with_leftovers, 1);
  EXPECT_GE(history_size, 1u);  // some activations finished
}

}  // namespace
}  // namespace calibd
