// The shipped systemd files (systemd/calibd@.service, calibd@.socket, calibd.sysusers),
// checked offline, as systemd itself reads them:
//   - `systemd-analyze verify` on the instance calibd@cam0 must exit 0 and print nothing
//     about our units (a typo'd key or a bad value is only a warning on stderr, exit 0, so
//     the output is what matters);
//   - `systemd-analyze security --offline=true` must rate the instance's exposure <= 2.5;
//   - the lines the daemon depends on are present (Type=notify, the watchdog, exit status 78,
//     the address families Aravis needs, no PrivateUsers=yes, the user, the socket path) and
//     agree with the daemon's own constants and the shipped example config;
//   - `systemd-sysusers` creates the user and group the units name, in a scratch root;
//   - the built `calibd run`, started the way the socket unit starts it (by
//     systemd-socket-activate), takes the passed socket, sends READY, serves, sends STOPPING
//     on SIGTERM and leaves the socket file alone; with a mismatched control.socket it
//     refuses to start, naming both paths.
//
// The units are copied into a scratch folder first, with ExecStart's /usr/bin/calibd replaced
// by the binary just built: verify refuses a unit whose command is not executable. verify and
// security do not look up User=/SocketUser= in the passwd database (they parse, they do not
// start anything), so the tests pass on a machine without a calibd user; the sysusers test
// covers that the user will exist where the units are installed.
//
// A missing systemd-analyze (or one older than --offline, systemd 250) skips with a message.
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <map>
#include <optional>
#include <regex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "daemon/config.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using ::testing::Contains;
using ::testing::HasSubstr;
using ::testing::IsEmpty;

const std::string kSourceDir = CALIBD_SOURCE_DIR;
const std::string kCalibdBinary = std::string(CALIBD_BINARY_DIR) + "/bin/calibd";

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  EXPECT_TRUE(in.good()) << "cannot read " << path;
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

void WriteFile(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  out << text;
  ASSERT_TRUE(out.good()) << "cannot write " << path;
}

std::vector<std::string> Lines(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) {
    if (!line.empty()) lines.push_back(line);
  }
  return lines;
}

std::string ReplaceAll(std::string text, const std::string& from, const std::string& to) {
  for (size_t at = text.find(from); at != std::string::npos; at = text.find(from, at + to.size())) {
    text.replace(at, from.size(), to);
  }
  return text;
}

// ---------------------------------------------------------------------------------------------
// Running a program

struct ProgramResult {
  int exit_status = -1;  // -1 if it did not exit normally
  std::string out;
  std::string err;
};

std::optional<std::string> FindProgram(const std::string& name) {
  const char* path = std::getenv("PATH");
  std::istringstream dirs(path ? path : "/usr/bin:/bin");
  for (std::string dir; std::getline(dirs, dir, ':');) {
    const std::string candidate = (dir.empty() ? "." : dir) + "/" + name;
    if (::access(candidate.c_str(), X_OK) == 0) return candidate;
  }
  return std::nullopt;
}

