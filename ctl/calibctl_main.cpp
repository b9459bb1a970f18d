// calibctl: the operators' command-line client for calibd's control socket.
//
//   calibctl [--socket PATH | --camera NAME] [--json] [--timeout S] COMMAND
//
// Parsing and every word printed live in ctl/calibctl_format.* (unit-tested); this file
// connects (protocol/control_client.h), sends the request, prints, and maps the outcome to the
// exit status: 0 ok, 1 the daemon replied an error, 2 usage, 3 connection (see --help).
#include <signal.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>

#include <sys/wait.h>

#include "ctl/calibctl_format.h"
#include "protocol/control_client.h"
#include "protocol/replies.h"
#include "protocol/status.h"

namespace {

using calibd::ControlClient;
using nlohmann::json;
namespace ctl = calibd::ctl;

volatile sig_atomic_t g_interrupted = 0;

void OnSignal(int) { g_interrupted = 1; }

void Write(FILE* stream, const std::string& text) {
  std::fwrite(text.data(), 1, text.size(), stream);
  std::fflush(stream);
}

std::string Dump(const json& value) {
  return value.dump(-1, ' ', false, json::error_handler_t::replace) + "\n";
}

// Sends one request; prints the error and returns the exit status when it did not succeed,
// or kExitOk with the reply in *reply.
int CallOrReport(ControlClient* client, const json& request, std::chrono::milliseconds timeout,
                 bool print_json, json* reply) {
  std::string error;
  auto answer = client->Call(request, timeout, &error);
  if (!answer) {
    Write(stderr, "calibctl: " + error + "\n");
    return ctl::kExitConnection;
  }
  *reply = std::move(*answer);
  if (print_json) Write(stdout, Dump(*reply));
  if (!calibd::protocol::IsOkReply(*reply)) {
    Write(stderr, ctl::FormatErrorReply(*reply) + "\n");
    return ctl::kExitDaemonError;
  }
  return ctl::kExitOk;
}

bool Finished(const std::string& state) { return state == "done" || state == "failed"; }

int Watch(ControlClient* client, const ctl::CtlOptions& options,
          std::chrono::milliseconds timeout) {
  // No SA_RESTART: Ctrl-C should end the wait, and the event loop below polls the flag.
  struct sigaction action {};
  action.sa_handler = OnSignal;
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, nullptr);
  sigaction(SIGTERM, &action, nullptr);

  json reply;
  // Subscribe first, then ask the status: a change between the two arrives as an event.
  int status = CallOrReport(client, options.request, timeout, false, &reply);
  if (status != ctl::kExitOk) return status;
  status = CallOrReport(client, {{"cmd", "status"}}, timeout, false, &reply);
  if (status != ctl::kExitOk) return status;

  ctl::WatchRenderer renderer(!options.json && ::isatty(STDOUT_FILENO) == 1);
  const std::string begin = renderer.Begin(ctl::StatusOf(reply));
  if (!options.json) Write(stdout, begin);

  while (!g_interrupted && !(options.until_done && Finished(renderer.state()))) {
    json event;
    std::string error;
    // Short waits, so an interrupt is seen within a fifth of a second.
    if (!client->NextEvent(&event, std::chrono::milliseconds(200), &error)) {
      if (error.empty()) continue;
      if (!options.json) Write(stdout, renderer.Finish());
      Write(stderr, "calibctl: " + error + "\n");
      return ctl::kExitConnection;
    }
    const std::string text = renderer.OnEvent(event);
    Write(stdout, options.json ? Dump(event) : text);
  }
  if (!options.json) Write(stdout, renderer.Finish());
  if (g_interrupted) return options.until_done ? ctl::kExitInterrupted : ctl::kExitOk;
  if (renderer.state() == "failed") {
    Write(stderr, "calibctl: calibration failed" +
                      (renderer.error().empty() ? std::string() : ": " + renderer.error()) + "\n");
    return ctl::kExitDaemonError;
  }
  return ctl::kExitOk;
}

