// calibctl: its formatting of canned status/result/event JSON (complete, partial, null and
// wrongly typed fields never crash), the progress bar, the command line (each command's
// request, each usage error), and the built binary run against a fake server thread inside
// the test (exit statuses 0/1/2/3, --json output, watch --until-done).
#include "ctl/calibctl_format.h"

#include <poll.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <mutex>
#include <sstream>
#include <thread>

#include <gtest/gtest.h>

#include "protocol/control_protocol.h"

namespace calibd::ctl {
namespace {

using json = nlohmann::json;

json CannedStatus() {
  return json::parse(R"json({
    "state": "capturing", "state_since": "2026-12-13T18:15:00Z",
    "camera": {"source": "replay", "connected": true, "state": "streaming", "frames": 1234,
               "incomplete": 0, "skipped": 3, "fps": 29.97,
               "latency": {"samples": 300, "p50_ms": 0.31, "p99_ms": 10.5, "max_ms": 14.31,
                           "frames": 1234, "total_ms": 2000.0}},
    "counters": {"views_kept": 14, "views_rejected": {"moving": 40},
                 "calibrations": {"pass": 2, "fail": 1, "failed": 0, "cancelled": 0},
                 "activations": 1, "verifications": {"ok": 3, "drifted": 0}},
    "capture": {"kept": 12, "target": 20, "coverage": 0.63, "border_coverage": 0.5,
                "ready": false, "missing": ["cell r0c7 (top-right corner)", "tilt left"],
                "rejected": {"moving": 40, "blurred": 3, "duplicate": 7}, "frames_seen": 900,
                "next_pose": "push the board past the top-right corner of the image (cell r0c7)"},
    "optimizer": {"method": "hybrid", "model": "auto", "phase": "qpso", "iteration": 120,
                  "iterations": 600,
                  "best_fitness": 12.5, "running": true},
    "result": {"rms_px": 0.012, "model": "rational", "views": 15, "verdict": "pass",
               "verdict_reasons": [],
               "termination": "converged", "finished_at": "2026-12-13T18:10:00Z"},
    "active": {"id": "20261213T181500.123Z", "activated_at": "2026-12-13T18:15:00Z",
               "rms_px": 0.0101, "verdict": "pass"},
    "history": 3})json");
}

// A calibration document as calibd calibrate writes it, trimmed to what calibctl reads.
json CannedResult() {
  return json::parse(R"json({
    "schema": "calibd.calibration/1", "method": "hybrid", "termination": "converged",
    "rms_px": 0.010084, "num_corners": 1200,
    "views": [{"used": true}, {"used": true}, {"used": false, "reason": "no board"}],
    "intrinsics": {"fx": 1891.5872, "fy": 1890.7851, "skew": 0.0, "cx": 813.7781,
                   "cy": 638.5093, "k1": -0.112233, "k2": 0.054321, "p1": 0.0001,
                   "p2": -0.0002, "k3": 0.0},
    "camera_matrix": [[1891.5872, 0.0, 813.7781], [0, 1890.7851, 638.5093], [0, 0, 1]],
    "distortion": [-0.112233, 0.054321, 0.0001, -0.0002, 0.0],
    "uncertainty": {"ok": true,
                    "std": {"fx": 0.054, "fy": 0.052, "skew": 0.0, "cx": 0.060, "cy": 0.058,
                            "k1": 0.000123, "k2": 0.000456, "p1": 0.00001, "p2": 0.00002,
                            "k3": 0.0},
                    "estimated": ["fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2"]},
    "validation": {"ok": true, "held_out_rms_px": 0.01014},
    "verdict": "pass", "verdict_reasons": []})json");
}

bool Contains(const std::string& text, const std::string& part) {
  return text.find(part) != std::string::npos;
}

// The line of `text` that starts with `label`, "" if none.
std::string LineOf(const std::string& text, const std::string& label) {
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) {
    if (line.rfind(label, 0) == 0) return line;
  }
  return "";
}

// Values of every JSON type, and some awkward ones, to put where a field should be.
std::vector<json> OddValues() {
  return {json(nullptr),
          json("text"),
          json(true),
          json(-1),
          json(1e308),
          json(-0.5),
          json::array(),
          json::array({1, "a", nullptr}),
          json::object(),
          json({{"k", {{"deep", 1}}}}),
          json(std::string("\xff\xfe")),
          json(18446744073709551615ull)};
}

// Every way of damaging `value`: each member (recursively) removed or replaced by each odd
// value. Calls `use` on each damaged copy.
void ForEachDamaged(const json& value, const std::function<void(const json&)>& use) {
  if (!value.is_object()) return;
  for (auto it = value.begin(); it != value.end(); ++it) {
    json removed = value;
    removed.erase(it.key());
    use(removed);
    for (const auto& odd : OddValues()) {
      json replaced = value;
      replaced[it.key()] = odd;
      use(replaced);
    }
    ForEachDamaged(it.value(), [&](const json& inner) {
      json nested = value;
      nested[it.key()] = inner;
      use(nested);
    });
  }
}

// ---- Progress bar ----

TEST(CalibctlProgressBarTest, ShowsTheFractionInCellsAndPercent) {
  EXPECT_EQ(ProgressBar(0.0), "[....................]   0%");
  EXPECT_EQ(ProgressBar(0.47), "[#########...........]  47%");
  EXPECT_EQ(ProgressBar(1.0), "[####################] 100%");
  EXPECT_EQ(ProgressBar(0.5, 10), "[#####.....]  50%");
  // Not complete is never shown as 100%.
  EXPECT_EQ(ProgressBar(0.999), "[####################]  99%");
}

TEST(CalibctlProgressBarTest, OutOfRangeIsClampedAndNonNumbersShowADash) {
  EXPECT_EQ(ProgressBar(1.7), ProgressBar(1.0));
  EXPECT_EQ(ProgressBar(-0.3), ProgressBar(0.0));
  EXPECT_EQ(ProgressBar(1e300), ProgressBar(1.0));
  EXPECT_EQ(ProgressBar(NAN), "[....................]   -");
  EXPECT_EQ(ProgressBar(INFINITY), "[....................]   -");
  EXPECT_EQ(ProgressBar(json(nullptr)), "[....................]   -");
  EXPECT_EQ(ProgressBar(json("47%")), "[....................]   -");
  EXPECT_EQ(ProgressBar(json(0.47)), ProgressBar(0.47));
  EXPECT_EQ(ProgressBar(0.5, 0), "[#]  50%");  // width clamped to 1
}