// Starts argv[0] with stdout and stderr going to files (no pipe that could fill up) and stdin
// from `input_path`; returns its pid, or -1.
pid_t Spawn(const std::vector<std::string>& argv, const std::string& out_path,
            const std::string& err_path, const std::string& input_path = "/dev/null") {
  const pid_t pid = ::fork();
  if (pid < 0) {
    ADD_FAILURE() << "fork: " << std::strerror(errno);
    return -1;
  }
  if (pid == 0) {
    const int in = ::open(input_path.c_str(), O_RDONLY);
    const int out = ::open(out_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    const int err = ::open(err_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (in < 0 || out < 0 || err < 0) ::_exit(126);
    ::dup2(in, 0);
    ::dup2(out, 1);
    ::dup2(err, 2);
    std::vector<char*> args;
    for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
    args.push_back(nullptr);
    // No colours, no pager, no emoji decisions based on a terminal: plain text to parse.
    ::setenv("SYSTEMD_COLORS", "0", 1);
    ::setenv("SYSTEMD_PAGER", "cat", 1);
    ::execv(args[0], args.data());
    ::_exit(127);
  }
  return pid;
}

// The exit status of `pid`, -1 if it did not exit normally.
int Wait(pid_t pid) {
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0) {
    if (errno != EINTR) return -1;
  }
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

// Runs argv[0] to its end; output captured.
ProgramResult RunProgram(const std::vector<std::string>& argv, const std::string& scratch_dir,
                         const std::string& input_path = "/dev/null") {
  ProgramResult result;
  const std::string out_path = scratch_dir + "/program.out";
  const std::string err_path = scratch_dir + "/program.err";
  const pid_t pid = Spawn(argv, out_path, err_path, input_path);
  if (pid < 0) return result;
  result.exit_status = Wait(pid);
  result.out = ReadFile(out_path);
  result.err = ReadFile(err_path);
  return result;
}

// ---------------------------------------------------------------------------------------------
// Reading unit files

// Every KEY=VALUE of a unit file, by section, in order (a key may appear several times).
using UnitFile = std::map<std::string, std::vector<std::pair<std::string, std::string>>>;

UnitFile ParseUnit(const std::string& text) {
  UnitFile unit;
  std::string section;
  std::istringstream in(text);
  std::string pending;
  for (std::string line; std::getline(in, line);) {
    // A trailing backslash continues the line (systemd.syntax(7)).
    if (!line.empty() && line.back() == '\\') {
      pending += line.substr(0, line.size() - 1) + " ";
      continue;
    }
    line = pending + line;
    pending.clear();
    const size_t start = line.find_first_not_of(" \t");
    if (start == std::string::npos || line[start] == '#' || line[start] == ';') continue;
    line = line.substr(start);
    if (line.front() == '[') {
      section = line.substr(1, line.find(']') - 1);
      continue;
    }
    const size_t eq = line.find('=');
    if (eq == std::string::npos) continue;
    auto trim = [](std::string s) {
      const size_t a = s.find_first_not_of(" \t");
      const size_t b = s.find_last_not_of(" \t");
      return a == std::string::npos ? std::string() : s.substr(a, b - a + 1);
    };
    unit[section].emplace_back(trim(line.substr(0, eq)), trim(line.substr(eq + 1)));
  }
  return unit;
}

// All values of `key` in `section`, in order.
std::vector<std::string> Values(const UnitFile& unit, const std::string& section,
                                const std::string& key) {
  std::vector<std::string> values;
  const auto it = unit.find(section);
  if (it == unit.end()) return values;
  for (const auto& [k, v] : it->second) {
    if (k == key) values.push_back(v);
  }
  return values;
}

// The value in force (the last assignment), or nullopt.
std::optional<std::string> Value(const UnitFile& unit, const std::string& section,
                                 const std::string& key) {
  const std::vector<std::string> values = Values(unit, section, key);
  if (values.empty()) return std::nullopt;
  return values.back();
}

std::vector<std::string> Words(const std::string& text) {
  std::vector<std::string> words;
  std::istringstream in(text);
  for (std::string w; in >> w;) words.push_back(w);
  return words;
}

// A systemd time span ("30s", "1min 30s", "45", "2m", "500ms") in microseconds; nullopt if
// it is not one.
std::optional<std::chrono::microseconds> ParseTimeSpan(const std::string& text) {
  static const std::map<std::string, double> kUnits = {
      {"us", 1},         {"usec", 1},   {"ms", 1e3},    {"msec", 1e3},
      {"", 1e6},         {"s", 1e6},    {"sec", 1e6},   {"second", 1e6},
      {"seconds", 1e6},  {"m", 60e6},   {"min", 60e6},  {"minute", 60e6},
      {"minutes", 60e6}, {"h", 3600e6}, {"hr", 3600e6}, {"hour", 3600e6}};
  const std::regex part(R"(\s*([0-9]+(?:\.[0-9]+)?)\s*([a-z]*))");
  double total = 0;
  size_t consumed = 0;
  for (auto it = std::sregex_iterator(text.begin(), text.end(), part); it != std::sregex_iterator();
       ++it) {
    if (static_cast<size_t>(it->position()) != consumed) return std::nullopt;
    const auto unit = kUnits.find((*it)[2].str());
    if (unit == kUnits.end()) return std::nullopt;
    total += std::stod((*it)[1].str()) * unit->second;
    consumed += it->length();
  }
  if (consumed == 0 || consumed != text.size()) return std::nullopt;
  return std::chrono::microseconds(static_cast<long long>(total));
}

bool IsYes(const std::optional<std::string>& value) {
  if (!value) return false;
  for (const char* yes : {"yes", "true", "on", "1", "y", "t"}) {
    if (*value == yes) return true;
  }
  return false;
}

// ---------------------------------------------------------------------------------------------

class UnitsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char pattern[] = "/tmp/calibd-units-XXXXXX";
    const char* dir = ::mkdtemp(pattern);
    ASSERT_NE(dir, nullptr) << std::strerror(errno);
    scratch_ = dir;
    service_text_ = ReadFile(kSourceDir + "/systemd/calibd@.service");
    socket_text_ = ReadFile(kSourceDir + "/systemd/calibd@.socket");
    sysusers_text_ = ReadFile(kSourceDir + "/systemd/calibd.sysusers");
    service_ = ParseUnit(service_text_);
    socket_ = ParseUnit(socket_text_);
  }
  void TearDown() override {
    std::error_code ec;
    if (!scratch_.empty()) fs::remove_all(scratch_, ec);
  }

  // Copies the units into a folder of their own, ExecStart pointing at the built binary, with
  // `edit` applied to the service text; returns the folder.
  std::string InstallUnits(const std::string& name,
                           const std::function<std::string(std::string)>& edit = nullptr) {
    const std::string dir = scratch_ + "/" + name;
    fs::create_directories(dir);
    std::string service =
        ReplaceAll(service_text_, "ExecStart=/usr/bin/calibd ", "ExecStart=" + kCalibdBinary + " ");
    if (edit) service = edit(service);
    WriteFile(dir + "/calibd@.service", service);
    WriteFile(dir + "/calibd@.socket", socket_text_);
    return dir;
  }

  // systemd-analyze, or skip the test saying why.
  std::optional<std::string> Analyzer() {
    const auto analyze = FindProgram("systemd-analyze");
    if (!analyze) return std::nullopt;
    return analyze;
  }

  // `systemd-analyze verify` on the instance cam0 of both units in `dir`. Naming the
  // instance (calibd@cam0.service, not the template file) is what makes verify load the
  // template from `dir` with %i = cam0 and resolve Requires=/Sockets=calibd@cam0.socket;
  // verify puts the folders of the files it is given first in its unit search path.
  // --man=no: whether the host has the man pages in Documentation= is not ours to check.
  ProgramResult Verify(const std::string& analyze, const std::string& dir) {
    return RunProgram(
        {analyze, "verify", "--man=no", dir + "/calibd@cam0.service", dir + "/calibd@cam0.socket"},
        scratch_);
  }

  // The "Overall exposure level" of `systemd-analyze security --offline=true` for the
  // instance cam0 in `dir`, with the output in *result.
  std::optional<double> Exposure(const std::string& analyze, const std::string& dir,
                                 ProgramResult* result) {
    *result = RunProgram(
        {analyze, "security", "--offline=true", "--threshold=25", dir + "/calibd@cam0.service"},
        scratch_);
    std::smatch match;
    static const std::regex overall(
        R"(Overall exposure level for calibd@cam0\.service: ([0-9.]+))");
    if (!std::regex_search(result->out, match, overall)) return std::nullopt;
    return std::stod(match[1].str());
  }

  std::string scratch_;
  std::string service_text_, socket_text_, sysusers_text_;
  UnitFile service_, socket_;
};

