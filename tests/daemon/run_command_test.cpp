// `calibd run` as systemd and an operator drive it, on the bundled replay stream: SIGHUP
// re-reads the configuration and the daemon keeps serving (a broken file changes nothing),
// SIGTERM afterwards still stops it cleanly; and the exit status of each start-up failure is
// the one the unit needs: 78 (configuration error, not restarted) for what only an edit of
// the configuration fixes, 1 (restarted) for what may pass by itself.
//
// Nothing here depends on the machine's speed: every wait is for a condition (a log line, an
// exit, a reply), bounded by a deadline that only limits a failure.
#include <sys/stat.h>
#include <sys/wait.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/daemon/daemon_harness.h"

namespace calibd {
namespace {

using nlohmann::json;
using testing::Call;
using testing::DaemonProcess;
using testing::ExitCode;
using ::testing::HasSubstr;
using ::testing::Not;
using testing::TempDir;
using namespace std::chrono_literals;
namespace fs = std::filesystem;

// Waits until the daemon's log holds `text` (true) or the process exits or `timeout` passes.
bool WaitForLog(DaemonProcess& daemon, const std::string& text, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (daemon.Log().find(text) != std::string::npos) return true;
    if (daemon.HasExited()) return daemon.Log().find(text) != std::string::npos;
    std::this_thread::sleep_for(20ms);
  }
  return false;
}

// How many times `text` occurs in `log`.
size_t Count(const std::string& log, const std::string& text) {
  size_t n = 0;
  for (size_t at = log.find(text); at != std::string::npos; at = log.find(text, at + 1)) ++n;
  return n;
}

class RunCommandSignalTest : public ::testing::Test {
 protected:
  void SetUp() override {
    config_ = testing::ReplayConfig(dir_.path());
    config_path_ = testing::WriteConfig(dir_.path(), config_);
    socket_ = config_["control"]["socket"];
    daemon_ = std::make_unique<DaemonProcess>(config_path_, dir_ / "daemon.log");
    std::string error;
    client_ = daemon_->Connect(socket_, 20s, &error);
    ASSERT_TRUE(client_) << error << "\n" << daemon_->Log();
  }

  // A `status` on a fresh connection answers: the daemon serves new clients.
  void ExpectServing() {
    std::string error;
    auto fresh = daemon_->Connect(socket_, 10s, &error);
    ASSERT_TRUE(fresh) << error << "\n" << daemon_->Log();
    EXPECT_EQ(Call(*fresh, "status")["ok"], true) << daemon_->Log();
    EXPECT_EQ(Call(*client_, "status")["ok"], true) << daemon_->Log();
  }

  // SIGTERM: exit 0, the stop logged, the socket file gone.
  void ExpectCleanStop() {
    client_.reset();
    daemon_->Signal(SIGTERM);
    const auto status = daemon_->Wait(60s);
    ASSERT_TRUE(status.has_value()) << daemon_->Log();
    EXPECT_EQ(ExitCode(status), 0) << daemon_->Log();
    EXPECT_THAT(daemon_->Log(), HasSubstr("received SIGTERM: stopping"));
    EXPECT_THAT(daemon_->Log(), HasSubstr("stopped in"));
    EXPECT_FALSE(fs::exists(socket_)) << "the socket file was left behind";
  }

