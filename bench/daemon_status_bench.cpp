// `status` round-trip latency over the control socket of a real `calibd run`, in three
// phases measured in one run, side by side (the machine's noise hits them alike):
//   idle         the daemon streams the replay at 30 fps and does nothing else (baseline);
//   capturing    it also runs the prefilter, detection and the scheduler on every frame;
//   calibrating  the QPSO worker runs on the kept views (2 threads) while frames arrive.
// Each phase: N requests, one at a time, on one connection, plus a subscriber connection
// that reads every event. Prints p50, p90, p99 and max per phase.
//
//   build/bench/daemon_status_bench [--requests N]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "tests/daemon/daemon_harness.h"

using nlohmann::json;
using namespace std::chrono_literals;
using calibd::testing::Call;

namespace {

struct Percentiles {
  double p50 = 0, p90 = 0, p99 = 0, max = 0;
  int failures = 0;
};

Percentiles Measure(calibd::ControlClient& client, int n) {
  std::vector<double> us;
  us.reserve(n);
  Percentiles p;
  for (int i = 0; i < n; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    const json reply = Call(client, "status", {}, 5s);
    const auto t1 = std::chrono::steady_clock::now();
    if (!reply.value("ok", false)) {
      ++p.failures;
      continue;
    }
    us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
  }
  std::sort(us.begin(), us.end());
  auto at = [&](double q) {
    return us.empty() ? 0.0 : us[std::min(us.size() - 1, size_t(q * us.size()))];
  };
  p.p50 = at(0.50);
  p.p90 = at(0.90);
  p.p99 = at(0.99);
  p.max = us.empty() ? 0.0 : us.back();
  return p;
}

void Print(const char* phase, const Percentiles& p, const json& status) {
  std::printf(
      "%-12s p50 %7.0f us  p90 %7.0f us  p99 %7.0f us  max %7.0f us  failures %d"
      "  (state %s, fps %.1f, frames %d)\n",
      phase, p.p50, p.p90, p.p99, p.max, p.failures, status.value("state", "?").c_str(),
      status["camera"].value("fps", 0.0), status["camera"].value("frames", 0));
}

}  // namespace

int main(int argc, char** argv) {
  int n = 20000;
  for (int i = 1; i + 1 < argc; ++i) {
    if (std::string(argv[i]) == "--requests") n = std::atoi(argv[i + 1]);
  }
  calibd::testing::TempDir dir("bench-status");
  json config = calibd::testing::ReplayConfig(dir.path());
  // A long optimisation, so that the calibrating phase is measured while QPSO runs.
  config["calibration"] = {
      {"method", "qpso"}, {"particles", 50}, {"iterations", 100000}, {"seed", 1}};
  const std::string socket = config["control"]["socket"];
  calibd::testing::DaemonProcess daemon(calibd::testing::WriteConfig(dir.path(), config),
                                        dir / "daemon.log");
  std::string error;
  auto client = daemon.Connect(socket, 10s, &error);
  auto subscriber = daemon.Connect(socket, 10s, &error);
  if (!client || !subscriber) {
    std::fprintf(stderr, "cannot connect: %s\n%s", error.c_str(), daemon.Log().c_str());
    return 1;
  }
  Call(*subscriber, "subscribe");
  std::atomic<bool> done{false};
  std::atomic<int> events{0};
  std::thread reader([&] {
    json e;
    std::string err;
    while (!done) {
      if (subscriber->NextEvent(&e, 100ms, &err)) ++events;
    }
  });
  calibd::testing::WaitForStatus(
      *client, [](const json& s) { return s["camera"].value("frames", 0) > 30; }, 20s);

  std::printf("status round trip, %d requests per phase\n", n);
  Percentiles idle = Measure(*client, n);
  Print("idle", idle, Call(*client, "status"));

  Call(*client, "start_capture");
  std::this_thread::sleep_for(500ms);
  Percentiles capturing = Measure(*client, n);
  Print("capturing", capturing, Call(*client, "status"));

  calibd::testing::WaitForStatus(
      *client, [](const json& s) { return s["capture"].value("kept", 0) >= 8; }, 60s);
  Call(*client, "calibrate");
  calibd::testing::WaitForStatus(
      *client, [](const json& s) { return s["optimizer"].value("phase", "") == "qpso"; }, 30s);
  Percentiles calibrating = Measure(*client, n);
  const json last = Call(*client, "status");
  Print("calibrating", calibrating, last);
  std::printf("optimizer iteration %d during the phase; %d events read by the subscriber\n",
              last["optimizer"].value("iteration", 0), events.load());
  // Cancellation: the reply comes once the worker has stopped (state idle).
  const auto t0 = std::chrono::steady_clock::now();
  const json cancelled = Call(*client, "cancel");
  std::printf(
      "cancel during QPSO: %.1f ms until the worker had stopped (reply %s)\n",
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count(),
      cancelled.value("state", "?").c_str());
  done = true;
  reader.join();
  daemon.Signal(SIGTERM);
  daemon.Wait(5s);
  return 0;
}
