// `calibd run --config FILE [--once] [--timeout S]`: the daemon for one camera.
//
// Start-up order (systemd's Type=notify sees READY only when clients can connect):
//   1. load and check the configuration: any error -> every problem printed, exit 78;
//   2. open the state directory and restore the session (CalibrationService::Create);
//   3. take the control socket from systemd (socket activation) or create it, and start
//      the control server;
//   4. start acquisition (a camera that is absent or dies is a state shown in `status`, not a
//      start failure), then notify READY.
// The main thread then only waits for SIGTERM/SIGINT and pings the systemd watchdog. On a
// signal: STOPPING, the calibration is cancelled, acquisition stopped, the session saved, the
// socket closed; exit 0.
//
// --once (the README's demonstration, and what scripts use on a recording): start capturing,
// calibrate as soon as the capture is complete (the scheduler is ready, or a recording has
// nothing more to show), save the result if it passes the quality gate, print it and exit: 0
// when a calibration was activated, 1 otherwise. The control socket serves meanwhile, so
// `calibctl watch` can follow it.
#include <signal.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "daemon/calibration_service.h"
#include "daemon/commands.h"
#include "daemon/config.h"
#include "daemon/control_server.h"
#include "daemon/systemd_integration.h"
#include "drivers/aravis_source.h"
#include "drivers/replay_source.h"

namespace calibd {
namespace {

using nlohmann::json;

constexpr const char* kUsage =
    "usage: calibd run --config FILE [--once] [--timeout S]\n"
    "  --config FILE   the camera's configuration (config/README.md)\n"
    "  --once          capture, calibrate when the capture is complete, save if the result\n"
    "                  passes the quality gate, print it and exit (0: activated, 1: not)\n"
    "  --timeout S     with --once: give up after S seconds (default 600)\n";

struct RunArgs {
  std::string config;
  bool once = false;
  double timeout_s = 600.0;
};

// Parses the arguments; returns an error message or "".
std::string ParseArgs(const std::vector<std::string>& args, RunArgs* out) {
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    auto value = [&](std::string* v) {
      if (i + 1 >= args.size()) return false;
      *v = args[++i];
      return true;
    };
    if (a == "--config") {
      if (!value(&out->config)) return "--config needs a file";
    } else if (a == "--once") {
      out->once = true;
    } else if (a == "--timeout") {
      std::string v;
      if (!value(&v)) return "--timeout needs a number of seconds";
      char* end = nullptr;
      out->timeout_s = std::strtod(v.c_str(), &end);
      if (end == v.c_str() || *end != '\0' || !(out->timeout_s > 0)) {
        return "--timeout " + v + ": expected a positive number of seconds";
      }
    } else {
      return "unknown argument '" + a + "'";
    }
  }
  if (out->config.empty()) return "--config FILE is required";
  return "";
}

// Waits up to `ms` for SIGTERM/SIGINT (blocked in every thread, see RunRunCommand) while
// pinging the watchdog; true when a signal arrived.
bool WaitForSignal(const sigset_t& signals, std::chrono::milliseconds ms) {
  const auto watchdog = WatchdogInterval();
  const auto deadline = std::chrono::steady_clock::now() + ms;
  while (true) {
    auto left = deadline - std::chrono::steady_clock::now();
    if (left <= std::chrono::nanoseconds(0)) return false;
    // Ping at least every half watchdog interval (and every second regardless).
    auto slice = std::min<std::chrono::nanoseconds>(left, std::chrono::seconds(1));
    if (watchdog) slice = std::min<std::chrono::nanoseconds>(slice, *watchdog / 2);
    timespec ts{static_cast<time_t>(slice.count() / 1000000000),
                static_cast<long>(slice.count() % 1000000000)};
    const int sig = sigtimedwait(&signals, nullptr, &ts);
    NotifyWatchdog();
    if (sig == SIGTERM || sig == SIGINT) {
      spdlog::info("received {}: stopping", sig == SIGTERM ? "SIGTERM" : "SIGINT");
      return true;
    }
  }
}

std::unique_ptr<FrameSource> MakeSource(const CameraConfig& camera) {
  if (camera.source == CameraConfig::Source::kAravis) {
    return std::make_unique<AravisSource>(camera.aravis);
  }
  return std::make_unique<ReplaySource>(camera.replay);
}

void PrintResult(const json& doc, const std::string& state_dir) {
  const json k = doc.value("intrinsics", json::object());
  std::printf("calibration: %s, %s, RMS %.4f px over %zu views\n",
              doc.value("method", "?").c_str(), doc.value("termination", "?").c_str(),
              doc.value("rms_px", 0.0), doc.contains("views") ? doc["views"].size() : size_t{0});
  std::printf("fx %.4f  fy %.4f  skew %.5f  cx %.4f  cy %.4f\n", k.value("fx", 0.0),
              k.value("fy", 0.0), k.value("skew", 0.0), k.value("cx", 0.0), k.value("cy", 0.0));
  std::printf("k1 %.6f  k2 %.6f  p1 %.6e  p2 %.6e  k3 %.6f\n", k.value("k1", 0.0),
              k.value("k2", 0.0), k.value("p1", 0.0), k.value("p2", 0.0), k.value("k3", 0.0));
  if (doc.contains("validation") && doc["validation"].is_object() &&
      doc["validation"].contains("held_out_rms_px")) {
    std::printf("held-out (leave one view out) RMS %.4f px\n",
                doc["validation"]["held_out_rms_px"].get<double>());
  }
  if (doc.contains("verdict")) {
    std::printf("verdict: %s\n", doc["verdict"].get<std::string>().c_str());
    if (doc.contains("verdict_reasons")) {
      for (const auto& r : doc["verdict_reasons"]) {
        std::printf("  - %s\n", VerdictReasonText(r).c_str());
      }
    }
  }
  (void)state_dir;
}

}  // namespace