  TempDir dir_{"run-signal"};
  json config_;
  std::string config_path_;
  std::string socket_;
  std::unique_ptr<DaemonProcess> daemon_;
  std::unique_ptr<ControlClient> client_;
};

// SIGHUP applies log.level and verify.every_s, names every other change as needing a
// restart, and the daemon goes on serving; a second SIGHUP with the same file still names the
// keys that wait for a restart (their running values did not change).
TEST_F(RunCommandSignalTest, SighupReloadsWhatItCanAndKeepsServing) {
  json edited = config_;
  edited["log"]["level"] = "debug";
  edited["verify"] = {{"every_s", 600}};
  edited["camera"]["fps"] = 10;
  edited["board"]["square_mm"] = 25;
  testing::WriteConfig(dir_.path(), edited);
  daemon_->Signal(SIGHUP);
  ASSERT_TRUE(WaitForLog(*daemon_, "SIGHUP: " + config_path_ + " reloaded", 30s)) << daemon_->Log();
  const std::string log = daemon_->Log();
  EXPECT_THAT(log, HasSubstr("received SIGHUP: re-reading the configuration " + config_path_));
  EXPECT_THAT(log, HasSubstr("applied: log.level \"info\" -> \"debug\", verify.every_s 0.0 -> "
                             "600.0; need a restart to apply (the running values stay in "
                             "force): board.square_mm, camera.fps"))
      << log;
  EXPECT_FALSE(daemon_->HasExited()) << log;
  ExpectServing();

  daemon_->Signal(SIGHUP);
  ASSERT_TRUE(WaitForLog(*daemon_,
                         "applied: nothing; need a restart to apply (the running "
                         "values stay in force): board.square_mm, camera.fps",
                         30s))
      << daemon_->Log();
  EXPECT_EQ(Count(daemon_->Log(), "received SIGHUP"), 2u);
  ExpectServing();
  ExpectCleanStop();
}

// A file that is not valid (a bad value, then not JSON at all) changes nothing: the error is
// logged naming the key, the daemon keeps its configuration and serves; fixing the file and
// sending SIGHUP again applies it.
TEST_F(RunCommandSignalTest, SighupWithABrokenConfigKeepsTheRunningOne) {
  json broken = config_;
  broken["log"]["level"] = "loud";
  broken["camera"]["fps"] = 1e-10;
  testing::WriteConfig(dir_.path(), broken);
  daemon_->Signal(SIGHUP);
  ASSERT_TRUE(WaitForLog(*daemon_, "nothing was changed", 30s)) << daemon_->Log();
  std::string log = daemon_->Log();
  EXPECT_THAT(log, HasSubstr("SIGHUP: " + config_path_ +
                             " has 2 problem(s), nothing was "
                             "changed (the running configuration stays in force): "
                             "camera.fps = 1e-10: must be in [0.01, 10000] Hz; log.level = "
                             "\"loud\": must be one of"))
      << log;
  EXPECT_FALSE(daemon_->HasExited()) << log;
  ExpectServing();

  std::ofstream(config_path_) << "{\"camera\": ";
  daemon_->Signal(SIGHUP);
  ASSERT_TRUE(WaitForLog(*daemon_, "has 1 problem(s)", 30s)) << daemon_->Log();
  EXPECT_THAT(daemon_->Log(), HasSubstr("invalid JSON"));
  ExpectServing();

  // The running configuration is the old one: the same file again is "nothing changed".
  testing::WriteConfig(dir_.path(), config_);
  daemon_->Signal(SIGHUP);
  ASSERT_TRUE(WaitForLog(*daemon_, "reloaded, nothing changed", 30s)) << daemon_->Log();
  EXPECT_THAT(daemon_->Log(), Not(HasSubstr("applied:")));
  ExpectServing();
  ExpectCleanStop();
}

// ---------------------------------------------------------------------------------------
// Start-up failures and their exit status.

class RunCommandStartupTest : public ::testing::Test {
 protected:
  // Runs the daemon on `config` to its exit; the exit code (-1: killed or still running
  // after the deadline).
  int Run(const json& config, std::string* log) {
    const std::string path = testing::WriteConfig(dir_.path(), config);
    DaemonProcess daemon(path, dir_ / ("daemon" + std::to_string(++runs_) + ".log"));
    const int code = ExitCode(daemon.Wait(60s));
    *log = daemon.Log();
    return code;
  }