#define REQUIRE_ANALYZER(var)                                                                \
  const auto var = Analyzer();                                                               \
  if (!var) GTEST_SKIP() << "systemd-analyze not found in PATH: the units were not checked"; \
  ASSERT_EQ(::access(kCalibdBinary.c_str(), X_OK), 0)                                        \
      << kCalibdBinary << " is not built (build the calibd target first): verify needs an "  \
      << "executable ExecStart"

// Lines of verify's output that concern our files or units.
std::vector<std::string> OurLines(const ProgramResult& r) {
  std::vector<std::string> ours;
  for (const std::string& line : Lines(r.out + r.err)) {
    if (line.find("calibd") != std::string::npos) ours.push_back(line);
  }
  return ours;
}

TEST_F(UnitsTest, VerifyAcceptsTheUnitsWithoutWarnings) {
  REQUIRE_ANALYZER(analyze);
  const ProgramResult r = Verify(*analyze, InstallUnits("verify"));
  std::cout << "systemd-analyze verify calibd@cam0.service calibd@cam0.socket: exit "
            << r.exit_status << ", output: " << (r.out + r.err).size() << " bytes\n"
            << r.out << r.err;
  EXPECT_EQ(r.exit_status, 0) << r.out << r.err;
  EXPECT_THAT(OurLines(r), IsEmpty());
  // Lines about other (host) units are shown above but are not ours to fix.
}