// ---- status ----

TEST(CalibctlFormatTest, StatusShowsEverySection) {
  const std::string text = FormatStatus(CannedStatus());
  EXPECT_EQ(LineOf(text, "state"), "state      capturing since 2026-12-13T18:15:00Z");
  const std::string camera = LineOf(text, "camera");
  EXPECT_TRUE(Contains(camera, "replay, connected (streaming)")) << camera;
  EXPECT_TRUE(Contains(camera, "1234 frames, 0 incomplete, 3 skipped, 29.97 fps")) << camera;
  const std::string capture = LineOf(text, "capture");
  EXPECT_TRUE(Contains(capture, "12 views kept, 20 wanted, coverage")) << capture;
  EXPECT_TRUE(Contains(capture, ProgressBar(0.63))) << capture;
  EXPECT_TRUE(Contains(capture, "border 50%")) << capture;
  EXPECT_TRUE(Contains(capture, "ready: no")) << capture;
  EXPECT_EQ(LineOf(text, "  missing"), "  missing  cell r0c7 (top-right corner)");
  EXPECT_TRUE(Contains(text, "\n           tilt left\n")) << text;
  EXPECT_EQ(LineOf(text, "  next"),
            "  next     push the board past the top-right corner of the image (cell r0c7)");
  const std::string rejected = LineOf(text, "  rejected");
  EXPECT_TRUE(Contains(rejected, "moving 40")) << rejected;
  EXPECT_TRUE(Contains(rejected, "blurred 3")) << rejected;
  EXPECT_TRUE(Contains(rejected, "duplicate 7")) << rejected;
  EXPECT_TRUE(Contains(rejected, "900 frames seen")) << rejected;
  const std::string optimizer = LineOf(text, "optimizer");
  EXPECT_TRUE(
      Contains(optimizer, "hybrid, model auto, phase qpso " + ProgressBar(0.2) + " 120/600"))
      << optimizer;
  EXPECT_TRUE(Contains(optimizer, "best fitness 12.5 (running)")) << optimizer;
  const std::string result = LineOf(text, "result");
  EXPECT_TRUE(Contains(result, "RMS 0.0120 px, model rational, 15 views, verdict pass, converged"))
      << result;
  const std::string active = LineOf(text, "active");
  EXPECT_TRUE(Contains(active, "20261213T181500.123Z")) << active;
  EXPECT_TRUE(Contains(active, "RMS 0.0101 px")) << active;
  EXPECT_EQ(LineOf(text, "history"),
            "history    3 calibrations activated (the active one included)");
  EXPECT_EQ(LineOf(text, "error"), "");
  EXPECT_EQ(LineOf(text, "  latency"),
            "  latency  p50 0.3 ms, p99 10.5 ms, max 14.3 ms over the latest 300 frames");
  EXPECT_EQ(LineOf(text, "totals"),
            "totals     since start 14 views kept, 3 calibrations (fail 1, pass 2), 1 "
            "activations, 3 verifications (ok 3)");
}

TEST(CalibctlFormatTest, FailedStatusShowsTheError) {
  json status = CannedStatus();
  status["state"] = "failed";
  // The daemon names the failure under "failure" ("error" is reserved in a reply).
  status["failure"] = {{"message", "no board in any view"}};
  const std::string text = FormatStatus(status);
  EXPECT_EQ(LineOf(text, "error"), "error      no board in any view");
  // Damaged: a failure that is not an object, or whose message is not text, prints a dash.
  status["failure"] = "no board";
  EXPECT_EQ(LineOf(FormatStatus(status), "error"), "error      -");
  status["failure"] = {{"message", 5}};
  EXPECT_EQ(LineOf(FormatStatus(status), "error"), "error      5");
}

TEST(CalibctlFormatTest, StatusShowsTheMqttConnectionWhenThereIsOne) {
  json status = CannedStatus();
  EXPECT_EQ(LineOf(FormatStatus(status), "mqtt"), "");
  status["mqtt"] = {{"broker", "broker.plant:1883"},
                    {"topic_prefix", "plant/cam0"},
                    {"connected", true},
                    {"connects", 1},
                    {"published", 120},
                    {"status_dropped", 0},
                    {"events_dropped", 0},
                    {"queued", 0},
                    {"commands", 0}};
  EXPECT_EQ(LineOf(FormatStatus(status), "mqtt"),
            "mqtt       broker.plant:1883, connected, topics plant/cam0/...; 120 published");
  status["mqtt"]["connected"] = false;
  status["mqtt"]["status_dropped"] = 4;
  status["mqtt"]["queued"] = 3;
  status["mqtt"]["last_error"] = "cannot connect: Connection refused";
  const std::string text = FormatStatus(status);
  EXPECT_EQ(LineOf(text, "mqtt"),
            "mqtt       broker.plant:1883, NOT CONNECTED, topics plant/cam0/...; 120 published, 4 "
            "statuses dropped, 3 waiting");
  EXPECT_EQ(LineOf(text, "  problem"), "  problem  cannot connect: Connection refused");
}

// The target is not a limit: more views than wanted read as such, never as "11/10".
TEST(CalibctlFormatTest, StatusSaysHowManyViewsAreKeptAndWanted) {
  json status = CannedStatus();
  status["capture"]["kept"] = 11;
  status["capture"]["target"] = 10;
  EXPECT_TRUE(Contains(LineOf(FormatStatus(status), "capture"), "11 views kept, 10 wanted"));
  status["capture"]["kept"] = 1;
  EXPECT_TRUE(Contains(LineOf(FormatStatus(status), "capture"), "1 view kept, 10 wanted"));
}