  TempDir dir_{"run-startup"};
  int runs_ = 0;
};

TEST_F(RunCommandStartupTest, SocketInAMissingDirectoryIsAConfigurationError) {
  json config = testing::ReplayConfig(dir_.path());
  const std::string socket = dir_ / "no/such/dir/calibd.sock";
  config["control"]["socket"] = socket;
  std::string log;
  EXPECT_EQ(Run(config, &log), 78) << log;
  EXPECT_THAT(log,
              HasSubstr("control.socket = \"" + socket + "\": its directory '" +
                        (dir_ / "no/such/dir") + "' cannot be used: No such file or directory"));
  EXPECT_THAT(log, HasSubstr("nothing was started"));
  EXPECT_FALSE(fs::exists(dir_ / "state")) << "the state directory was created all the same";
}

TEST_F(RunCommandStartupTest, SocketPathThatIsARegularFileIsAConfigurationError) {
  json config = testing::ReplayConfig(dir_.path());
  const std::string socket = config["control"]["socket"];
  std::ofstream(socket) << "not a socket\n";
  std::string log;
  EXPECT_EQ(Run(config, &log), 78) << log;
  EXPECT_THAT(log, HasSubstr("control.socket = \"" + socket +
                             "\": is a regular file, not a socket; it is left alone"));
  std::ifstream in(socket);
  std::string kept;
  std::getline(in, kept);
  EXPECT_EQ(kept, "not a socket") << "the file in the way was touched";
}

TEST_F(RunCommandStartupTest, StateDirThatIsAFileIsAConfigurationError) {
  json config = testing::ReplayConfig(dir_.path());
  const std::string state = config["state_dir"];
  std::ofstream(state) << "a file\n";
  std::string log;
  EXPECT_EQ(Run(config, &log), 78) << log;
  EXPECT_THAT(log, HasSubstr("state_dir = \"" + state + "\": is a regular file, not a directory"));
  EXPECT_FALSE(fs::exists(config["control"]["socket"].get<std::string>()));

  // Below a file: it cannot be created.
  config["state_dir"] = state + "/cam0";
  EXPECT_EQ(Run(config, &log), 78) << log;
  EXPECT_THAT(log, HasSubstr("state_dir = \"" + state + "/cam0\": cannot be created: '" + state +
                             "' is a regular file, not a directory"));
}

// Every problem with the paths is reported at once, like the configuration's own errors.
TEST_F(RunCommandStartupTest, PathProblemsAreReportedTogether) {
  json config = testing::ReplayConfig(dir_.path());
  std::ofstream(config["state_dir"].get<std::string>()) << "a file\n";
  config["control"]["socket"] = dir_ / "missing/calibd.sock";
  std::string log;
  EXPECT_EQ(Run(config, &log), 78) << log;
  EXPECT_THAT(log, HasSubstr("calibd run: 2 problem(s) in"));
}

// A state directory held by another running daemon may be free at the next try: a runtime
// failure (1), which the unit restarts, not a configuration error.
TEST_F(RunCommandStartupTest, StateDirInUseByAnotherDaemonIsARuntimeFailure) {
  const json first_config = testing::ReplayConfig(dir_.path());
  const std::string first_path = testing::WriteConfig(dir_.path(), first_config);
  DaemonProcess first(first_path, dir_ / "first.log");
  std::string error;
  auto client = first.Connect(first_config["control"]["socket"], 20s, &error);
  ASSERT_TRUE(client) << error << "\n" << first.Log();

  TempDir other("run-startup-second");
  json second = first_config;
  second["control"]["socket"] = other / "calibd.sock";
  const std::string second_path = testing::WriteConfig(other.path(), second);
  DaemonProcess daemon(second_path, other / "daemon.log");
  EXPECT_EQ(ExitCode(daemon.Wait(60s)), 1) << daemon.Log();
  EXPECT_THAT(daemon.Log(), HasSubstr("is in use by another calibd"));
  EXPECT_EQ(Call(*client, "status")["ok"], true) << "the first daemon was disturbed";
}

TEST_F(RunCommandStartupTest, TimeoutIsBounded) {
  const std::string path = testing::WriteConfig(dir_.path(), testing::ReplayConfig(dir_.path()));
  for (const char* timeout : {"1e300", "0", "-5", "inf", "nan"}) {
    DaemonProcess daemon(path, dir_ / "timeout.log", {"--once", "--timeout", timeout});
    EXPECT_EQ(ExitCode(daemon.Wait(30s)), 2) << timeout << "\n" << daemon.Log();
  }
  std::ifstream in(dir_ / "timeout.log");
  std::string first_line;
  std::getline(in, first_line);
  EXPECT_EQ(first_line,
            "calibd run: --timeout 1e300: expected a number of seconds in (0, 1000000]");
}

}  // namespace
}  // namespace calibd
