// `status` round-trip latency over the real control socket (ControlServer + CalibrationService
// in this process, on the bundled replay stream at 30 fps, state in a temp dir), side by side
// in one run:
//   BM_StatusIdle                    nothing else happens (the baseline);
//   BM_StatusWhileCancelAndSave      another client loops: `calibrate` (QPSO, a long budget),
//                                    wait until the optimizer runs, `cancel`, then `save`
//                                    (writes and fsyncs an activation). Only the status requests
//                                    sent while that client's `cancel` or `save` was waiting
//                                    for its reply are counted under during_cancel / during_save.
// Counters, in ms: p50, p99 and max of each set, and how many samples each holds. The goal
// (issue 13): under 50 ms while a cancel or a save is in progress.
//
//   build/bench/service_latency_bench [--benchmark_filter=...]
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <benchmark/benchmark.h>
#include <nlohmann/json.hpp>

#include "daemon/calibration_service.h"
#include "daemon/config.h"
#include "daemon/control_server.h"
#include "drivers/replay_source.h"
#include "tests/daemon/daemon_harness.h"

namespace {

using nlohmann::json;
using namespace std::chrono_literals;
using calibd::testing::Call;
using Clock = std::chrono::steady_clock;

// The daemon in-process, with a capture session of real views, and two clients.
struct Harness {
  calibd::testing::TempDir dir{"bench-latency"};
  std::unique_ptr<calibd::CalibrationService> service;
  std::unique_ptr<calibd::ControlServer> server;
  std::unique_ptr<calibd::ControlClient> watcher;     // the measured status requests
  std::unique_ptr<calibd::ControlClient> controller;  // calibrate, cancel, save
  std::atomic<calibd::ControlServer*> publish{nullptr};
  std::string error;

  ~Harness() {
    publish.store(nullptr);
    server.reset();
    service.reset();
  }

  static json CandidateDocument() {
    return {{"schema", "calibd.calibration/1"},
            {"usable", true},
            {"method", "lm"},
            {"termination", "converged"},
            {"image_size", {1624, 1234}},
            {"board", {{"cols", 11}, {"rows", 8}, {"square_mm", 30.0}}},
            {"intrinsics", {{"fx", 1200.0}, {"fy", 1201.0}, {"cx", 812.0}, {"cy", 617.0}}},
            {"free_parameters", {"fx", "fy", "cx", "cy"}},
            {"rms_px", 0.25},
            {"verdict", "pass"},
            {"verdict_reasons", json::array()}};
  }