// What keeps frames from the capture is shown: unreadable and invalid frames (with the last
// reason), a size mismatch, a session that could not be saved. Nothing when all is well.
TEST(CalibctlFormatTest, StatusShowsFramesThatNeverBecameViewsAndAnUnsavedSession) {
  EXPECT_FALSE(Contains(FormatStatus(CannedStatus()), "unreadable"));
  EXPECT_FALSE(Contains(FormatStatus(CannedStatus()), "problem"));
  json status = CannedStatus();
  status["camera"]["unreadable"] = 4;
  status["camera"]["last_unreadable"] = "frame1.png: not a regular file (a FIFO)";
  status["camera"]["invalid"] = 0;
  status["capture"]["error"] = "frames are 64x48 but the session was captured at 320x240";
  status["capture"]["session_save_error"] = "cannot rename: Is a directory";
  const std::string text = FormatStatus(status);
  EXPECT_TRUE(Contains(LineOf(text, "camera"), "3 skipped, 4 unreadable, 29.97 fps"))
      << LineOf(text, "camera");
  EXPECT_FALSE(Contains(text, "invalid")) << text;
  EXPECT_TRUE(Contains(text, "\n  last     unreadable frame1.png: not a regular file (a FIFO)\n"))
      << text;
  EXPECT_TRUE(Contains(text, "\n  problem  frames are 64x48 but the session was captured at "))
      << text;
  EXPECT_TRUE(Contains(text, "\n  problem  session not saved: cannot rename: Is a directory\n"))
      << text;
}

TEST(CalibctlFormatTest, StatusWithNullSectionsShowsDashesAndNone) {
  const json status = {{"state", "idle"},      {"camera", nullptr}, {"capture", nullptr},
                       {"optimizer", nullptr}, {"result", nullptr}, {"active", nullptr}};
  const std::string text = FormatStatus(status);
  EXPECT_EQ(LineOf(text, "camera"), "camera     -");
  EXPECT_EQ(LineOf(text, "capture"), "capture    -");
  EXPECT_EQ(LineOf(text, "optimizer"), "optimizer  -");
  EXPECT_EQ(LineOf(text, "result"), "result     none yet");
  EXPECT_EQ(LineOf(text, "active"), "active     none");
}

TEST(CalibctlFormatTest, PartialStatusShowsDashesForWhatIsMissing) {
  const json status = {{"capture", {{"kept", 3}}}, {"camera", {{"connected", false}}}};
  const std::string text = FormatStatus(status);
  EXPECT_EQ(LineOf(text, "state"), "state      -");
  EXPECT_TRUE(Contains(LineOf(text, "camera"), "NOT CONNECTED")) << text;
  EXPECT_TRUE(Contains(LineOf(text, "capture"), "3 views kept, - wanted")) << text;
  EXPECT_TRUE(Contains(LineOf(text, "capture"), "]   -")) << text;
  EXPECT_TRUE(Contains(LineOf(text, "capture"), "ready: -")) << text;
}

TEST(CalibctlFormatTest, DamagedStatusNeverThrows) {
  int cases = 0;
  ForEachDamaged(CannedStatus(), [&](const json& status) {
    ++cases;
    std::string text;
    EXPECT_NO_THROW(text = FormatStatus(status)) << status.dump();
    EXPECT_TRUE(Contains(text, "state")) << status.dump();
  });
  EXPECT_GT(cases, 500);
  for (const auto& odd : OddValues()) EXPECT_NO_THROW(FormatStatus(odd)) << odd.dump();
}

TEST(CalibctlFormatTest, StatusOfFindsTheStatusInAReply) {
  const json flat = OkReply(1, CannedStatus());
  EXPECT_EQ(StatusOf(flat)["state"], "capturing");
  const json nested = OkReply(1, {{"status", CannedStatus()}});
  EXPECT_EQ(StatusOf(nested)["state"], "capturing");
  EXPECT_NO_THROW(StatusOf(json("x")));
}

// ---- result ----

TEST(CalibctlFormatTest, ResultShowsParametersWithTheirStd) {
  const std::string text = FormatResult(CannedResult());
  EXPECT_EQ(LineOf(text, "method"), "method     hybrid");
  EXPECT_EQ(LineOf(text, "model"), "model      opencv5");  // a document without "model"
  EXPECT_EQ(LineOf(text, "  chosen"), "");
  EXPECT_EQ(LineOf(text, "RMS"), "RMS        0.0101 px over 1200 corners, 2/3 views used");
  EXPECT_EQ(LineOf(text, "held-out"), "held-out   0.0101 px (leave one view out)");
  EXPECT_EQ(LineOf(text, "verdict"), "verdict    pass");
  EXPECT_EQ(LineOf(text, "  fx"), "  fx           1891.587 +- 0.054 px");
  EXPECT_EQ(LineOf(text, "  cy"), "  cy            638.509 +- 0.058 px");
  EXPECT_EQ(LineOf(text, "  k1"), "  k1          -0.112233 +- 0.000123");
  EXPECT_EQ(LineOf(text, "end"), "end        converged");
  EXPECT_EQ(LineOf(text, "  k3"), "  k3           0.000000 (fixed)");
  for (const char* name : {"fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3"}) {
    EXPECT_NE(LineOf(text, std::string("  ") + name + " "), "") << name << "\n" << text;
  }
}

TEST(CalibctlFormatTest, ResultShowsTheModelAndWhyItWasChosen) {
  json result = CannedResult();
  result["model"] = "rational";
  result["model_selection"] = {{"chosen", "rational"},
                               {"reason", "rational: the simplest adequate model"}};
  const std::string text = FormatResult(result);
  EXPECT_EQ(LineOf(text, "model"), "model      rational");
  EXPECT_EQ(LineOf(text, "  chosen"), "  chosen   rational: the simplest adequate model");
}