// verify: subscribes to `drift`, starts the verification and waits for its verdict (the
// operator shows the board meanwhile). Exit status as `calibd verify`: 0 ok, 10 degraded,
// 11 drifted, 1 the verification could not decide.
int Verify(ControlClient* client, const ctl::CtlOptions& options,
           std::chrono::milliseconds timeout) {
  json reply;
  int status =
      CallOrReport(client, {{"cmd", "subscribe"}, {"events", {"drift"}}}, timeout, false, &reply);
  if (status != ctl::kExitOk) return status;
  status = CallOrReport(client, options.request, timeout, options.json, &reply);
  if (status != ctl::kExitOk) return status;
  if (!options.json) {
    const auto started = reply.get<calibd::protocol::CommandReply>();
    Write(stdout, "verifying: show the board in " + std::to_string(started.views.value_or(0)) +
                      " still poses...\n");
  }
  struct sigaction action {};
  action.sa_handler = OnSignal;
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, nullptr);
  while (!g_interrupted) {
    json event;
    std::string error;
    if (!client->NextEvent(&event, std::chrono::milliseconds(200), &error)) {
      if (error.empty()) continue;
      Write(stderr, "calibctl: " + error + "\n");
      return ctl::kExitConnection;
    }
    if (calibd::protocol::EventKindOf(event) != "drift") continue;
    const auto drift = event.get<calibd::protocol::DriftEvent>();
    if (options.json) {
      Write(stdout, Dump(event));
    } else {
      std::string text = "verdict    " + drift.verdict.value_or("none");
      if (drift.residual_ratio) {
        char buf[160];
        std::snprintf(buf, sizeof(buf),
                      "\nresiduals  %.4f px RMS, %.2f x what the calibration predicts",
                      drift.residual_rms_px.value_or(0.0), *drift.residual_ratio);
        text += buf;
      }
      if (drift.significance_sigma) {
        char buf[160];
        std::snprintf(buf, sizeof(buf), "\nrefit      %.1f sigma, projection %.3f px RMS",
                      *drift.significance_sigma, drift.projection_rms_px.value_or(0.0));
        text += buf;
      }
      for (const auto& r : drift.reasons.value_or(std::vector<std::string>{})) {
        text += "\n  - " + r;
      }
      if (drift.error) text += "\nerror      " + json(*drift.error).dump();
      Write(stdout, text + "\n");
    }
    const std::string verdict = drift.verdict.value_or("");
    if (verdict == "ok") return ctl::kExitOk;
    if (verdict == "degraded") return 10;
    if (verdict == "drifted") return 11;
    return ctl::kExitDaemonError;
  }
  std::string ignored;
  client->Call({{"cmd", "cancel"}}, timeout, &ignored);
  return ctl::kExitInterrupted;
}

// calibd itself, for export and report: the one next to this calibctl (the build tree's bin/,
// or /usr/bin when installed), else the first on PATH. Returns its exit status, or -1 when it
// could not be run (the reason on stderr).
int RunCalibd(const std::vector<std::string>& args) {
  std::string binary = "calibd";
  std::error_code ec;
  const std::filesystem::path self = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (!ec && std::filesystem::exists(self.parent_path() / "calibd", ec)) {
    binary = (self.parent_path() / "calibd").string();
  }
  std::vector<char*> argv;
  argv.push_back(const_cast<char*>(binary.c_str()));
  for (const std::string& arg : args) argv.push_back(const_cast<char*>(arg.c_str()));
  argv.push_back(nullptr);
  std::fflush(stdout);
  std::fflush(stderr);
  const pid_t pid = ::fork();
  if (pid < 0) {
    Write(stderr, std::string("calibctl: cannot start calibd: ") + std::strerror(errno) + "\n");
    return -1;
  }
  if (pid == 0) {
    ::execvp(argv[0], argv.data());
    const std::string message =
        "calibctl: cannot run '" + binary + "': " + std::strerror(errno) + "\n";
    (void)!::write(STDERR_FILENO, message.data(), message.size());
    ::_exit(127);
  }
  int wstatus = 0;
  while (::waitpid(pid, &wstatus, 0) < 0) {
    if (errno != EINTR) return -1;
  }
  if (!WIFEXITED(wstatus)) return -1;
  return WEXITSTATUS(wstatus) == 127 ? -1 : WEXITSTATUS(wstatus);
}