// The check above would pass on any output if verify printed nothing for bad units either:
// the same call on a unit with a misspelt key and a bad value must be caught.
TEST_F(UnitsTest, VerifyCatchesABrokenUnit) {
  REQUIRE_ANALYZER(analyze);
  const ProgramResult r = Verify(*analyze, InstallUnits("broken", [](std::string s) {
    s = ReplaceAll(s, "\nType=notify", "\nTpye=notify");
    return ReplaceAll(s, "\nWatchdogSec=", "\nWatchdogSec=x");
  }));
  const std::vector<std::string> ours = OurLines(r);
  EXPECT_THAT(ours, Contains(HasSubstr("Unknown key 'Tpye'")));
  EXPECT_THAT(ours, Contains(HasSubstr("Failed to parse sec value")));
}

TEST_F(UnitsTest, SecurityExposureIsAtMost2_5) {
  REQUIRE_ANALYZER(analyze);
  ProgramResult r;
  const std::optional<double> score = Exposure(*analyze, InstallUnits("security"), &r);
  if (!score && r.err.find("offline") != std::string::npos) {
    GTEST_SKIP() << "this systemd-analyze has no --offline (systemd >= 250 needed): " << r.err;
  }
  ASSERT_TRUE(score) << "no 'Overall exposure level' line; exit " << r.exit_status << "\n"
                     << r.out << r.err;
  std::cout << "systemd-analyze security --offline=true calibd@cam0.service: " << *score
            << "\nremaining items:\n";
  for (const std::string& line : Lines(r.out)) {
    if (line.rfind("✗", 0) == 0) std::cout << "  " << line << "\n";
  }
  RecordProperty("exposure", std::to_string(*score));
  EXPECT_LE(*score, 2.5) << r.out;
  EXPECT_EQ(r.exit_status, 0) << "--threshold=25 (2.5) exceeded:\n" << r.out << r.err;
}

// Guards the parsing above: without the hardening the same unit must score worse than 2.5.
TEST_F(UnitsTest, SecurityScoreReflectsTheHardening) {
  REQUIRE_ANALYZER(analyze);
  const std::string weak = InstallUnits("weak", [](std::string s) {
    std::string out;
    for (const std::string& line : Lines(s)) {
      // Keep the [Unit] section and the service's behaviour, drop every hardening line.
      if (line.rfind("# --- Identity", 0) == 0) break;
      out += line + "\n";
    }
    return out;
  });
  ProgramResult r;
  const std::optional<double> score = Exposure(*analyze, weak, &r);
  if (!score && r.err.find("offline") != std::string::npos) GTEST_SKIP() << r.err;
  ASSERT_TRUE(score) << r.out << r.err;
  EXPECT_GT(*score, 2.5);
  EXPECT_NE(r.exit_status, 0) << "--threshold=25 must fail for an exposure of " << *score;
}

TEST_F(UnitsTest, ServiceIsANotifyServiceWithAWatchdog) {
  EXPECT_EQ(Value(service_, "Service", "Type"), "notify");
  EXPECT_EQ(Value(service_, "Service", "NotifyAccess"), "main");
  const auto watchdog = Value(service_, "Service", "WatchdogSec");
  ASSERT_TRUE(watchdog) << "no WatchdogSec=";
  const auto watchdog_us = ParseTimeSpan(*watchdog);
  ASSERT_TRUE(watchdog_us) << "WatchdogSec=" << *watchdog;
  // Releasing a dead camera can block about 12 s: the watchdog must not fire during it.
  EXPECT_GE(*watchdog_us, std::chrono::seconds(30)) << "WatchdogSec=" << *watchdog;

  const auto stop = Value(service_, "Service", "TimeoutStopSec");
  ASSERT_TRUE(stop) << "no TimeoutStopSec=";
  const auto stop_us = ParseTimeSpan(*stop);
  ASSERT_TRUE(stop_us) << "TimeoutStopSec=" << *stop;
  // A clean stop takes up to 2 s, plus up to about 12 s releasing a dead camera.
  EXPECT_GE(*stop_us, std::chrono::seconds(14)) << "TimeoutStopSec=" << *stop;
}