// The parameter rows are the model's: a rational result's k4 k5 k6 (from "intrinsics", or from
// the distortion array in OpenCV's order), a fisheye's k1..k4 without p1 p2.
TEST(CalibctlFormatTest, ResultRowsAreTheModelsParameters) {
  json result = CannedResult();
  result["model"] = "rational";
  result["intrinsics"]["k4"] = 0.0512;
  result["intrinsics"]["k5"] = -0.001;
  result["intrinsics"]["k6"] = 0.0002;
  std::string text = FormatResult(result);
  EXPECT_EQ(LineOf(text, "  k4"), "  k4           0.051200 (fixed)") << text;
  EXPECT_NE(LineOf(text, "  k6 "), "") << text;
  EXPECT_EQ(LineOf(text, "  s1"), "") << text;
  result.erase("intrinsics");
  result.erase("uncertainty");
  result["distortion"] = {-0.1, 0.05, 0.001, -0.002, 0.0, 0.0512, -0.001, 0.0002};
  text = FormatResult(result);
  EXPECT_EQ(LineOf(text, "  k4"), "  k4           0.051200") << text;
  EXPECT_EQ(LineOf(text, "  p2"), "  p2          -0.002000") << text;
  result["model"] = "fisheye";
  result["distortion"] = {0.04, -0.008, 0.002, -0.0005};
  text = FormatResult(result);
  EXPECT_EQ(LineOf(text, "  k3"), "  k3           0.002000") << text;
  EXPECT_EQ(LineOf(text, "  k4"), "  k4          -0.000500") << text;
  EXPECT_EQ(LineOf(text, "  p1"), "") << text;
}

TEST(CalibctlFormatTest, ResultWithoutIntrinsicsUsesTheCameraMatrix) {
  json result = CannedResult();
  result.erase("intrinsics");
  result.erase("uncertainty");
  result["verdict"] = "fail";
  result["usable"] = false;
  result["termination"] = "diverged";
  // Reasons as text, or as the quality gate's checks (core/quality_gate.h GateCheck).
  result["verdict_reasons"] = {"RMS 0.9 px > 0.5 px",
                               {{"figure", "num_views"},
                                {"value", 3},
                                {"limit", 10},
                                {"rule", ">="},
                                {"passed", false},
                                {"message", "too few views"}}};
  const std::string text = FormatResult(result);
  EXPECT_EQ(LineOf(text, "  fx"), "  fx           1891.587 px");
  EXPECT_EQ(LineOf(text, "  k2"), "  k2           0.054321");
  EXPECT_EQ(LineOf(text, "verdict"), "verdict    fail: RMS 0.9 px > 0.5 px; too few views");
  EXPECT_EQ(LineOf(text, "end"), "end        diverged, NOT usable");
}

TEST(CalibctlFormatTest, NoResultAndDamagedResultsNeverThrow) {
  EXPECT_EQ(FormatResult(nullptr), "no calibration result yet\n");
  EXPECT_EQ(FormatResult(ResultOf(OkReply(1, {{"result", nullptr}}))),
            "no calibration result yet\n");
  EXPECT_EQ(ResultOf(OkReply(1, {{"result", CannedResult()}}))["method"], "hybrid");
  EXPECT_EQ(ResultOf(OkReply(1, CannedResult()))["method"], "hybrid");
  EXPECT_FALSE(ResultOf(OkReply(1, CannedResult())).contains("ok"));
  const std::string text = FormatResult(json::object());
  EXPECT_EQ(LineOf(text, "  fx"), "  fx                  -");
  int cases = 0;
  ForEachDamaged(CannedResult(), [&](const json& result) {
    ++cases;
    EXPECT_NO_THROW(FormatResult(result)) << result.dump();
  });
  EXPECT_GT(cases, 400);
}

TEST(CalibctlFormatTest, ErrorAndOkReplies) {
  const json error = ErrorReply(4, {ControlErrorCode::kInvalidState, "not while idle"});
  EXPECT_EQ(FormatErrorReply(error), "calibctl: invalid_state: not while idle");
  EXPECT_EQ(FormatErrorReply(json({{"ok", false}, {"error", {{"message", "m"}}}})),
            "calibctl: -: m");
  EXPECT_TRUE(Contains(FormatErrorReply(json({{"ok", false}})), "without a code"));
  EXPECT_EQ(FormatOkReply("start", OkReply(1, {{"state", "capturing"}})),
            "capture started (state: capturing)");
  EXPECT_EQ(FormatOkReply("save", OkReply(1, {{"active", {{"id", "2026X"}}}})),
            "saved: active calibration 2026X");
  EXPECT_NO_THROW(FormatOkReply("save", json("x")));
}

// ---- watch ----

TEST(CalibctlWatchTest, LinesWhenNotATerminal) {
  WatchRenderer watch(/*tty=*/false);
  const std::string begin = watch.Begin(CannedStatus());
  EXPECT_EQ(begin, "state capturing since 2026-12-13T18:15:00Z\n" + watch.BarLine() + "\n");
  EXPECT_TRUE(Contains(watch.BarLine(), "capture " + ProgressBar(0.63, 12) + " 12/20 views"))
      << watch.BarLine();
  EXPECT_TRUE(Contains(watch.BarLine(), "optimizer qpso " + ProgressBar(0.2, 12) + " 120/600"))
      << watch.BarLine();

  const std::string kept = watch.OnEvent(
      {{"event", "view"}, {"frame", 123}, {"kept", true}, {"kept_count", 13}, {"coverage", 0.7}});
  EXPECT_EQ(kept, "view frame 123 kept (13 kept, coverage 70%)\n" + watch.BarLine() + "\n");
  EXPECT_TRUE(Contains(watch.BarLine(), "13/20 views"));

  EXPECT_EQ(
      watch.OnEvent({{"event", "view"}, {"frame", 124}, {"kept", false}, {"reason", "moving"}}),
      "view frame 124 rejected: moving\n");  // the bar did not change

  const json progress = {{"event", "progress"},
                         {"phase", "lm"},
                         {"iteration", 300},
                         {"iterations", 600},
                         {"best_fitness", 1.25}};
  const std::string drawn = watch.OnEvent(progress);
  EXPECT_EQ(drawn, watch.BarLine() + "\n");
  EXPECT_TRUE(Contains(watch.BarLine(), "optimizer lm " + ProgressBar(0.5, 12) + " 300/600"));
  EXPECT_TRUE(Contains(watch.BarLine(), "best 1.25"));
  EXPECT_EQ(watch.OnEvent(progress), "");  // nothing new

  json status = CannedStatus();
  status["state"] = "done";
  EXPECT_TRUE(Contains(
      watch.OnEvent(
          {{"event", "state"}, {"state", "done"}, {"previous", "calibrating"}, {"status", status}}),
      "state calibrating -> done\n"));
  EXPECT_EQ(watch.state(), "done");
  EXPECT_EQ(watch.Finish(), "");
}