int RunRunCommand(const std::vector<std::string>& args) {
  RunArgs run;
  for (const auto& a : args) {
    if (a == "--help" || a == "-h") {
      std::fputs(kUsage, stdout);
      return 0;
    }
  }
  if (const std::string e = ParseArgs(args, &run); !e.empty()) {
    std::fprintf(stderr, "calibd run: %s\n%s", e.c_str(), kUsage);
    return 2;
  }

  const ConfigLoadResult loaded = LoadConfig(run.config);
  if (!loaded.ok()) {
    for (const auto& e : loaded.errors) std::fprintf(stderr, "calibd run: %s\n", e.c_str());
    std::fprintf(stderr, "calibd run: %zu problem(s) in %s; nothing was started\n",
                 loaded.errors.size(), run.config.c_str());
    return ConfigExitStatus(loaded.errors);
  }
  const Config& config = loaded.config;

  auto logger = spdlog::stderr_color_mt("calibd");
  spdlog::set_default_logger(logger);
  spdlog::set_level(spdlog::level::from_str(config.log.level));
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ %v");
  spdlog::info("calibd {} starting: config {}, camera {}, state {}", CALIBD_VERSION, run.config,
               CameraSourceName(config.camera.source), config.state_dir);

  // SIGTERM and SIGINT are taken by the main thread only (sigtimedwait): block them before any
  // thread starts, so every thread inherits the mask. A client that disconnects must not kill
  // the daemon: SIGPIPE is ignored (the server also writes with MSG_NOSIGNAL).
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  signal(SIGPIPE, SIG_IGN);

  std::atomic<ControlServer*> server_ptr{nullptr};
  std::string error;
  auto service = CalibrationService::Create(
      config, MakeSource(config.camera),
      [&server_ptr](const std::string& kind, const json& data) {
        if (ControlServer* s = server_ptr.load()) s->Publish(kind, data);
      },
      &error);
  if (!service) {
    spdlog::critical("{}", error);
    return 1;
  }

  ControlServerOptions server_options;
  server_options.socket_path = config.control.socket;
  server_options.listen_fd = TakeListenSocket(config.control.socket, &error);
  if (server_options.listen_fd < 0 && !error.empty()) {
    // systemd handed over a socket for another path: only an edit of the configuration (or
    // of the socket unit) fixes that, so do not let the unit restart in a loop.
    spdlog::critical("{}", error);
    return kExitConfigError;
  }
  server_options.policy.allow_uids = config.control.allow_uids;
  server_options.policy.allow_gids = config.control.allow_gids;
  server_options.policy.daemon_uid = static_cast<uint32_t>(getuid());
  server_options.daemon_version = CALIBD_VERSION;
  CalibrationService* svc = service.get();
  auto server = ControlServer::Start(
      server_options,
      [svc](const ControlRequest& request, const PeerCredentials&) {
        return svc->HandleRequest(request);
      },
      &error);
  if (!server) {
    spdlog::critical("control socket: {}", error);
    return 1;
  }
  server_ptr.store(server.get());
  spdlog::info("control socket {}{}", server->socket_path(),
               server_options.listen_fd >= 0 ? " (from systemd)" : "");

  service->Start();
  NotifyReady("listening on " + server->socket_path());

  int status = 0;
  bool stopped = false;
  if (run.once) {
    const auto deadline =
        std::chrono::steady_clock::now() +
        std::chrono::milliseconds(static_cast<int64_t>(run.timeout_s * 1000.0));
    auto time_left = [&] {
      return std::chrono::duration_cast<std::chrono::milliseconds>(
          deadline - std::chrono::steady_clock::now());
    };
    auto request = [&](ControlCommand command, bool force = false) {
      ControlRequest r;
      r.command = command;
      r.force = force;
      return service->HandleRequest(r);
    };
    status = 1;
    json reply = request(ControlCommand::kStartCapture);
    if (!reply.value("ok", false)) spdlog::warn("start_capture: {}", reply.dump());
    // Capture until complete, checking for signals between short waits.
    while (!stopped && !service->CaptureComplete() && time_left().count() > 0) {
      service->WaitForCaptureComplete(std::chrono::milliseconds(200));
      stopped = WaitForSignal(signals, std::chrono::milliseconds(1));
    }
    if (!stopped && !service->CaptureComplete()) {
      spdlog::error("--once: capture not complete after {} s: {}", run.timeout_s,
                    service->Status()["capture"].dump());
    } else if (!stopped) {
      reply = request(ControlCommand::kCalibrate);
      if (!reply.value("ok", false)) {
        spdlog::error("calibrate: {}", reply["error"].value("message", ""));
      } else {
        while (!stopped && time_left().count() > 0 &&
               service->WaitForState({ServiceState::kDone, ServiceState::kFailed,
                                      ServiceState::kIdle},
                                     std::chrono::milliseconds(200)) ==
                   ServiceState::kCalibrating) {
          stopped = WaitForSignal(signals, std::chrono::milliseconds(1));
        }
        const ServiceState s = service->state();
        if (s == ServiceState::kDone) {
          const json candidate = service->Candidate();
          PrintResult(candidate, config.state_dir);
          reply = request(ControlCommand::kSave);
          if (reply.value("ok", false)) {
            std::printf("activated %s in %s/active/\n",
                        reply["active"].value("id", "").c_str(), config.state_dir.c_str());
            status = 0;
          } else {
            std::printf("not activated: %s\n", reply["error"].value("message", "").c_str());
          }
        } else if (s == ServiceState::kFailed) {
          const json failure = service->Status().value("failure", json::object());
          std::printf("calibration failed: %s\n",
                      failure.value("message", std::string("?")).c_str());
        } else if (!stopped) {
          spdlog::error("--once: calibration did not finish within {} s", run.timeout_s);
        }
      }
    }
  } else {
    // `systemctl status` shows the state line, updated when it changes.
    std::string shown;
    while (!WaitForSignal(signals, std::chrono::seconds(1))) {
      const json st = service->Status();
      std::string line = st.value("state", "?") + ", " +
                         std::to_string(st["capture"].value("kept", 0)) + " views kept, camera " +
                         (st["camera"].value("connected", false) ? "connected" : "not connected");
      if (st["active"].is_object()) line += ", active " + st["active"].value("id", "?");
      if (line != shown) NotifyStatus(shown = line);
    }
  }

  NotifyStopping();
  const auto t0 = std::chrono::steady_clock::now();
  service->Shutdown();
  server_ptr.store(nullptr);
  server->Stop();
  spdlog::info("stopped in {:.2f} s", std::chrono::duration<double>(
                                          std::chrono::steady_clock::now() - t0)
                                          .count());
  std::fflush(stdout);
  return status;
}

}  // namespace calibd
