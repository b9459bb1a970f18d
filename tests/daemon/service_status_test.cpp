// Status and event assembly from hand-made snapshots: every field the protocol documents is
// present with its type, the optional ones exactly when their condition holds, and the
// summaries are those of the typed documents' members. Also the
// event queue: events leave in the order they were queued, whichever threads queue them.
#include "daemon/service_status.h"

#include <algorithm>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "daemon/service_events.h"

namespace calibd {
namespace {

using json = nlohmann::json;

TEST(ServiceStatusTest, TheStatusOfAFreshServiceHasEveryFieldAndNoOptionalOne) {
  StatusInputs in;
  in.state_since = "2026-12-17T12:00:00.000Z";
  in.capture.target = 12;
  const json s = BuildStatus(in);
  for (const char* key : {"state", "state_since", "camera", "capture", "optimizer", "result",
                          "active", "history", "verification", "counters"}) {
    EXPECT_TRUE(s.contains(key)) << key;
  }
  EXPECT_FALSE(s["camera"].contains("latency")) << "no frame processed yet";
  EXPECT_FALSE(s.contains("error"));  // an ok reply reserves it
  EXPECT_FALSE(s.contains("failure"));
  EXPECT_FALSE(s.contains("verification_progress"));
  EXPECT_EQ(s["state"], "idle");
  EXPECT_EQ(s["camera"]["source"], "replay");
  EXPECT_EQ(s["camera"]["state"], "closed");
  EXPECT_FALSE(s["camera"].contains("error"));
  EXPECT_EQ(s["capture"]["target"], 12);
  EXPECT_EQ(s["capture"]["missing"], json::array({"no frame seen yet"}));
  EXPECT_FALSE(s["capture"].contains("next_pose"));
  EXPECT_FALSE(s["capture"].contains("uncertainty"));
  EXPECT_EQ(s["optimizer"]["method"], "hybrid");
  EXPECT_EQ(s["optimizer"]["running"], false);
  EXPECT_TRUE(s["result"].is_null());
  EXPECT_TRUE(s["active"].is_null());
  EXPECT_TRUE(s["verification"].is_null());
}

TEST(ServiceStatusTest, OptionalFieldsAppearExactlyWithTheirCondition) {
  StatusInputs in;
  in.state = ServiceState::kFailed;
  in.failure = "too few views";
  in.camera.error = "no camera";
  in.camera.last_invalid = "frame 3: empty";
  in.camera.fps = 29.987654;
  in.capture.guidance = CaptureGuidance{};
  in.capture.guidance->next_pose.valid = true;
  in.capture.guidance->next_pose.text = "tilt left";
  in.capture.has_uncertainty = true;
  in.capture.uncertainty_views = 5;
  in.capture.error = "frames are 10x10";
  in.capture.session_save_error = "disk full";
  in.verification_progress = std::make_pair(2, 5);
  const json s = BuildStatus(in);
  EXPECT_EQ(s["failure"]["message"], "too few views");
  EXPECT_EQ(s["camera"]["error"], "no camera");
  EXPECT_EQ(s["camera"]["last_invalid"], "frame 3: empty");
  EXPECT_EQ(s["camera"]["fps"], 29.99);  // rounded to 0.01
  EXPECT_EQ(s["capture"]["next_pose"], "tilt left");
  EXPECT_EQ(s["capture"]["uncertainty"]["views"], 5);
  EXPECT_EQ(s["capture"]["error"], "frames are 10x10");
  EXPECT_EQ(s["capture"]["session_save_error"], "disk full");
  EXPECT_EQ(s["verification_progress"], json({{"kept", 2}, {"target", 5}}));
  in.state = ServiceState::kIdle;  // failure only in state failed
  EXPECT_FALSE(json(BuildStatus(in)).contains("failure"));
}

// Prometheus needs every series from the start: each map of status.counters has all its
// keys, 0 until counted, and what was counted comes through (an unknown key included).
TEST(ServiceStatusTest, CountersHaveEveryKeyFromTheStartAndCarryWhatWasCounted) {
  StatusInputs in;
  json c = json(BuildStatus(in))["counters"];
  EXPECT_EQ(c["views_kept"], 0);
  EXPECT_EQ(c["activations"], 0);
  EXPECT_EQ(c["views_rejected"], json({{"blurred", 0},
                                       {"border", 0},
                                       {"detection_failed", 0},
                                       {"duplicate", 0},
                                       {"moving", 0},
                                       {"no_board", 0}}));
  EXPECT_EQ(c["calibrations"], json({{"cancelled", 0}, {"fail", 0}, {"failed", 0}, {"pass", 0}}));
  EXPECT_EQ(c["verifications"],
            json({{"degraded", 0}, {"drifted", 0}, {"ok", 0}, {"undecided", 0}}));

  in.counters.views_kept = 7;
  in.counters.views_rejected = {{"moving", 40}};
  in.counters.calibrations = {{"pass", 2}, {"cancelled", 1}};
  in.counters.activations = 2;
  in.counters.verifications = {{"undecided", 3}, {"a newer verdict", 1}};
  c = json(BuildStatus(in))["counters"];
  EXPECT_EQ(c["views_kept"], 7);
  EXPECT_EQ(c["views_rejected"]["moving"], 40);
  EXPECT_EQ(c["views_rejected"]["blurred"], 0);
  EXPECT_EQ(c["calibrations"]["pass"], 2);
  EXPECT_EQ(c["calibrations"]["cancelled"], 1);
  EXPECT_EQ(c["calibrations"]["failed"], 0);
  EXPECT_EQ(c["activations"], 2);
  EXPECT_EQ(c["verifications"]["undecided"], 3);
  EXPECT_EQ(c["verifications"]["a newer verdict"], 1);
  EXPECT_EQ(c["verifications"]["ok"], 0);
}

TEST(ServiceStatusTest, FrameLatencyIsTheNearestRankQuantilesOfTheWindow) {
  EXPECT_FALSE(FrameLatencyOf({}, 0, 0.0).has_value());
  // 1..100 ms, not in order: the median is the 50th value, the 99th percentile the 99th.
  std::vector<double> window;
  for (int i = 1; i <= 100; ++i) window.push_back((i * 37) % 100 + 1);  // 37 is prime to 100
  const auto l = FrameLatencyOf(window, 1234, 5678.5);
  ASSERT_TRUE(l.has_value());
  EXPECT_EQ(l->samples, 100);
  EXPECT_EQ(l->p50_ms, 50.0);
  EXPECT_EQ(l->p99_ms, 99.0);
  EXPECT_EQ(l->max_ms, 100.0);
  EXPECT_EQ(l->frames, 1234u);
  EXPECT_EQ(l->total_ms, 5678.5);
  // One frame: every figure is that frame's.
  const auto one = FrameLatencyOf({3.25}, 1, 3.25);
  EXPECT_EQ(one->p50_ms, 3.25);
  EXPECT_EQ(one->p99_ms, 3.25);
  EXPECT_EQ(one->max_ms, 3.25);
  // 300 frames, one slow: the median and p99 do not see it (3 frames above p99's rank), the
  // maximum does.
  std::vector<double> mostly_fast(300, 2.0);
  mostly_fast[123] = 80.0;
  const auto slow = FrameLatencyOf(mostly_fast, 300, 678.0);
  EXPECT_EQ(slow->p99_ms, 2.0);
  EXPECT_EQ(slow->max_ms, 80.0);

  StatusInputs in;
  in.latency = one;
  EXPECT_EQ(json(BuildStatus(in))["camera"]["latency"], json({{"samples", 1},
                                                              {"p50_ms", 3.25},
                                                              {"p99_ms", 3.25},
                                                              {"max_ms", 3.25},
                                                              {"frames", 1},
                                                              {"total_ms", 3.25}}));
}

TEST(ServiceStatusTest, SummariesComeFromTheTypedDocumentsMembers) {
  CalibrationDocument d;
  d.rms_px = 0.3;
  d.method = "hybrid";
  d.views.resize(3);
  d.verdict = "fail";
  VerdictReason reason;
  reason.text = "too few views";
  d.verdict_reasons.push_back(reason);
  const json r = ResultSummaryOf(d);
  EXPECT_EQ(r["rms_px"], 0.3);
  EXPECT_EQ(r["method"], "hybrid");
  EXPECT_EQ(r["views"], 3);
  EXPECT_EQ(r["verdict"], "fail");
  EXPECT_EQ(r["verdict_reasons"], json::array({"too few views"}));
  EXPECT_FALSE(r.contains("held_out_rms_px"));  // not validated
  EXPECT_EQ(r["intrinsics"].size(), static_cast<size_t>(CameraIntrinsics::kNumOpenCv5Params));
  d.validation.ok = true;
  d.validation.held_out_rms_px = 0.4;
  EXPECT_EQ(json(ResultSummaryOf(d))["held_out_rms_px"], 0.4);

  d.id = "20261217T120000.000Z";
  d.verdict = "pass";
  EXPECT_EQ(json(ActiveSummaryOf(d)), json({{"id", "20261217T120000.000Z"},
                                            {"activated_at", ""},
                                            {"rms_px", 0.3},
                                            {"verdict", "pass"}}));
}

// status.result.intrinsics (and intrinsics_std) name exactly the result's model's parameters:
// rational adds k4 k5 k6, thin_prism also s1..s4, a fisheye has k1..k4 and no p1 p2.
TEST(ServiceStatusTest, TheResultsParametersAreExactlyItsModels) {
  CalibrationDocument d;
  d.intrinsics.fx_px = 1000;
  d.intrinsics.k1 = -0.1;
  d.intrinsics.k4 = 0.05;
  d.uncertainty.ok = true;
  d.uncertainty.names = {"fx", "k1", "k4"};
  d.uncertainty.std = {0.5, 0.001, 0.002};
  const auto keys = [](const json& j) {
    std::vector<std::string> out;
    for (const auto& [key, value] : j.items()) out.push_back(key);
    std::sort(out.begin(), out.end());
    return out;
  };
  using V = std::vector<std::string>;
  d.intrinsics.model = LensModel::kRational;
  json r = ResultSummaryOf(d);
  EXPECT_EQ(keys(r["intrinsics"]),
            (V{"cx", "cy", "fx", "fy", "k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2", "skew"}));
  EXPECT_EQ(r["intrinsics"]["k4"], 0.05);
  EXPECT_EQ(r["intrinsics_std"]["k4"], 0.002);
  EXPECT_EQ(r["intrinsics_std"]["k5"], 0.0);  // not estimated
  d.intrinsics.model = LensModel::kThinPrism;
  EXPECT_EQ(json(ResultSummaryOf(d))["intrinsics"].size(), 17u);
  d.intrinsics.model = LensModel::kFisheye;
  r = ResultSummaryOf(d);
  EXPECT_EQ(keys(r["intrinsics"]), (V{"cx", "cy", "fx", "fy", "k1", "k2", "k3", "k4", "skew"}));
  EXPECT_EQ(keys(r["intrinsics_std"]), keys(r["intrinsics"]));
  // Read back by the protocol's reader, every field.
  const auto back = r["intrinsics"].get<protocol::Intrinsics>();
  EXPECT_EQ(back.k4, 0.05);
  EXPECT_FALSE(back.p1.has_value());
}

TEST(ServiceStatusTest, AVerificationSummaryHasTheRefitFiguresOnlyWhenARefitRan) {
  VerificationResult r;
  r.usable = true;
  r.verdict = Verdict::kDegraded;
  r.reasons = {"residuals 2.0x predicted"};
  r.calibration_id = "20261217T120000.000Z";
  r.residuals.rms_px = 0.5;
  r.residuals.residual_ratio = 2.0;
  json v = VerificationSummaryOf(r, "2026-12-17T12:00:00.000Z", 5, "request");
  EXPECT_EQ(v["verdict"], "degraded");
  EXPECT_EQ(v["views"], 5);
  EXPECT_EQ(v["trigger"], "request");
  EXPECT_EQ(v["residual_rms_px"], 0.5);
  EXPECT_EQ(v["residual_ratio"], 2.0);
  EXPECT_FALSE(v.contains("significance_sigma"));  // no refit was run
  EXPECT_FALSE(v.contains("error"));               // an empty error is none
  r.refit.run = true;
  r.refit.significance_sigma = 3.5;
  v = VerificationSummaryOf(r, "t", 5, "periodic");
  EXPECT_EQ(v["significance_sigma"], 3.5);
  EXPECT_TRUE(v.contains("projection_rms_px"));
  // One that could not decide: verdict null, the error, nothing of a decision.
  r.usable = false;
  r.error = "too few corners";
  v = VerificationSummaryOf(r, "t", 5, "request");
  EXPECT_TRUE(v["verdict"].is_null());
  EXPECT_EQ(v["error"], "too few corners");
  EXPECT_EQ(v["calibration_id"], "");
  EXPECT_FALSE(v.contains("views"));
  EXPECT_FALSE(v.contains("residual_rms_px"));
}

TEST(ServiceStatusTest, EventPayloadsCarryTheirFields) {
  protocol::Status status;
  status.state = "done";
  const json state = StateEventData(ServiceState::kDone, ServiceState::kCalibrating, "why", status);
  EXPECT_EQ(state["state"], "done");
  EXPECT_EQ(state["previous"], "calibrating");
  EXPECT_EQ(state["reason"], "why");
  EXPECT_EQ(state["status"]["state"], "done");
  CalibrationProgress p;
  p.phase = "qpso";
  const json progress = ProgressEventData(p);
  EXPECT_EQ(progress["phase"], "qpso");
  EXPECT_EQ(progress["parameters"].size(),
            static_cast<size_t>(CameraIntrinsics::kNumOpenCv5Params));
  CapturedView view;
  view.frame_id = 9;
  view.reason = "first view";
  EXPECT_EQ(json(VerificationViewEventData(view, 1))["verification"], true);
  const json rejected = RejectedViewEventData(4, RejectReason::kNoBoard, 0, 0.0);
  EXPECT_EQ(rejected["kept"], false);
  EXPECT_FALSE(rejected.contains("missing"));
  CalibrationDocument d;
  const json result = ResultEventData(d);
  EXPECT_FALSE(result.contains("activated"));
  EXPECT_EQ(json(ResultEventData(d, "20261217T120000.000Z"))["activated"], "20261217T120000.000Z");
}

TEST(ServiceEventsTest, EventsLeaveInTheOrderTheyWereQueuedFromManyThreads) {
  std::vector<int> seen;
  EventQueue queue([&](const std::string&, const json& data) { seen.push_back(data["n"]); });
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < 100; ++i) {
        queue.Queue("x", {{"n", t * 1000 + i}});
        if (i % 10 == 0) queue.Flush();
      }
    });
  }
  for (auto& t : threads) t.join();
  queue.Flush();
  ASSERT_EQ(seen.size(), 400u);
  // Each thread's events in its own order (the queue never reorders).
  for (int t = 0; t < 4; ++t) {
    int last = -1;
    for (int n : seen) {
      if (n / 1000 != t) continue;
      EXPECT_GT(n, last);
      last = n;
    }
  }
  EXPECT_EQ(queue.Pending(), 0u);
}

}  // namespace
}  // namespace calibd