TEST(CalibctlWatchTest, RedrawsInPlaceOnATerminal) {
  WatchRenderer watch(/*tty=*/true);
  const std::string begin = watch.Begin(CannedStatus());
  EXPECT_EQ(begin, "state capturing since 2026-12-13T18:15:00Z\n\r\033[K" + watch.BarLine());
  const std::string progress =
      watch.OnEvent({{"event", "progress"}, {"iteration", 130}, {"iterations", 600}});
  EXPECT_EQ(progress, "\r\033[K" + watch.BarLine());
  EXPECT_EQ(progress.find('\n'), std::string::npos);
  // A message wipes the bar, prints its line, and draws the bar again below it.
  const std::string failed = watch.OnEvent(
      {{"event", "state"},
       {"state", "failed"},
       {"status", {{"state", "failed"}, {"failure", {{"message", "optimizer diverged"}}}}}});
  EXPECT_EQ(failed,
            "\r\033[Kstate capturing -> failed: optimizer diverged\n\r\033[K" + watch.BarLine());
  EXPECT_EQ(watch.error(), "optimizer diverged");
  EXPECT_EQ(watch.Finish(), "\n");
}

TEST(CalibctlWatchTest, OtherEventsAndDamagedEventsNeverThrow) {
  WatchRenderer watch(false);
  watch.Begin(nullptr);
  EXPECT_EQ(watch.state(), "-");
  EXPECT_TRUE(
      Contains(watch.OnEvent({{"event", "drift"}, {"rms_px", 0.4}}), "drift {\"rms_px\":0.4}"));
  EXPECT_TRUE(Contains(
      watch.OnEvent({{"event", "result"}, {"result", {{"rms_px", 0.0101}, {"verdict", "pass"}}}}),
      "result RMS 0.0101 px, verdict pass"));
  const std::vector<json> events = {
      {{"event", "state"},
       {"state", "calibrating"},
       {"previous", "capturing"},
       {"status", CannedStatus()}},
      {{"event", "view"},
       {"frame", 1},
       {"kept", true},
       {"reason", "moving"},
       {"kept_count", 5},
       {"coverage", 0.4}},
      {{"event", "progress"},
       {"phase", "qpso"},
       {"iteration", 100},
       {"iterations", 600},
       {"best_fitness", 1.2},
       {"parameters", {{"fx", 1}}}},
      {{"event", "result"}, {"result", CannedResult()}},
  };
  int cases = 0;
  for (const auto& event : events) {
    ForEachDamaged(event, [&](const json& damaged) {
      ++cases;
      EXPECT_NO_THROW(watch.OnEvent(damaged)) << damaged.dump();
    });
  }
  EXPECT_GT(cases, 500);
  for (const auto& odd : OddValues()) {
    EXPECT_NO_THROW(watch.OnEvent(odd)) << odd.dump();
    EXPECT_NO_THROW(watch.Begin(odd)) << odd.dump();
  }
}

// ---- Command line ----

CtlOptions Parse(const std::vector<std::string>& args, const char* env = nullptr) {
  CtlOptions options;
  std::string error;
  EXPECT_EQ(ParseArgs(args, env, &options, &error), ParseOutcome::kRun) << error;
  return options;
}

std::string UsageError(const std::vector<std::string>& args) {
  CtlOptions options;
  std::string error;
  EXPECT_EQ(ParseArgs(args, nullptr, &options, &error), ParseOutcome::kUsageError);
  EXPECT_FALSE(error.empty());
  return error;
}

TEST(CalibctlArgsTest, EveryCommandSendsItsRequest) {
  const std::vector<std::pair<std::vector<std::string>, json>> cases = {
      {{"status"}, {{"cmd", "status"}}},
      {{"start"}, {{"cmd", "start_capture"}}},
      {{"stop"}, {{"cmd", "stop_capture"}}},
      {{"calibrate"}, {{"cmd", "calibrate"}}},
      {{"cancel"}, {{"cmd", "cancel"}}},
      {{"result"}, {{"cmd", "get_result"}}},
      {{"save"}, {{"cmd", "save"}}},
      {{"save", "--force"}, {{"cmd", "save"}, {"force", true}}},
      {{"--force", "save"}, {{"cmd", "save"}, {"force", true}}},
      {{"reset"}, {{"cmd", "reset"}}},
      {{"watch"}, {{"cmd", "subscribe"}}},
  };
  for (const auto& [args, request] : cases) {
    const CtlOptions options = Parse(args);
    EXPECT_EQ(options.request, request) << args[0];
    // Every request is one the daemon's parser accepts.
    EXPECT_TRUE(ParseControlRequest(options.request.dump()).ok) << options.request.dump();
  }
  EXPECT_TRUE(Parse({"watch", "--until-done"}).until_done);
  EXPECT_FALSE(Parse({"watch"}).until_done);
}

TEST(CalibctlArgsTest, SocketComesFromFlagCameraEnvironmentOrDefault) {
  EXPECT_EQ(Parse({"status"}).socket_path, "/run/calibd/cam0.sock");
  EXPECT_EQ(Parse({"status"}, "").socket_path, "/run/calibd/cam0.sock");
  EXPECT_EQ(Parse({"status"}, "/tmp/env.sock").socket_path, "/tmp/env.sock");
  EXPECT_EQ(Parse({"--camera", "line3", "status"}, "/tmp/env.sock").socket_path,
            "/run/calibd/line3.sock");
  EXPECT_EQ(Parse({"--socket", "/tmp/a.sock", "status"}, "/tmp/env.sock").socket_path,
            "/tmp/a.sock");
  EXPECT_EQ(Parse({"status", "--socket=/tmp/b.sock"}).socket_path, "/tmp/b.sock");
  EXPECT_EQ(Parse({"--camera=cam1", "status"}).socket_path, "/run/calibd/cam1.sock");
}