// export / report: fetches the active calibration and runs `calibd export` / `calibd report`
// on it here, so the files are written with the operator's permissions where they asked
// (calibctl itself needs nothing but the protocol).
int WriteActive(ControlClient* client, const ctl::CtlOptions& options,
                std::chrono::milliseconds timeout) {
  json reply;
  const int status = CallOrReport(client, options.request, timeout, false, &reply);
  if (status != ctl::kExitOk) return status;
  const auto active = reply.get<calibd::protocol::ActiveReply>();
  char dir_template[] = "/tmp/calibctl-XXXXXX";
  const char* dir = ::mkdtemp(dir_template);
  if (dir == nullptr) {
    Write(stderr, std::string("calibctl: cannot create a temporary folder: ") +
                      std::strerror(errno) + "\n");
    return ctl::kExitDaemonError;
  }
  const std::string path = std::string(dir) + "/active.json";
  std::string error;
  int result = ctl::kExitDaemonError;
  {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out << active.document.dump(1) << "\n";
    out.flush();
    if (!out) error = "cannot write '" + path + "': " + std::strerror(errno);
  }
  if (!error.empty()) {
    Write(stderr, "calibctl: " + error + "\n");
  } else if (options.command == "export") {
    std::vector<std::string> args = {"export",       "--calibration", path,       "--format",
                                     options.format, "--out",         options.out};
    if (!options.camera_name.empty()) {
      args.push_back("--camera-name");
      args.push_back(options.camera_name);
    }
    result = RunCalibd(args);
  } else {
    std::vector<std::string> args = {"report", "--calibration", path, "--out", options.out};
    // The views' images, when the daemon kept them with the calibration and this user may
    // read them: residuals per corner and an undistorted sample. Without, the report says so.
    const std::string folder = active.folder.value_or("");
    if (!folder.empty() && ::access((folder + "/session_images").c_str(), R_OK | X_OK) == 0) {
      args.push_back("--images");
      args.push_back(folder);
    }
    result = RunCalibd(args);
  }
  std::error_code ec;
  std::filesystem::remove_all(dir, ec);
  return result == 0 ? ctl::kExitOk : result == 2 ? ctl::kExitUsage : ctl::kExitDaemonError;
}

int Run(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  ctl::CtlOptions options;
  std::string error;
  switch (ctl::ParseArgs(args, std::getenv("CALIBD_SOCKET"), &options, &error)) {
    case ctl::ParseOutcome::kHelp:
      Write(stdout, ctl::UsageText());
      return ctl::kExitOk;
    case ctl::ParseOutcome::kUsageError:
      Write(stderr, "calibctl: " + error + "\nrun 'calibctl --help' for usage\n");
      return ctl::kExitUsage;
    case ctl::ParseOutcome::kRun:
      break;
  }
  const auto timeout =
      std::chrono::milliseconds(static_cast<int64_t>(options.timeout_s * 1000.0 + 0.5));
  auto client = ControlClient::Connect(options.socket_path, timeout, &error);
  if (!client) {
    Write(stderr, "calibctl: " + error + "\n");
    return ctl::kExitConnection;
  }
  if (options.command == "watch") return Watch(client.get(), options, timeout);
  if (options.command == "verify") return Verify(client.get(), options, timeout);
  if (options.command == "export" || options.command == "report") {
    return WriteActive(client.get(), options, timeout);
  }

  json reply;
  const int status = CallOrReport(client.get(), options.request, timeout, options.json, &reply);
  if (status != ctl::kExitOk || options.json) return status;
  if (options.command == "ui") {
    const auto status = ctl::StatusOf(reply).get<calibd::protocol::Status>();
    std::string text;
    if (status.http && status.http->token_file) {
      // The daemon's own file, readable by its group (as the socket is): at most a line.
      std::ifstream in(*status.http->token_file);
      if (!in) {
        Write(stderr, "calibctl: cannot read the token file '" + *status.http->token_file +
                          "': " + std::strerror(errno) +
                          " (it is readable by the daemon's user and group)\n");
        return ctl::kExitDaemonError;
      }
      char buf[512];
      in.read(buf, sizeof(buf));
      text.assign(buf, static_cast<size_t>(in.gcount()));
    }
    const std::string url = ctl::PageUrl(status, text, &error);
    if (url.empty()) {
      Write(stderr, "calibctl: " + error + "\n");
      return ctl::kExitDaemonError;
    }
    Write(stdout, url + "\n");
  } else if (options.command == "status") {
    Write(stdout, ctl::FormatStatus(ctl::StatusOf(reply)));
  } else if (options.command == "result") {
    Write(stdout, ctl::FormatResult(ctl::ResultOf(reply)));
  } else if (options.command == "active") {
    const auto active = reply.get<calibd::protocol::ActiveReply>();
    Write(stdout, "active     " + active.id.value_or("?") + ", activated " +
                      active.activated_at.value_or("?") + "\n");
    Write(stdout, ctl::FormatResult(ctl::ResultOf(reply)));
    if (active.history) {
      Write(stdout, "history\n");
      for (const auto& h : *active.history) {
        char line[200];
        std::snprintf(line, sizeof(line), "  %s %-26s %s  RMS %s px\n",
                      h.active.value_or(false) ? "*" : " ", h.id.value_or("?").c_str(),
                      h.activated_at.value_or("?").c_str(),
                      h.rms_px ? std::to_string(*h.rms_px).c_str() : "-");
        Write(stdout, line);
      }
    }
  } else {
    Write(stdout, ctl::FormatOkReply(options.command, reply) + "\n");
  }
  return ctl::kExitOk;
}

}  // namespace

int main(int argc, char** argv) { return Run(argc, argv); }