// `systemctl reload` sends SIGHUP, which the daemon answers by re-reading its configuration
// (daemon/run_command.cpp); without ExecReload= systemd would refuse the reload.
TEST_F(UnitsTest, ReloadSendsSighup) {
  EXPECT_EQ(Value(service_, "Service", "ExecReload"), "/bin/kill -HUP $MAINPID");
}

TEST_F(UnitsTest, ConfigErrorsAreNotRestarted) {
  EXPECT_EQ(Value(service_, "Service", "Restart"), "on-failure");
  const auto prevent = Value(service_, "Service", "RestartPreventExitStatus");
  ASSERT_TRUE(prevent) << "no RestartPreventExitStatus=";
  EXPECT_THAT(Words(*prevent), Contains(std::to_string(kExitConfigError)));
}

TEST_F(UnitsTest, ServiceRunsTheInstanceConfig) {
  EXPECT_EQ(Value(service_, "Service", "ExecStart"),
            "/usr/bin/calibd run --config /etc/calibd/%i.json");
  EXPECT_EQ(Value(service_, "Service", "StateDirectory"), "calibd/%i");
  EXPECT_EQ(Value(service_, "Service", "Sockets"), "calibd@%i.socket");
  EXPECT_THAT(Values(service_, "Unit", "Requires"), Contains("calibd@%i.socket"));
}

TEST_F(UnitsTest, AddressFamiliesAllowWhatAravisNeeds) {
  const auto families = Value(service_, "Service", "RestrictAddressFamilies");
  ASSERT_TRUE(families) << "no RestrictAddressFamilies=";
  ASSERT_FALSE(families->empty());
  ASSERT_NE(families->front(), '~') << "must be an allow list: " << *families;
  for (const char* family : {"AF_UNIX", "AF_INET", "AF_NETLINK"}) {
    EXPECT_THAT(Words(*families), Contains(family)) << "RestrictAddressFamilies=" << *families;
  }
  // The camera is on the host's network.
  EXPECT_FALSE(IsYes(Value(service_, "Service", "PrivateNetwork")));
}

TEST_F(UnitsTest, PeersKeepTheirRealUids) {
  // PrivateUsers=yes maps every peer to uid 65534 in SO_PEERCRED: no permission check could
  // ever let an operator through.
  EXPECT_FALSE(IsYes(Value(service_, "Service", "PrivateUsers")))
      << "PrivateUsers=" << Value(service_, "Service", "PrivateUsers").value_or("");
}

TEST_F(UnitsTest, UserAndSocketOwnerAreTheSysusersUser) {
  EXPECT_EQ(Value(service_, "Service", "User"), "calibd");
  EXPECT_EQ(Value(service_, "Service", "Group"), "calibd");
  EXPECT_FALSE(IsYes(Value(service_, "Service", "DynamicUser")));
  EXPECT_EQ(Value(socket_, "Socket", "SocketUser"), "calibd");
  EXPECT_EQ(Value(socket_, "Socket", "SocketGroup"), "calibd");
  EXPECT_EQ(Value(socket_, "Socket", "SocketMode"), "0660");

  bool declared = false;
  for (const std::string& line : Lines(sysusers_text_)) {
    const std::vector<std::string> w = Words(line);
    if (w.size() >= 2 && w[0] == "u" && w[1] == "calibd") declared = true;
  }
  EXPECT_TRUE(declared) << "calibd.sysusers declares no 'u calibd' line:\n" << sysusers_text_;
}