TEST(CalibctlArgsTest, JsonAndTimeout) {
  const CtlOptions defaults = Parse({"status"});
  EXPECT_FALSE(defaults.json);
  EXPECT_EQ(defaults.timeout_s, kDefaultTimeoutS);
  const CtlOptions options = Parse({"--json", "--timeout", "2.5", "result"});
  EXPECT_TRUE(options.json);
  EXPECT_EQ(options.timeout_s, 2.5);
  EXPECT_EQ(options.command, "result");
  EXPECT_EQ(Parse({"status", "--timeout=0.1"}).timeout_s, 0.1);
}

TEST(CalibctlArgsTest, HelpAnywhere) {
  CtlOptions options;
  std::string error;
  EXPECT_EQ(ParseArgs({"--help"}, nullptr, &options, &error), ParseOutcome::kHelp);
  EXPECT_EQ(ParseArgs({"status", "-h"}, nullptr, &options, &error), ParseOutcome::kHelp);
  const std::string usage = UsageText();
  for (const char* word :
       {"status", "start", "stop", "calibrate", "cancel", "result", "save", "reset", "watch",
        "--socket", "--camera", "--json", "--timeout", "--until-done", "--force"}) {
    EXPECT_TRUE(Contains(usage, word)) << word;
  }
}

TEST(CalibctlArgsTest, UsageErrorsNameTheProblem) {
  EXPECT_EQ(UsageError({}), "no command given");
  EXPECT_TRUE(Contains(UsageError({"frobnicate"}), "unknown command \"frobnicate\""));
  EXPECT_TRUE(Contains(UsageError({"frobnicate"}), "status, start, stop"));
  EXPECT_TRUE(Contains(UsageError({"status", "start"}), "\"status\" and then \"start\""));
  EXPECT_EQ(UsageError({"--bogus", "status"}), "unknown option --bogus");
  EXPECT_EQ(UsageError({"status", "--force"}), "--force only applies to save, not to status");
  EXPECT_EQ(UsageError({"save", "--until-done"}),
            "--until-done only applies to watch, not to save");
  EXPECT_EQ(UsageError({"status", "--socket"}), "--socket needs a value");
  EXPECT_EQ(UsageError({"--socket=", "status"}), "--socket: empty path");
  EXPECT_TRUE(Contains(UsageError({"--camera", "a/b", "status"}), "--camera \"a/b\""));
  EXPECT_TRUE(Contains(UsageError({"--socket", "/x", "--camera", "c", "status"}), "give one"));
  for (const char* bad : {"0", "-1", "abc", "1s", "", "nan", "inf", "1e9"}) {
    EXPECT_TRUE(Contains(UsageError({"--timeout", bad, "status"}),
                         std::string("--timeout ") + bad + ": must be"))
        << bad;
  }
  EXPECT_EQ(UsageError({"--json=yes", "status"}), "--json takes no value (got \"yes\")");
}

// ---- The binary against a fake server ----

// A fresh directory, removed with its contents.
class TempDir {
 public:
  TempDir() {
    char pattern[] = "/tmp/calibctl_test_XXXXXX";
    path_ = ::mkdtemp(pattern);
  }
  ~TempDir() { std::filesystem::remove_all(path_); }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

// A calibd stand-in on `dir`/ctl.sock: greets every connection, and answers each request
// line with the lines `handler` returns (an empty vector with `close` set drops the client).
class FakeServer {
 public:
  struct Answer {
    std::vector<json> lines;
    bool close = false;
  };
  using Handler = std::function<Answer(const json& request)>;

  FakeServer(const std::string& dir, Handler handler)
      : path_(dir + "/ctl.sock"), handler_(std::move(handler)) {
    listen_fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    std::strncpy(address.sun_path, path_.c_str(), sizeof(address.sun_path) - 1);
    if (::bind(listen_fd_, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0 ||
        ::listen(listen_fd_, 8) != 0) {
      ADD_FAILURE() << "cannot listen on " << path_ << ": " << std::strerror(errno);
    }
    thread_ = std::thread([this] { Serve(); });
  }
  ~FakeServer() {
    stop_ = true;
    thread_.join();
    ::close(listen_fd_);
  }
  const std::string& path() const { return path_; }
  std::vector<json> requests() {
    std::lock_guard<std::mutex> lock(mutex_);
    return requests_;
  }

 private:
  static void Send(int fd, const std::string& bytes) {
    size_t done = 0;
    while (done < bytes.size()) {
      const ssize_t n = ::send(fd, bytes.data() + done, bytes.size() - done, MSG_NOSIGNAL);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) return;
      done += static_cast<size_t>(n);
    }
  }

  void Serve() {
    while (!stop_) {
      pollfd p{listen_fd_, POLLIN, 0};
      if (::poll(&p, 1, 20) <= 0) continue;
      const int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_CLOEXEC);
      if (fd < 0) continue;
      Send(fd, ToControlLine(GreetingMessage("fake")));
      LineReader reader;
      bool open = true;
      while (!stop_ && open) {
        pollfd c{fd, POLLIN, 0};
        if (::poll(&c, 1, 20) <= 0) continue;
        char buffer[4096];
        const ssize_t n = ::recv(fd, buffer, sizeof(buffer), 0);
        if (n <= 0) break;
        reader.Append(std::string_view(buffer, static_cast<size_t>(n)));
        LineReader::Item item;
        while (open && reader.Next(&item)) {
          const json request = json::parse(item.line, nullptr, false);
          {
            std::lock_guard<std::mutex> lock(mutex_);
            requests_.push_back(request);
          }
          const Answer answer = handler_(request);
          for (const auto& line : answer.lines) {
            json message = line;
            if (message.contains("ok")) message["id"] = request["id"];
            Send(fd, ToControlLine(message));
          }
          open = !answer.close;
        }
      }
      ::close(fd);
    }
  }

