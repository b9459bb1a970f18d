// Test support: runs the real `calibd run` as a child process with a generated configuration
// and talks to it through its control socket, as calibctl and a line controller do.
#pragma once

#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "protocol/control_client.h"

namespace calibd::testing {

// A fresh folder under /tmp, removed by the destructor.
class TempDir {
 public:
  explicit TempDir(const std::string& tag) {
    std::string pattern = "/tmp/calibd-" + tag + "-XXXXXX";
    std::vector<char> buf(pattern.begin(), pattern.end());
    buf.push_back('\0');
    path_ = ::mkdtemp(buf.data());
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }
  std::string operator/(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

// A configuration for `calibd run` on the bundled replay stream, in `dir`: socket
// dir/calibd.sock, state dir/state. Callers adjust the JSON before WriteConfig.
inline nlohmann::json ReplayConfig(const std::string& dir) {
  return {
      {"camera",
       {{"source", "replay"},
        {"path", std::string(CALIBD_SOURCE_DIR) + "/replay_data/manta_seed15/stream.json"},
        {"fps", 30},
        {"loop", true},
        {"pacing", "fixed"}}},
      {"board", {{"cols", 11}, {"rows", 8}, {"square_mm", 30}}},
      {"capture", nlohmann::json::object()},
      {"calibration", {{"method", "hybrid"}, {"particles", 30}, {"iterations", 200}, {"seed", 1}}},
      {"control", {{"socket", dir + "/calibd.sock"}}},
      {"state_dir", dir + "/state"},
      {"log", {{"level", "info"}}}};
}

inline std::string WriteConfig(const std::string& dir, const nlohmann::json& config) {
  const std::string path = dir + "/config.json";
  std::ofstream(path) << config.dump(2) << "\n";
  return path;
}

// One `calibd run` child. Its stdout and stderr go to `log_path`.
class DaemonProcess {
 public:
  DaemonProcess(const std::string& config_path, const std::string& log_path,
                std::vector<std::string> extra_args = {})
      : log_path_(log_path) {
    pid_ = ::fork();
    if (pid_ == 0) {
      const int fd = ::open(log_path.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
      if (fd >= 0) {
        ::dup2(fd, 1);
        ::dup2(fd, 2);
      }
      const std::string binary = std::string(CALIBD_BINARY_DIR) + "/bin/calibd";
      std::vector<std::string> args = {binary, "run", "--config", config_path};
      args.insert(args.end(), extra_args.begin(), extra_args.end());
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      ::execv(binary.c_str(), argv.data());
      ::_exit(127);
    }
  }
  ~DaemonProcess() {
    if (pid_ > 0 && !exited_) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
  }
  pid_t pid() const { return pid_; }

  // Connects to the daemon's socket, retrying while it starts (up to `timeout`).
  std::unique_ptr<ControlClient> Connect(const std::string& socket_path,
                                         std::chrono::milliseconds timeout, std::string* error) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (true) {
      auto client = ControlClient::Connect(socket_path, std::chrono::milliseconds(1000), error);
      if (client) return client;
      if (std::chrono::steady_clock::now() > deadline || HasExited()) return nullptr;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  }

  bool HasExited() {
    if (exited_) return true;
    int status = 0;
    if (::waitpid(pid_, &status, WNOHANG) == pid_) {
      exited_ = true;
      status_ = status;
    }
    return exited_;
  }

  // Waits for the process to exit; its wait status, or nullopt after `timeout`.
  std::optional<int> Wait(std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (!HasExited()) {
      if (std::chrono::steady_clock::now() > deadline) return std::nullopt;
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    return status_;
  }

  void Signal(int sig) { ::kill(pid_, sig); }

  std::string Log() const {
    std::ifstream in(log_path_);
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  }

 private:
  std::string log_path_;
  pid_t pid_ = -1;
  bool exited_ = false;
  int status_ = 0;
};

// The exit code in a wait status from DaemonProcess::Wait, -1 when none (timeout, signal).
inline int ExitCode(std::optional<int> wait_status) {
  return wait_status && WIFEXITED(*wait_status) ? WEXITSTATUS(*wait_status) : -1;
}

struct CommandOutput {
  int exit_code = -1;  // -1 when it did not exit normally
  std::string output;  // stdout (stderr appended when redirected by the command)
};

// Runs a shell command line, capturing stdout and stderr.
inline CommandOutput RunShell(const std::string& command) {
  CommandOutput r;
  FILE* p = ::popen((command + " 2>&1").c_str(), "r");
  if (p == nullptr) return r;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof(buf), p)) > 0) r.output.append(buf, n);
  const int status = ::pclose(p);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

// Sends {"cmd": cmd, ...args}; the reply, or a JSON {"ok": false, "error": {...}} naming a
// transport failure.
inline nlohmann::json Call(ControlClient& client, const std::string& cmd,
                           nlohmann::json args = nlohmann::json::object(),
                           std::chrono::milliseconds timeout = std::chrono::seconds(10)) {
  args["cmd"] = cmd;
  std::string error;
  auto reply = client.Call(args, timeout, &error);
  if (!reply) {
    return {{"ok", false}, {"error", {{"code", "transport"}, {"message", error}}}};
  }
  return *reply;
}

// Polls `status` until pred(status) holds or the timeout passes; the last status.
template <typename Pred>
nlohmann::json WaitForStatus(ControlClient& client, Pred pred, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  nlohmann::json status;
  while (std::chrono::steady_clock::now() < deadline) {
    nlohmann::json reply = Call(client, "status");
    if (reply.value("ok", false)) {
      status = reply;
      if (pred(status)) return status;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return status;
}

}  // namespace calibd::testing
