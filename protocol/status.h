// The daemon's status and the payloads of its events, as typed structs with one JSON codec:
// what `status` answers, what every event carries, and what calibctl reads. The daemon fills
// these structs and sends to_json of them; calibctl reads them with from_json. Nothing else
// reads a field of the status by its key.
//
// How the structs map to the wire:
//   - Every member is a std::optional named as its key. Set: the key is written with the
//     member's value. Unset: the key is absent, except for the members marked "nullable",
//     which are always written, as null when unset.
//   - "always" below says the daemon sets the member in every status; "when ..." says when
//     it is set (otherwise the key is absent).
//   - Number types are the wire's: integers are written as JSON integers, doubles as JSON
//     floats (0.0, never 0), so to_json of what the daemon filled is the daemon's JSON, key for
//     key and type for type (tests/protocol/status_test.cpp checks it on statuses captured
//     from calibd run, in tests/protocol/data/). A non-finite double is written as null (JSON
//     has no NaN) and read back unset: the daemon never sends one.
//   - Units are in the names (_px, _s, _fraction) or given below.
//
// Reading (from_json) is lenient, because the peer may be a daemon of another version, or
// anything that can connect: a member that is missing, null, or of another type leaves the
// member unset, and nothing throws or aborts. The rules per type are in protocol/json_fields.h
// (in short: an integer member takes only a JSON integer in range, a double member any number,
// a list or map member drops the elements of another type). Unknown keys are ignored. The one
// exception is Failure (below), which keeps what a peer said went wrong in whatever form.
//
// Events are sent as {"event": "<kind>", ...payload} (protocol/control_protocol.h
// EventMessage); the structs here are the payloads, without the "event" key.
//
// Filling (the daemon): plain assignments, every "always" member and the others when their
// condition holds; the JSON is to_json's:
//   protocol::Status s;
//   s.state = ServiceStateName(state_);
//   s.capture.emplace();
//   s.capture->kept = guidance.num_kept;
//   if (guidance.next_pose.valid) s.capture->next_pose = guidance.next_pose.text;
//   ...
//   const nlohmann::json wire = s;
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace calibd::protocol {

// The parameters of the camera model by name (core's CameraIntrinsics::kParamNames), in pixels
// (fx, fy, skew, cx, cy) and dimensionless (the distortion). A result's are exactly its lens
// model's: opencv5 fx fy skew cx cy k1 k2 p1 p2 k3; rational also k4 k5 k6; thin_prism also
// s1 s2 s3 s4; fisheye fx fy skew cx cy k1 k2 k3 k4 (Kannala-Brandt, no p1 p2). A progress
// event carries the first ten (opencv5's) whatever the model.
struct Intrinsics {
  std::optional<double> fx, fy, skew, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4;
};
// Intrinsics' members by name, in core's packed order.
struct IntrinsicsField {
  const char* name;
  std::optional<double> Intrinsics::*member;
};
inline constexpr IntrinsicsField kIntrinsicsFields[] = {
    {"fx", &Intrinsics::fx}, {"fy", &Intrinsics::fy}, {"skew", &Intrinsics::skew},
    {"cx", &Intrinsics::cx}, {"cy", &Intrinsics::cy}, {"k1", &Intrinsics::k1},
    {"k2", &Intrinsics::k2}, {"p1", &Intrinsics::p1}, {"p2", &Intrinsics::p2},
    {"k3", &Intrinsics::k3}, {"k4", &Intrinsics::k4}, {"k5", &Intrinsics::k5},
    {"k6", &Intrinsics::k6}, {"s1", &Intrinsics::s1}, {"s2", &Intrinsics::s2},
    {"s3", &Intrinsics::s3}, {"s4", &Intrinsics::s4}};

// One reason of a verdict: a quality-gate check (core/quality_gate.h GateCheck: the object
// form), or, from documents of other versions, a plain string (`text`). to_json writes the
// string when `text` is set, else the object of the members set.
struct VerdictReason {
  std::optional<std::string> text;    // the reason was a string
  std::optional<std::string> figure;  // the figure checked: "rms_px", "num_views", ...
  std::optional<double> value;        // its value, in the figure's unit
  std::optional<double> limit;        // the limit it is checked against
  std::optional<std::string> rule;    // "<=", ">=", ...
  std::optional<bool> passed;
  std::optional<std::string> message;  // "coverage = 0.42: must be >= 0.6"
};

// status.camera.latency: how long the daemon takes over each frame, from the moment the
// acquisition thread hands it over (CapturePipeline::Process) to the end of its processing:
// the checks, the prefilter, detection, the capture scheduler or the verification, and for a
// kept view its PNG and the session's writes. Over the latest 300 frames processed, in every
// state (an idle daemon only checks its frames, in microseconds). Quantiles by nearest rank.
struct FrameLatency {
  std::optional<int> samples;      // frames the figures below are over, in [1, 300]
  std::optional<double> p50_ms;    // their median, ms
  std::optional<double> p99_ms;    // their 99th percentile, ms
  std::optional<double> max_ms;    // the slowest of them, ms
  std::optional<uint64_t> frames;  // frames processed since the daemon started
  std::optional<double> total_ms;  // the processing time of all of those, ms
};

// status.camera: the frame source.
struct CameraStatus {
  std::optional<std::string> source;           // always: "replay", "aravis", ... (camera.source)
  std::optional<bool> connected;               // always: streaming now
  std::optional<std::string> state;            // always: the source's state ("streaming", ...)
  std::optional<uint64_t> frames;              // always: frames received since the start
  std::optional<uint64_t> incomplete;          // always: frames the camera delivered incomplete
  std::optional<uint64_t> skipped;             // always: frames dropped because processing lagged
  std::optional<uint64_t> underruns;           // always: buffer underruns
  std::optional<uint64_t> unreadable;          // always: frames that could not be read (replay)
  std::optional<uint64_t> invalid;             // always: frames refused before detection
  std::optional<double> fps;                   // always: frames per second, rounded to 0.01
  std::optional<std::string> error;            // when the camera cannot be opened or started
  std::optional<std::string> last_unreadable;  // when a frame was unreadable: the last one
  std::optional<std::string> last_invalid;     // when a frame was invalid: "frame N: why"
  std::optional<FrameLatency> latency;         // once a frame was processed (see above)
};

// status.capture.uncertainty: the intermediate calibration's parameter uncertainty, when the
// capture's readiness depends on it (capture.max_focal_std_fraction, max_principal_std_px)
// and one has been computed.
struct CaptureUncertainty {
  std::optional<int> views;                  // kept views it was computed on
  std::optional<double> focal_std_fraction;  // std of fx, fy over their value
  std::optional<double> principal_std_px;    // std of cx, cy
  // The readiness bounds they are held to (capture.max_focal_std_fraction,
  // max_principal_std_px), when set (> 0).
  std::optional<double> max_focal_std_fraction;
  std::optional<double> max_principal_std_px;
};

// status.capture: the capture session's guidance (core/capture_scheduler.h CaptureGuidance).
struct CaptureStatus {
  std::optional<int> kept;                          // always: views kept (0 before the first frame)
  std::optional<int> target;                        // always: views wanted (capture.min_views)
  std::optional<double> coverage;                   // always: fraction of the image's cells covered
  std::optional<double> border_coverage;            // always: the same for the outer ring of cells
  std::optional<bool> ready;                        // always: enough views to calibrate well
  std::optional<std::vector<std::string>> missing;  // always: what is missing, one line each
                                                    // (["no frame seen yet"] before a frame)
  std::optional<std::map<std::string, int>> rejected;  // always: frames rejected, by reason
                                                       // ({} before the first frame)
  std::optional<int> frames_seen;                      // always: frames the session's scheduler saw
  std::optional<std::string> next_pose;  // when there is a suggestion: where to hold the board
  std::optional<CaptureUncertainty> uncertainty;  // when computed (see above)
  std::optional<uint64_t> frames_wrong_size;      // always: frames refused for their size
  // always: frames unchanged since a frame the scheduler rejected as a duplicate or as
  // boardless, given that frame's detection instead of a new one (daemon/capture_pipeline.h)
  std::optional<uint64_t> detections_reused;
  // always: frames the scheduler judged from their located corners, without the X-junction
  // fit, because they could not be kept (moving, or a hold at a pose already kept:
  // CaptureScheduler::NeedsRefinement)
  std::optional<uint64_t> fits_skipped;
  std::optional<std::string> error;               // while frames are not of the session's size
  std::optional<std::string> session_save_error;  // while the session cannot be saved
};

// status.optimizer: the calibration running, or the last one.
struct OptimizerStatus {
  std::optional<std::string> method;   // always: calibration.method ("hybrid", "lm", ...)
  std::optional<std::string> model;    // always: calibration.model ("auto", "opencv5", ...)
  std::optional<bool> running;         // always
  std::optional<std::string> phase;    // always: "zhang", "qpso", "lm" ("" before a run)
  std::optional<int> iteration;        // always: within the phase
  std::optional<int> iterations;       // always: the phase's budget
  std::optional<double> best_fitness;  // always: the phase's objective, px^2
  std::optional<int64_t> evaluations;  // always: objective evaluations so far
};

// The candidate calibration in brief: status.result and the result event's "result".
struct ResultSummary {
  std::optional<double> rms_px;       // always: reprojection RMS
  std::optional<std::string> method;  // always ("" when the document has none)
  std::optional<std::string> model;   // always: the lens model fitted ("opencv5", ...)
  // when the model was chosen (calibration.model "auto"): why, one sentence
  std::optional<std::string> model_reason;
  std::optional<std::string> termination;  // always: "converged", ... ("" when none)
  std::optional<std::string> finished_at;  // always: UTC, ISO 8601 ("" when none)
  std::optional<uint64_t> views;           // always: the document's views, used or not
  std::optional<std::string> verdict;      // when the document has one: "pass" or "fail"
  std::optional<std::vector<VerdictReason>> verdict_reasons;  // when the document has them
  std::optional<double> held_out_rms_px;  // when validated: leave-one-view-out RMS
  std::optional<Intrinsics> intrinsics;   // when the document has them
  // When the uncertainty was computed: each parameter's standard deviation, in its unit (0
  // for a parameter held fixed).
  std::optional<Intrinsics> intrinsics_std;
};

// status.active: the active calibration in brief.
struct ActiveSummary {
  std::optional<std::string> id;            // always: its history id ("" when none)
  std::optional<std::string> activated_at;  // always: UTC, ISO 8601 ("" when none)
  std::optional<double> rms_px;             // always (0.0 when the document has none)
  std::optional<std::string> verdict;       // when the document has one
};

// The last verification in brief: status.verification, each entry of the verification
// trend, and the payload of the drift event.
struct VerificationSummary {
  std::optional<std::string> verdict;         // nullable, always: "ok", "degraded", "drifted";
                                              // null when the verification could not decide
  std::optional<std::string> verified_at;     // always: UTC, ISO 8601 ("" when unknown)
  std::optional<std::string> calibration_id;  // always: the calibration verified ("" unknown)
  std::optional<std::string> error;           // when it could not decide: why
  std::optional<std::vector<std::string>> reasons;  // when decided: every rule that fired
  std::optional<int> views;                         // when decided: fresh views used
  std::optional<std::string> trigger;               // when decided: "request" or "periodic"
  std::optional<double> residual_rms_px;     // when decided (not after a restart): residual RMS
  std::optional<double> residual_ratio;      // with it: residuals over their prediction
  std::optional<double> significance_sigma;  // when a refit ran: how far the intrinsics moved
  std::optional<double> projection_rms_px;   // with it: what the move means in pixels
};

// status.verification_progress: while verifying.
struct VerificationProgress {
  std::optional<uint64_t> kept;  // fresh views kept so far
  std::optional<int> target;     // fresh views wanted (verify.views)
};

// status.failure: why the last calibration failed. Lenient in its own way: a "failure" that is
// present but not an object still reads as a Failure (without message), and a number sent as
// the message is kept as its JSON text ("5"), so the operator sees that something failed.
struct Failure {
  std::optional<std::string> message;
};

// The daemon's HTTP server (config http.listen), when it runs one.
struct HttpStatus {
  std::optional<std::string> url;         // the page: "http://127.0.0.1:8090/"
  std::optional<std::string> token_file;  // holds the actions' token (the daemon's group reads it)
};

// The daemon's MQTT client (config mqtt.host), when it runs one (daemon/mqtt_publisher.h).
struct MqttStatus {
  std::optional<std::string> broker;        // always: "host:port"
  std::optional<std::string> topic_prefix;  // always
  std::optional<bool> connected;            // always: connected to the broker now
  std::optional<uint64_t> connects;         // always: connections made since the start
  std::optional<uint64_t> published;        // always: messages handed to the broker
  std::optional<uint64_t> status_dropped;   // always: periodic statuses replaced unsent
  std::optional<uint64_t> events_dropped;   // always: events dropped (the queue was full)
  std::optional<uint64_t> queued;           // always: messages waiting
  std::optional<uint64_t> commands;         // always: command messages received
  std::optional<std::string> last_error;    // when a connection failed or ended: why
};

// status.counters: totals since the daemon started, what GET /metrics exposes as Prometheus
// counters. They never go down while the daemon runs and start from 0 at each start (a
// restored session's earlier views are not counted again); status.capture's kept and
// rejected are the current session's and start afresh with it. Every map has all its keys,
// 0 included, so a series exists before its first event.
struct Counters {
  std::optional<uint64_t> views_kept;  // always: views kept by the capture, every session
  // always: frames the capture rejected, by reason: capture.rejected's names ("moving",
  // "blurred", "duplicate", "no_board", "border", "detection_failed").
  std::optional<std::map<std::string, uint64_t>> views_rejected;
  // always: calibrations that ended, by outcome: "pass" and "fail" (a result, by its quality
  // gate's verdict), "failed" (no usable result: state failed) and "cancelled" (`cancel`, or
  // the daemon stopping; not a failure, so a failure-rate alert does not fire on it).
  std::optional<std::map<std::string, uint64_t>> calibrations;
  std::optional<uint64_t> activations;  // always: candidates activated by `save`
  // always: verifications that ended (requested or periodic), by verdict: "ok", "degraded",
  // "drifted", and "undecided" for one that could not decide (its verdict is null).
  std::optional<std::map<std::string, uint64_t>> verifications;
};

// The status object: the `status` reply's data, the status event, a state event's "status".
struct Status {
  std::optional<std::string> state;          // always: "idle", "capturing", "calibrating",
                                             // "done", "failed", "verifying"
  std::optional<std::string> state_since;    // always: when the state was entered, UTC ISO 8601
  std::optional<CameraStatus> camera;        // always
  std::optional<CaptureStatus> capture;      // always
  std::optional<OptimizerStatus> optimizer;  // always
  std::optional<ResultSummary> result;       // nullable, always: the candidate; null when none
  std::optional<ActiveSummary> active;       // nullable, always: null when none is active
  std::optional<int> history;                // always: calibrations in the history
  std::optional<VerificationSummary> verification;  // nullable, always: null before the first
  std::optional<VerificationProgress> verification_progress;  // in state verifying
  std::optional<Failure> failure;    // in state failed, when the failure has a message
  std::optional<HttpStatus> http;    // when the daemon serves HTTP
  std::optional<Counters> counters;  // always: totals since the daemon started (above)
  std::optional<MqttStatus> mqtt;    // when the daemon publishes to a broker
  // Read from a daemon before "failure" existed (a reply reserves "error" for errors, so the
  // daemon never sets it today). Written when set.
  std::optional<std::string> error;
};

// ---- Event payloads ----

// "state": the state changed.
struct StateEvent {
  std::optional<std::string> state;     // always: the new state
  std::optional<std::string> previous;  // always: the state left
  std::optional<std::string> reason;    // always: why ("start_capture", the failure, ...)
  std::optional<Status> status;         // always: the status after the change
};

// "view": a frame was kept or rejected as a view. Three forms:
//   rejected:      frame, kept (false), reason (RejectReasonName), kept_count, coverage
//   kept:          frame, kept (true), reason (why it was kept), kept_count, coverage, ready,
//                  missing
//   verification:  frame, kept (true), verification (true), reason, kept_count (fresh views)
struct ViewEvent {
  std::optional<uint64_t> frame;  // the frame's id
  std::optional<bool> kept;
  std::optional<bool> verification;  // a fresh view of a verification
  std::optional<std::string> reason;
  std::optional<int> kept_count;                    // views kept now
  std::optional<double> coverage;                   // as status.capture.coverage
  std::optional<bool> ready;                        // when kept: as status.capture.ready
  std::optional<std::vector<std::string>> missing;  // when kept: as status.capture.missing
};

// "progress": the optimizer's progress, at most every 100 ms while calibrating.
struct ProgressEvent {
  std::optional<std::string> phase;      // always: "zhang", "qpso", "lm"
  std::optional<int> iteration;          // always
  std::optional<int> iterations;         // always
  std::optional<double> best_fitness;    // always: px^2
  std::optional<int64_t> evaluations;    // always
  std::optional<Intrinsics> parameters;  // always: the best parameters so far
};

// "result": a calibration finished (result), or a candidate was activated (activated and
// result).
struct ResultEvent {
  std::optional<std::string> activated;     // when saved: the new active calibration's id
  std::optional<std::string> activated_at;  // with it: when, UTC ISO 8601
  std::optional<ResultSummary> result;      // nullable, always: the candidate
};

// "drift": a verification finished; the payload is its VerificationSummary.
using DriftEvent = VerificationSummary;
// "status": the status once a second; the payload is the Status.
using StatusEvent = Status;

// ---- Codec ----
// to_json writes what is set (see the top); from_json never throws and resets `out` first.

void to_json(nlohmann::json& j, const Intrinsics& v);
void from_json(const nlohmann::json& j, Intrinsics& v);
void to_json(nlohmann::json& j, const VerdictReason& v);
void from_json(const nlohmann::json& j, VerdictReason& v);
void to_json(nlohmann::json& j, const FrameLatency& v);
void from_json(const nlohmann::json& j, FrameLatency& v);
void to_json(nlohmann::json& j, const CameraStatus& v);
void from_json(const nlohmann::json& j, CameraStatus& v);
void to_json(nlohmann::json& j, const CaptureUncertainty& v);
void from_json(const nlohmann::json& j, CaptureUncertainty& v);
void to_json(nlohmann::json& j, const CaptureStatus& v);
void from_json(const nlohmann::json& j, CaptureStatus& v);
void to_json(nlohmann::json& j, const OptimizerStatus& v);
void from_json(const nlohmann::json& j, OptimizerStatus& v);
void to_json(nlohmann::json& j, const ResultSummary& v);
void from_json(const nlohmann::json& j, ResultSummary& v);
void to_json(nlohmann::json& j, const ActiveSummary& v);
void from_json(const nlohmann::json& j, ActiveSummary& v);
void to_json(nlohmann::json& j, const VerificationSummary& v);
void from_json(const nlohmann::json& j, VerificationSummary& v);
void to_json(nlohmann::json& j, const VerificationProgress& v);
void from_json(const nlohmann::json& j, VerificationProgress& v);
void to_json(nlohmann::json& j, const HttpStatus& v);
void from_json(const nlohmann::json& j, HttpStatus& v);
void to_json(nlohmann::json& j, const Counters& v);
void from_json(const nlohmann::json& j, Counters& v);
void to_json(nlohmann::json& j, const MqttStatus& v);
void from_json(const nlohmann::json& j, MqttStatus& v);
void to_json(nlohmann::json& j, const Failure& v);
void from_json(const nlohmann::json& j, Failure& v);
void to_json(nlohmann::json& j, const Status& v);
void from_json(const nlohmann::json& j, Status& v);
void to_json(nlohmann::json& j, const StateEvent& v);
void from_json(const nlohmann::json& j, StateEvent& v);
void to_json(nlohmann::json& j, const ViewEvent& v);
void from_json(const nlohmann::json& j, ViewEvent& v);
void to_json(nlohmann::json& j, const ProgressEvent& v);
void from_json(const nlohmann::json& j, ProgressEvent& v);
void to_json(nlohmann::json& j, const ResultEvent& v);
void from_json(const nlohmann::json& j, ResultEvent& v);

// The kind of an event message ({"event": "<kind>", ...}); nullopt when `message` is not an
// object or its "event" is not a string.
std::optional<std::string> EventKindOf(const nlohmann::json& message);
// An event message without its "event" key (an empty object when `message` is not an
// object): what a reader shows of an event it has no struct for.
nlohmann::json EventPayloadOf(const nlohmann::json& message);
// The status object in a reply: the reply's "status" member when it is an object and the
// reply has no "state" of its own, else the reply itself (the status reply carries the status
// as its data).
const nlohmann::json& StatusObjectOf(const nlohmann::json& reply);

}  // namespace calibd::protocol