  std::string path_;
  Handler handler_;
  int listen_fd_ = -1;
  std::atomic<bool> stop_{false};
  std::thread thread_;
  std::mutex mutex_;
  std::vector<json> requests_;
};

struct CtlRun {
  int status = -1;
  std::string out;
  std::string err;
};

std::string CalibctlPath() { return std::string(CALIBD_BINARY_DIR) + "/bin/calibctl"; }

// Runs `calibctl <args>` through the shell (`prefix` goes before it, e.g. an environment
// assignment), stdout and stderr captured apart.
CtlRun RunCalibctl(const std::string& args, const std::string& prefix = "") {
  TempDir dir;
  const std::string err_path = dir.path() + "/stderr";
  const std::string cmd = prefix + " " + CalibctlPath() + " " + args + " 2>" + err_path;
  CtlRun r;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (p == nullptr) return r;
  std::array<char, 4096> buffer;
  size_t n;
  while ((n = std::fread(buffer.data(), 1, buffer.size(), p)) > 0) r.out.append(buffer.data(), n);
  const int status = ::pclose(p);
  r.status = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  std::ifstream err(err_path);
  r.err.assign(std::istreambuf_iterator<char>(err), std::istreambuf_iterator<char>());
  return r;
}

class CalibctlBinaryTest : public ::testing::Test {
 protected:
  void SetUp() override {
    if (::access(CalibctlPath().c_str(), X_OK) != 0) {
      GTEST_SKIP() << CalibctlPath() << " is not built (cmake --build ... --target calibctl)";
    }
  }
};

// The canned daemon: status answers CannedStatus(), get_result CannedResult(), calibrate an
// invalid_state error, subscribe is followed by the events of a calibration that ends in
// `final_state`, "reset" drops the connection.
FakeServer::Handler CannedDaemon(const std::string& final_state = "done") {
  return [final_state](const json& request) -> FakeServer::Answer {
    const std::string cmd = request.value("cmd", "");
    if (cmd == "status") return {{OkReply(0, CannedStatus())}};
    if (cmd == "get_result") return {{OkReply(0, {{"result", CannedResult()}})}};
    if (cmd == "calibrate") {
      return {{ErrorReply(0, {ControlErrorCode::kInvalidState,
                              "cannot calibrate while idle: start capturing first"})}};
    }
    if (cmd == "reset") return {{}, /*close=*/true};
    if (cmd == "subscribe") return {{OkReply(0)}};
    return {{OkReply(0, {{"state", "capturing"}})}};
  };
}

TEST_F(CalibctlBinaryTest, StatusPrintsTheHumanTextAndExitsZero) {
  TempDir dir;
  FakeServer server(dir.path(), CannedDaemon());
  const CtlRun r = RunCalibctl("--socket " + server.path() + " status");
  EXPECT_EQ(r.status, 0) << r.err;
  EXPECT_EQ(r.out, FormatStatus(CannedStatus()));
  EXPECT_EQ(r.err, "");
  ASSERT_EQ(server.requests().size(), 1u);
  EXPECT_EQ(server.requests()[0]["cmd"], "status");
}

TEST_F(CalibctlBinaryTest, JsonPrintsTheRawReplyOnOneLine) {
  TempDir dir;
  FakeServer server(dir.path(), CannedDaemon());
  const CtlRun r = RunCalibctl("status --json", "CALIBD_SOCKET=" + server.path());
  EXPECT_EQ(r.status, 0) << r.err;
  ASSERT_FALSE(r.out.empty());
  EXPECT_EQ(r.out.back(), '\n');
  EXPECT_EQ(r.out.find('\n'), r.out.size() - 1);
  const json reply = json::parse(r.out);
  EXPECT_EQ(reply["ok"], true);
  EXPECT_EQ(reply["capture"], CannedStatus()["capture"]);

  const CtlRun result = RunCalibctl("--json --socket " + server.path() + " result");
  EXPECT_EQ(result.status, 0) << result.err;
  EXPECT_EQ(json::parse(result.out)["result"]["method"], "hybrid");
}

TEST_F(CalibctlBinaryTest, ResultAndOtherCommands) {
  TempDir dir;
  FakeServer server(dir.path(), CannedDaemon());
  const CtlRun result = RunCalibctl("--socket " + server.path() + " result");
  EXPECT_EQ(result.status, 0) << result.err;
  EXPECT_EQ(result.out, FormatResult(CannedResult()));
  const CtlRun start = RunCalibctl("--socket " + server.path() + " start");
  EXPECT_EQ(start.status, 0) << start.err;
  EXPECT_EQ(start.out, "capture started (state: capturing)\n");
  const CtlRun save = RunCalibctl("--socket " + server.path() + " save --force");
  EXPECT_EQ(save.status, 0) << save.err;
  const auto requests = server.requests();
  ASSERT_EQ(requests.size(), 3u);
  EXPECT_EQ(requests[1]["cmd"], "start_capture");
  EXPECT_EQ(requests[2]["cmd"], "save");
  EXPECT_EQ(requests[2]["force"], true);
}

TEST_F(CalibctlBinaryTest, DaemonErrorExitsOneWithCodeAndMessage) {
  TempDir dir;
  FakeServer server(dir.path(), CannedDaemon());
  const CtlRun r = RunCalibctl("--socket " + server.path() + " calibrate");
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(r.err, "calibctl: invalid_state: cannot calibrate while idle: start capturing first\n");
  EXPECT_EQ(r.out, "");
  const CtlRun j = RunCalibctl("--json --socket " + server.path() + " calibrate");
  EXPECT_EQ(j.status, 1);
  EXPECT_EQ(json::parse(j.out)["error"]["code"], "invalid_state");
}

TEST_F(CalibctlBinaryTest, NoSocketExitsThreeNamingThePath) {
  TempDir dir;
  const std::string path = dir.path() + "/absent.sock";
  const CtlRun r = RunCalibctl("--socket " + path + " status");
  EXPECT_EQ(r.status, 3);
  EXPECT_EQ(r.err, "calibctl: no daemon socket at " + path + " (is calibd running?)\n");
  EXPECT_EQ(r.out, "");
}