TEST_F(UnitsTest, SysusersCreatesTheUserAndGroup) {
  const auto sysusers = FindProgram("systemd-sysusers");
  if (!sysusers) GTEST_SKIP() << "systemd-sysusers not found in PATH";
  const std::string root = scratch_ + "/root";
  fs::create_directories(root + "/etc");
  const ProgramResult r = RunProgram({*sysusers, "--root=" + root, "-"}, scratch_,
                                     kSourceDir + "/systemd/calibd.sysusers");
  ASSERT_EQ(r.exit_status, 0) << r.out << r.err;
  // passwd: name:x:uid:gid:gecos:home:shell; group: name:x:gid:members.
  std::string user_gid, group_gid, shell;
  for (const std::string& line : Lines(ReadFile(root + "/etc/passwd"))) {
    std::vector<std::string> f;
    std::istringstream in(line);
    for (std::string field; std::getline(in, field, ':');) f.push_back(field);
    if (f.size() == 7 && f[0] == "calibd") {
      user_gid = f[3];
      shell = f[6];
      EXPECT_LT(std::stol(f[2]), 1000) << "not a system uid: " << line;
    }
  }
  for (const std::string& line : Lines(ReadFile(root + "/etc/group"))) {
    if (line.rfind("calibd:x:", 0) == 0) group_gid = line.substr(9, line.find(':', 9) - 9);
  }
  ASSERT_FALSE(user_gid.empty()) << "no user calibd created:\n" << r.out << r.err;
  EXPECT_EQ(user_gid, group_gid) << "user calibd's primary group must be group calibd";
  EXPECT_THAT(shell, HasSubstr("nologin"));
}

TEST_F(UnitsTest, SocketPathAndStateDirMatchTheExampleConfig) {
  const auto listen = Value(socket_, "Socket", "ListenStream");
  ASSERT_TRUE(listen) << "no ListenStream=";
  EXPECT_EQ(*listen, "/run/calibd/%i.sock");
  // The instance serving the shipped Manta example is cam0: its control.socket must be the
  // socket unit's path (else TakeListenSocket refuses) and state_dir the StateDirectory.
  const ConfigLoadResult manta = LoadConfig(kSourceDir + "/config/manta_g201.json");
  ASSERT_TRUE(manta.ok()) << ::testing::PrintToString(manta.errors);
  EXPECT_EQ(manta.config.control.socket, ReplaceAll(*listen, "%i", "cam0"));
  EXPECT_EQ(manta.config.state_dir,
            "/var/lib/" + ReplaceAll(*Value(service_, "Service", "StateDirectory"), "%i", "cam0"));
}

// ---------------------------------------------------------------------------------------------
// The built daemon, socket-activated