  bool Start() {
    json j = calibd::testing::ReplayConfig(dir.path());
    // A long optimisation, so that `cancel` stops a running QPSO.
    j["calibration"] = {{"method", "qpso"}, {"particles", 50}, {"iterations", 100000}, {"seed", 1}};
    j["log"] = {{"level", "warn"}};
    const calibd::ConfigLoadResult loaded = calibd::ParseConfig(j.dump(), "bench", dir.path());
    if (!loaded.ok()) {
      error = loaded.errors.front();
      return false;
    }
    // A candidate for `save` to activate (each loop makes it active again: a new history
    // entry, its files written and fsynced), as a finished calibration would have left it.
    std::filesystem::create_directories(loaded.config.state_dir);
    std::ofstream(loaded.config.state_dir + "/candidate.json") << CandidateDocument().dump(2);
    service = calibd::CalibrationService::Create(
        loaded.config, std::make_unique<calibd::ReplaySource>(loaded.config.camera.replay),
        [this](const std::string& kind, const json& data) {
          if (calibd::ControlServer* s = publish.load()) s->Publish(kind, data);
        },
        &error);
    if (!service) return false;
    calibd::ControlServerOptions options;
    options.socket_path = dir / "calibd.sock";
    options.policy.daemon_uid = ::getuid();
    calibd::CalibrationService* svc = service.get();
    server = calibd::ControlServer::StartAsync(
        options,
        [svc](const calibd::ControlRequest& request, const calibd::PeerCredentials&,
              calibd::ControlServer::Responder respond) {
          svc->HandleRequest(request, [respond](json reply) { respond(std::move(reply)); });
        },
        &error);
    if (!server) return false;
    publish.store(server.get());
    service->Start();
    watcher = calibd::ControlClient::Connect(options.socket_path, 5s, &error);
    controller = calibd::ControlClient::Connect(options.socket_path, 5s, &error);
    if (!watcher || !controller) return false;
    // Real views for the calibrations.
    Call(*controller, "start_capture");
    const json s = calibd::testing::WaitForStatus(
        *controller, [](const json& st) { return st["capture"].value("kept", 0) >= 6; }, 120s);
    Call(*controller, "stop_capture");
    if (s["capture"].value("kept", 0) < 6) {
      error = "fewer than 6 views kept in 120 s";
      return false;
    }
    return true;
  }
};

Harness* TheHarness() {
  static Harness* h = [] {
    auto* harness = new Harness();
    if (!harness->Start()) {
      std::fprintf(stderr, "service_latency_bench: cannot start: %s\n", harness->error.c_str());
      std::exit(1);
    }
    return harness;
  }();
  return h;
}

struct Sample {
  Clock::time_point sent;
  double ms;
};

double Ms(Clock::duration d) { return std::chrono::duration<double, std::milli>(d).count(); }

void Report(benchmark::State& state, const std::string& prefix, std::vector<double> ms) {
  std::sort(ms.begin(), ms.end());
  auto at = [&](double q) {
    return ms.empty() ? 0.0 : ms[std::min(ms.size() - 1, static_cast<size_t>(q * ms.size()))];
  };
  state.counters[prefix + "_p50_ms"] = at(0.50);
  state.counters[prefix + "_p99_ms"] = at(0.99);
  state.counters[prefix + "_max_ms"] = ms.empty() ? 0.0 : ms.back();
  state.counters[prefix + "_samples"] = static_cast<double>(ms.size());
}

// One status round trip on the watcher connection.
Sample Status(Harness& h, int* failures) {
  const auto t0 = Clock::now();
  const json reply = Call(*h.watcher, "status", json::object(), 10s);
  const auto t1 = Clock::now();
  if (!reply.value("ok", false)) ++*failures;
  return {t0, Ms(t1 - t0)};
}

void BM_StatusIdle(benchmark::State& state) {
  Harness& h = *TheHarness();
  std::vector<double> ms;
  int failures = 0;
  for (auto _ : state) ms.push_back(Status(h, &failures).ms);
  state.counters["failures"] = failures;
  Report(state, "idle", ms);
}
BENCHMARK(BM_StatusIdle)->Iterations(2000)->UseRealTime()->Unit(benchmark::kMillisecond);

void BM_StatusWhileCancelAndSave(benchmark::State& state) {
  Harness& h = *TheHarness();
  struct Interval {
    Clock::time_point from, to;
    bool save;
  };
  std::mutex mu;
  std::vector<Interval> intervals;
  std::atomic<bool> done{false};
  std::atomic<int> cancels{0}, saves{0}, saves_ok{0};
  std::thread other([&] {
    auto& c = *h.controller;
    while (!done) {
      if (!Call(c, "calibrate").value("ok", false)) break;
      // Until QPSO runs (its first progress), then cancel it.
      while (!done) {
        const json s = Call(c, "status");
        if (s["optimizer"].value("phase", "") == "qpso" && s["optimizer"].value("iteration", 0) > 0)
          break;
        std::this_thread::sleep_for(5ms);
      }
      auto t0 = Clock::now();
      Call(c, "cancel", json::object(), 30s);
      auto t1 = Clock::now();
      ++cancels;
      {
        std::lock_guard lock(mu);
        intervals.push_back({t0, t1, false});
      }
      t0 = Clock::now();
      const json saved = Call(c, "save", json::object(), 30s);
      t1 = Clock::now();
      ++saves;
      if (saved.value("ok", false)) ++saves_ok;
      std::lock_guard lock(mu);
      intervals.push_back({t0, t1, true});
    }
  });
  std::vector<Sample> samples;
  int failures = 0;
  for (auto _ : state) samples.push_back(Status(h, &failures));
  done = true;
  other.join();
  std::vector<double> all, during_cancel, during_save;
  for (const Sample& s : samples) {
    all.push_back(s.ms);
    for (const Interval& i : intervals) {
      if (s.sent >= i.from && s.sent <= i.to) {
        (i.save ? during_save : during_cancel).push_back(s.ms);
        break;
      }
    }
  }
  state.counters["failures"] = failures;
  state.counters["cancels"] = cancels.load();
  state.counters["saves"] = saves.load();
  state.counters["saves_ok"] = saves_ok.load();
  Report(state, "all", all);
  Report(state, "during_cancel", during_cancel);
  Report(state, "during_save", during_save);
}
BENCHMARK(BM_StatusWhileCancelAndSave)
    ->Iterations(4000)
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