TEST_F(CalibctlBinaryTest, ConnectionLostExitsThree) {
  TempDir dir;
  FakeServer server(dir.path(), CannedDaemon());
  const CtlRun r = RunCalibctl("--socket " + server.path() + " reset");
  EXPECT_EQ(r.status, 3);
  EXPECT_TRUE(Contains(r.err, "closed the connection (" + server.path() + ")")) << r.err;
}

TEST_F(CalibctlBinaryTest, NoReplyExitsThreeAfterTheTimeout) {
  TempDir dir;
  FakeServer server(dir.path(), [](const json&) { return FakeServer::Answer{}; });
  const CtlRun r = RunCalibctl("--timeout 0.2 --socket " + server.path() + " status");
  EXPECT_EQ(r.status, 3);
  EXPECT_TRUE(Contains(r.err, "no reply from " + server.path() + " within 200 ms")) << r.err;
}

TEST_F(CalibctlBinaryTest, UsageErrorExitsTwo) {
  const CtlRun r = RunCalibctl("frobnicate");
  EXPECT_EQ(r.status, 2);
  EXPECT_TRUE(Contains(r.err, "unknown command \"frobnicate\"")) << r.err;
  EXPECT_TRUE(Contains(r.err, "calibctl --help")) << r.err;
  const CtlRun help = RunCalibctl("--help");
  EXPECT_EQ(help.status, 0);
  EXPECT_EQ(help.out, UsageText());
}

// The events of a calibration after a subscribe: progress, then the final state.
FakeServer::Handler Calibration(const std::string& final_state) {
  return [final_state](const json& request) -> FakeServer::Answer {
    const std::string cmd = request.value("cmd", "");
    json status = CannedStatus();
    if (cmd == "subscribe") return {{OkReply(0)}};
    if (cmd != "status") return {{ErrorReply(0, {ControlErrorCode::kUnknownCmd, "?"})}};
    status["state"] = "calibrating";
    json final_status = status;
    final_status["state"] = final_state;
    if (final_state == "failed") final_status["failure"] = {{"message", "no convergence"}};
    return {
        {OkReply(0, status),
         EventMessage(
             "progress",
             {{"phase", "qpso"}, {"iteration", 300}, {"iterations", 600}, {"best_fitness", 1.5}}),
         EventMessage("result", {{"result", {{"rms_px", 0.0101}, {"verdict", "pass"}}}}),
         EventMessage(
             "state",
             {{"state", final_state}, {"previous", "calibrating"}, {"status", final_status}})}};
  };
}

TEST_F(CalibctlBinaryTest, WatchUntilDoneExitsZeroOnDone) {
  TempDir dir;
  FakeServer server(dir.path(), Calibration("done"));
  const CtlRun r = RunCalibctl("--socket " + server.path() + " watch --until-done");
  EXPECT_EQ(r.status, 0) << r.err;
  EXPECT_TRUE(Contains(r.out, "state calibrating since")) << r.out;
  EXPECT_TRUE(Contains(r.out, "optimizer qpso " + ProgressBar(0.5, 12) + " 300/600")) << r.out;
  EXPECT_TRUE(Contains(r.out, "result RMS 0.0101 px")) << r.out;
  EXPECT_TRUE(Contains(r.out, "state calibrating -> done\n")) << r.out;
  EXPECT_EQ(r.out.find('\r'), std::string::npos);  // not a terminal: lines only
  const auto requests = server.requests();
  ASSERT_EQ(requests.size(), 2u);
  EXPECT_EQ(requests[0]["cmd"], "subscribe");
  EXPECT_EQ(requests[1]["cmd"], "status");
}

TEST_F(CalibctlBinaryTest, WatchUntilDoneExitsOneOnFailed) {
  TempDir dir;
  FakeServer server(dir.path(), Calibration("failed"));
  const CtlRun r = RunCalibctl("--socket " + server.path() + " watch --until-done");
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(r.err, "calibctl: calibration failed: no convergence\n");
}

TEST_F(CalibctlBinaryTest, WatchJsonPrintsOneEventPerLine) {
  TempDir dir;
  FakeServer server(dir.path(), Calibration("done"));
  const CtlRun r = RunCalibctl("--json --socket " + server.path() + " watch --until-done");
  EXPECT_EQ(r.status, 0) << r.err;
  std::istringstream in(r.out);
  std::vector<std::string> kinds;
  for (std::string line; std::getline(in, line);) {
    const json event = json::parse(line, nullptr, false);
    ASSERT_TRUE(event.is_object()) << line;
    kinds.push_back(event.value("event", "?"));
  }
  EXPECT_EQ(kinds, (std::vector<std::string>{"progress", "result", "state"}));
}

TEST_F(CalibctlBinaryTest, WatchExitsThreeWhenTheDaemonGoesAway) {
  TempDir dir;
  FakeServer server(dir.path(), [](const json& request) -> FakeServer::Answer {
    if (request.value("cmd", "") == "subscribe") return {{OkReply(0)}};
    return {{OkReply(0, CannedStatus())}, /*close=*/true};
  });
  const CtlRun r = RunCalibctl("--socket " + server.path() + " watch");
  EXPECT_EQ(r.status, 3);
  EXPECT_TRUE(Contains(r.err, "closed the connection")) << r.err;
}

TEST(CalibctlUiTest, PageUrlCarriesTheTokenOrSaysWhyNot) {
  protocol::Status status;
  std::string error;
  EXPECT_EQ(PageUrl(status, "", &error), "");
  EXPECT_EQ(error, "the daemon serves no page: set http.listen in its configuration");
  status.http = protocol::HttpStatus{"http://127.0.0.1:8090/", "/var/lib/calibd/cam0/http_token"};
  EXPECT_EQ(PageUrl(status, "00ff\n", &error), "http://127.0.0.1:8090/?token=00ff");
  EXPECT_EQ(PageUrl(status, "", &error), "");
  EXPECT_EQ(error,
            "the token file '/var/lib/calibd/cam0/http_token' does not hold a token (hex digits)");
  EXPECT_EQ(PageUrl(status, "00ff&x=<script>", &error), "");
}

}  // namespace
}  // namespace calibd::ctl