// systemd-socket-activate (shipped with systemd) does what calibd@.socket does: it binds and
// listens on the path, and at the first connection execs the command with the listening
// socket as descriptor 3 and $LISTEN_FDS/$LISTEN_PID set. The test also plays the service
// manager's notification socket. So this is `calibd run` as calibd@.service runs it, minus
// the sandbox. (Waits below are bounded only to turn a hang into a failure; nothing is timed.)
class ActivationTest : public ::testing::Test {
 protected:
  void SetUp() override {
    launcher_ = FindProgram("systemd-socket-activate").value_or("");
    if (launcher_.empty()) GTEST_SKIP() << "systemd-socket-activate not found in PATH";
    ASSERT_EQ(::access(kCalibdBinary.c_str(), X_OK), 0) << kCalibdBinary << " is not built";
    char pattern[] = "/tmp/calibd-act-XXXXXX";
    const char* dir = ::mkdtemp(pattern);
    ASSERT_NE(dir, nullptr) << std::strerror(errno);
    dir_ = dir;
    notify_path_ = dir_ + "/notify";
    notify_fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    const sockaddr_un address = Address(notify_path_);
    ASSERT_EQ(::bind(notify_fd_, reinterpret_cast<const sockaddr*>(&address), sizeof(address)), 0)
        << std::strerror(errno);
  }
  void TearDown() override {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      Wait(pid_);
    }
    if (client_fd_ >= 0) ::close(client_fd_);
    if (notify_fd_ >= 0) ::close(notify_fd_);
    std::error_code ec;
    if (!dir_.empty()) fs::remove_all(dir_, ec);
  }

  static sockaddr_un Address(const std::string& path) {
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    EXPECT_LT(path.size(), sizeof(address.sun_path)) << path;
    std::strncpy(address.sun_path, path.c_str(), sizeof(address.sun_path) - 1);
    return address;
  }

  // config/replay.json with its socket and state folder moved into the scratch folder.
  std::string WriteConfig(const std::string& control_socket) {
    nlohmann::json config = nlohmann::json::parse(ReadFile(kSourceDir + "/config/replay.json"));
    const fs::path recording = config["camera"]["path"].get<std::string>();
    config["camera"]["path"] = (fs::path(kSourceDir) / "config" / recording).lexically_normal();
    config["control"]["socket"] = control_socket;
    config["state_dir"] = dir_ + "/state";
    const std::string path = dir_ + "/cam0.json";
    WriteFile(path, config.dump(2));
    return path;
  }

  // systemd-socket-activate -l SOCKET calibd run --config CONFIG, with $NOTIFY_SOCKET and a
  // 30 s watchdog as calibd@.service gives them; then the first connection, which makes the
  // launcher exec calibd.
  void Launch(const std::string& listen_path, const std::string& config) {
    pid_ = Spawn({launcher_, "-l", listen_path, "-E", "NOTIFY_SOCKET=" + notify_path_, "-E",
                  "WATCHDOG_USEC=30000000", kCalibdBinary, "run", "--config", config},
                 dir_ + "/daemon.out", dir_ + "/daemon.err");
    ASSERT_GT(pid_, 0);
    client_fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    const sockaddr_un address = Address(listen_path);
    const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(20);
    while (::connect(client_fd_, reinterpret_cast<const sockaddr*>(&address), sizeof(address)) !=
           0) {
      // The launcher may not be listening yet.
      ASSERT_LT(std::chrono::steady_clock::now(), give_up)
          << "cannot connect to " << listen_path << ": " << std::strerror(errno) << "\n"
          << ReadFile(dir_ + "/daemon.err");
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
  }

  // One line from the daemon (without the newline); nullopt at EOF, error or after 20 s.
  std::optional<std::string> ReadLine() {
    std::string line;
    while (true) {
      pollfd p{client_fd_, POLLIN, 0};
      if (::poll(&p, 1, 20000) != 1) return std::nullopt;
      char c;
      if (::recv(client_fd_, &c, 1, 0) != 1) return std::nullopt;
      if (c == '\n') return line;
      line += c;
    }
  }

  // The next notification; waits up to `timeout_ms` (0: only what is already queued).
  std::optional<std::string> NextNotification(int timeout_ms) {
    pollfd p{notify_fd_, POLLIN, 0};
    if (::poll(&p, 1, timeout_ms) != 1) return std::nullopt;
    char buffer[4096];
    const ssize_t n = ::recv(notify_fd_, buffer, sizeof(buffer), MSG_DONTWAIT);
    if (n < 0) return std::nullopt;
    return std::string(buffer, static_cast<size_t>(n));
  }

  // Waits for the daemon to exit; its exit status.
  int Reap() {
    const int status = Wait(pid_);
    pid_ = -1;
    return status;
  }

  std::string launcher_, dir_, notify_path_;
  int notify_fd_ = -1;
  int client_fd_ = -1;
  pid_t pid_ = -1;
};

TEST_F(ActivationTest, DaemonTakesThePassedSocketNotifiesAndLeavesTheSocket) {
  const std::string socket_path = dir_ + "/cam0.sock";
  Launch(socket_path, WriteConfig(socket_path));
  if (HasFatalFailure()) return;

  // The greeting proves the daemon accepts on the inherited socket: had it bound a socket of
  // its own at the path, this already-queued connection would never be accepted.
  const auto greeting = ReadLine();
  ASSERT_TRUE(greeting) << ReadFile(dir_ + "/daemon.err");
  EXPECT_THAT(*greeting, HasSubstr("\"event\":\"hello\""));
  // READY=1 comes first; only STATUS= texts may precede it (no WATCHDOG before READY).
  while (true) {
    const auto n = NextNotification(20000);
    ASSERT_TRUE(n) << "no READY=1\n" << ReadFile(dir_ + "/daemon.err");
    if (n->rfind("READY=1", 0) == 0) break;
    ASSERT_EQ(n->rfind("STATUS=", 0), 0u) << "before READY=1: " << *n;
  }

  const std::string request = "{\"id\": 7, \"cmd\": \"status\"}\n";
  ASSERT_EQ(::send(client_fd_, request.data(), request.size(), MSG_NOSIGNAL),
            static_cast<ssize_t>(request.size()));
  const auto reply = ReadLine();
  ASSERT_TRUE(reply);
  EXPECT_THAT(*reply, HasSubstr("\"ok\":true"));

  ASSERT_EQ(::kill(pid_, SIGTERM), 0);  // the launcher exec'ed calibd: same process
  EXPECT_EQ(Reap(), 0) << ReadFile(dir_ + "/daemon.err");
  std::vector<std::string> after_ready;
  while (const auto n = NextNotification(0)) after_ready.push_back(*n);
  ASSERT_FALSE(after_ready.empty());
  EXPECT_EQ(after_ready.back(), "STOPPING=1") << ::testing::PrintToString(after_ready);
  for (const std::string& n : after_ready) {
    EXPECT_TRUE(n == "WATCHDOG=1" || n == "STOPPING=1" || n.rfind("STATUS=", 0) == 0) << n;
  }
  // systemd keeps the socket across restarts: the daemon must not have unlinked it.
  EXPECT_TRUE(fs::is_socket(socket_path)) << socket_path << " was removed by the daemon";
}

// SIGHUP (what ExecReload= sends): RELOADING=1 with the monotonic time, then READY=1 once the
// configuration is re-read; the daemon goes on serving and still stops cleanly.
TEST_F(ActivationTest, SighupNotifiesReloadingThenReadyAndKeepsServing) {
  const std::string socket_path = dir_ + "/cam0.sock";
  Launch(socket_path, WriteConfig(socket_path));
  if (HasFatalFailure()) return;
  ASSERT_TRUE(ReadLine()) << ReadFile(dir_ + "/daemon.err");  // the greeting
  while (true) {
    const auto n = NextNotification(20000);
    ASSERT_TRUE(n) << "no READY=1\n" << ReadFile(dir_ + "/daemon.err");
    if (n->rfind("READY=1", 0) == 0) break;
  }

  ASSERT_EQ(::kill(pid_, SIGHUP), 0);
  std::vector<std::string> seen;
  bool reloading = false;
  while (true) {
    const auto n = NextNotification(20000);
    ASSERT_TRUE(n) << "after SIGHUP: " << ::testing::PrintToString(seen) << "\n"
                   << ReadFile(dir_ + "/daemon.err");
    seen.push_back(*n);
    if (n->rfind("RELOADING=1\nMONOTONIC_USEC=", 0) == 0) {
      reloading = true;
    } else if (*n == "READY=1") {
      break;
    } else {
      EXPECT_TRUE(*n == "WATCHDOG=1" || n->rfind("STATUS=", 0) == 0) << *n;
    }
  }
  EXPECT_TRUE(reloading) << "READY=1 without RELOADING=1 first: " << ::testing::PrintToString(seen);

  const std::string request = "{\"id\": 8, \"cmd\": \"status\"}\n";
  ASSERT_EQ(::send(client_fd_, request.data(), request.size(), MSG_NOSIGNAL),
            static_cast<ssize_t>(request.size()));
  const auto reply = ReadLine();
  ASSERT_TRUE(reply) << ReadFile(dir_ + "/daemon.err");
  EXPECT_THAT(*reply, HasSubstr("\"ok\":true"));
  ASSERT_EQ(::kill(pid_, SIGTERM), 0);
  EXPECT_EQ(Reap(), 0) << ReadFile(dir_ + "/daemon.err");
  EXPECT_THAT(ReadFile(dir_ + "/daemon.err"), HasSubstr("reloaded, nothing changed"));
}

TEST_F(ActivationTest, MismatchedControlSocketRefusesToStartNamingBothPaths) {
  const std::string unit_path = dir_ + "/cam0.sock";     // the socket unit's ListenStream=
  const std::string config_path = dir_ + "/other.sock";  // the config's control.socket
  Launch(unit_path, WriteConfig(config_path));
  if (HasFatalFailure()) return;
  const int status = Reap();
  const std::string err = ReadFile(dir_ + "/daemon.err");
  EXPECT_NE(status, 0) << err;
  EXPECT_THAT(err, HasSubstr(unit_path));
  EXPECT_THAT(err, HasSubstr(config_path));
  while (const auto n = NextNotification(0)) {
    EXPECT_NE(n->rfind("READY=1", 0), 0u) << "READY sent by a daemon that refused to start";
  }
}

}  // namespace
}  // namespace calibd
