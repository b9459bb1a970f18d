#include "ctl/calibctl_format.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <optional>
#include <string>

#include "protocol/control_protocol.h"
#include "protocol/replies.h"
#include "protocol/status.h"

namespace calibd::ctl {
namespace {

using json = nlohmann::json;

// ---- What a daemon of another version may send: every field is optional. ----
// The status, events and replies are read through their codecs (protocol/status.h,
// protocol/replies.h), which leave a missing, null or wrongly typed field unset; here an
// unset field prints as "-".

std::string Printf(const char* format, double value) {
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), format, value);
  return buffer;
}

std::string Text(const std::optional<std::string>& value) { return value ? *value : "-"; }

// An integer count.
template <typename T>
std::string Count(const std::optional<T>& value) {
  return value ? std::to_string(*value) : "-";
}

// A number with `format` (printf), "-" when unset or not finite.
std::string Number(const std::optional<double>& value, const char* format) {
  if (!value || !std::isfinite(*value)) return "-";
  return Printf(format, *value);
}

// A ratio as a percentage, "-" when unset or not finite.
std::string Percent(const std::optional<double>& value) {
  if (!value || !std::isfinite(*value)) return "-";
  return Printf("%.0f%%", std::floor(*value * 100.0 + 1e-9));
}

template <typename T>
double Fraction(const std::optional<T>& numerator, const std::optional<T>& denominator) {
  if (!numerator || !denominator) return NAN;
  const double d = static_cast<double>(*denominator);
  if (d <= 0) return NAN;
  return static_cast<double>(*numerator) / d;
}

double OrNan(const std::optional<double>& value) { return value ? *value : NAN; }

// Why the last calibration failed, from a status: its "failure" ("error" from a daemon before
// it was renamed: "error" is reserved in a reply). nullopt when there is none.
std::optional<std::string> FailureText(const protocol::Status& status) {
  if (status.failure) return Text(status.failure->message);
  if (status.error) return *status.error;
  return std::nullopt;
}

// A verdict's reasons as text: a check (core/quality_gate.h GateCheck) shows as its message,
// else its figure.
std::vector<std::string> ReasonTexts(
    const std::optional<std::vector<protocol::VerdictReason>>& reasons) {
  std::vector<std::string> out;
  if (!reasons) return out;
  for (const auto& r : *reasons) {
    if (r.text) {
      out.push_back(*r.text);
    } else {
      out.push_back(r.message ? *r.message : Text(r.figure));
    }
  }
  return out;
}

std::string Join(const std::vector<std::string>& items, const std::string& separator) {
  std::string out;
  for (const auto& item : items) out += (out.empty() ? "" : separator) + item;
  return out;
}

// A label column of fixed width, so values line up.
std::string Line(const std::string& label, const std::string& value) {
  std::string out = label;
  if (out.size() < 11) out.append(11 - out.size(), ' ');
  return out + value + "\n";
}

std::string RmsText(const std::optional<double>& rms_px) {
  const std::string rms = Number(rms_px, "%.4f");
  return rms == "-" ? "-" : rms + " px";
}

// "RMS 0.0120 px, 15 views, verdict pass, converged, finished T" for a result summary.
std::string ResultSummaryText(const protocol::ResultSummary& result) {
  std::string out = "RMS " + RmsText(result.rms_px);
  if (result.model) out += ", model " + *result.model;
  if (result.views) out += ", " + Count(result.views) + " views";
  out += ", verdict " + Text(result.verdict);
  const auto reasons = ReasonTexts(result.verdict_reasons);
  if (!reasons.empty()) out += " (" + Join(reasons, "; ") + ")";
  if (result.termination) out += ", " + *result.termination;
  if (result.finished_at) out += ", finished " + *result.finished_at;
  return out;
}

std::string CaptureBarText(const std::optional<int>& kept, const std::optional<int>& target,
                           const std::optional<double>& coverage, int width) {
  return ProgressBar(OrNan(coverage), width) + " " + Count(kept) + "/" + Count(target) + " views";
}

std::string OptimizerBarText(const std::optional<std::string>& phase,
                             const std::optional<int>& iteration,
                             const std::optional<int>& iterations, int width) {
  std::string out = phase ? *phase + " " : "";
  out += ProgressBar(Fraction(iteration, iterations), width);
  out += " " + Count(iteration) + "/" + Count(iterations);
  return out;
}

// The parameter `name` ("fx", ..., "s4") of `k`.
const std::optional<double>& Param(const protocol::Intrinsics& k, const std::string& name) {
  static const std::optional<double> kUnset;
  for (const protocol::IntrinsicsField& f : protocol::kIntrinsicsFields) {
    if (name == f.name) return k.*f.member;
  }
  return kUnset;
}

// Reads a number for --timeout; false unless the whole text is a finite number.
bool ParseSeconds(const std::string& text, double* seconds) {
  if (text.empty()) return false;
  char* end = nullptr;
  const double value = std::strtod(text.c_str(), &end);
  if (end != text.c_str() + text.size() || !std::isfinite(value)) return false;
  *seconds = value;
  return true;
}

struct CommandWord {
  const char* word;
  ControlCommand command;
  const char* help;
};

const std::vector<CommandWord>& CommandWords() {
  static const std::vector<CommandWord> words = {
      {"status", ControlCommand::kStatus, "show the daemon's state, capture and optimizer"},
      {"start", ControlCommand::kStartCapture, "start capturing board views"},
      {"stop", ControlCommand::kStopCapture, "stop capturing (the views are kept)"},
      {"calibrate", ControlCommand::kCalibrate, "calibrate on the views kept"},
      {"cancel", ControlCommand::kCancel, "stop the capture or calibration running"},
      {"result", ControlCommand::kGetResult, "show the latest calibration result"},
      {"save", ControlCommand::kSave,
       "make the latest result the active calibration (--force: even if worse)"},
      {"reset", ControlCommand::kReset, "drop the session's views and result"},
      {"watch", ControlCommand::kSubscribe,
       "show live progress until interrupted (--until-done: until done or failed)"},
      {"verify", ControlCommand::kVerify,
       "check the active calibration on fresh views; waits for the verdict (exit 0 ok, 10\n"
       "                        degraded, 11 drifted)"},
      {"active", ControlCommand::kGetActive, "show the active calibration and its history"},
      {"export", ControlCommand::kGetActive,
       "write the active calibration: --format opencv|ros|mrcal --out FILE\n"
       "                        [--camera-name NAME]"},
      {"report", ControlCommand::kGetActive,
       "draw the active calibration's pictures and HTML page: --out DIR"},
      {"ui", ControlCommand::kStatus,
       "print the address of the daemon's page, with the token its buttons need"},
  };
  return words;
}

}  // namespace

// ---- Command line ----

std::string UsageText() {
  std::string out =
      "usage: calibctl [--socket PATH | --camera NAME] [--json] [--timeout S] COMMAND\n"
      "\n"
      "Talks to calibd's control socket.\n"
      "\n"
      "commands:\n";
  for (const auto& w : CommandWords()) {
    std::string name = w.word;
    if (name == "save") name = "save [--force]";
    if (name == "watch") name = "watch [--until-done]";
    name.resize(std::max<size_t>(name.size(), 22), ' ');
    out += "  " + name + w.help + "\n";
  }
  out +=
      "\n"
      "options:\n"
      "  --socket PATH         the daemon's control socket\n"
      "  --camera NAME         the socket of camera NAME: /run/calibd/NAME.sock\n"
      "                        (default: $CALIBD_SOCKET, else /run/calibd/cam0.sock)\n"
      "  --json                print the raw replies (watch: the events), one JSON object a line\n"
      "  --timeout S           seconds to wait for the daemon (default 5)\n"
      "  --help                this text\n"
      "\n"
      "exit status: 0 ok, 1 the daemon replied an error (watch --until-done: the calibration\n"
      "failed), 2 usage error, 3 cannot connect, connection lost or timeout, 130 watch\n"
      "--until-done interrupted.\n";
  return out;
}

ParseOutcome ParseArgs(const std::vector<std::string>& args, const char* env_socket,
                       CtlOptions* options, std::string* error) {
  *options = CtlOptions{};
  error->clear();
  std::string socket_flag, camera;
  bool have_socket = false, have_camera = false, force = false;
  std::vector<std::string> positional;

  for (size_t i = 0; i < args.size(); ++i) {
    std::string arg = args[i];
    std::string value;
    bool inline_value = false;
    if (arg.rfind("--", 0) == 0) {
      const size_t eq = arg.find('=');
      if (eq != std::string::npos) {
        value = arg.substr(eq + 1);
        arg = arg.substr(0, eq);
        inline_value = true;
      }
    }
    // Fetches the value of an option that takes one.
    auto take_value = [&](std::string* out) {
      if (inline_value) {
        *out = value;
        return true;
      }
      if (i + 1 >= args.size()) {
        *error = arg + " needs a value";
        return false;
      }
      *out = args[++i];
      return true;
    };
    auto no_value = [&]() {
      if (!inline_value) return true;
      *error = arg + " takes no value (got \"" + value + "\")";
      return false;
    };

    if (arg == "--help" || arg == "-h") {
      return ParseOutcome::kHelp;
    } else if (arg == "--socket") {
      if (!take_value(&socket_flag)) return ParseOutcome::kUsageError;
      if (socket_flag.empty()) {
        *error = "--socket: empty path";
        return ParseOutcome::kUsageError;
      }
      have_socket = true;
    } else if (arg == "--camera") {
      if (!take_value(&camera)) return ParseOutcome::kUsageError;
      if (camera.empty() || camera.find('/') != std::string::npos || camera == "." ||
          camera == "..") {
        *error = "--camera \"" + camera + "\": a camera name is not empty and has no '/'";
        return ParseOutcome::kUsageError;
      }
      have_camera = true;
    } else if (arg == "--json") {
      if (!no_value()) return ParseOutcome::kUsageError;
      options->json = true;
    } else if (arg == "--timeout") {
      std::string text;
      if (!take_value(&text)) return ParseOutcome::kUsageError;
      double seconds = 0;
      if (!ParseSeconds(text, &seconds) || seconds <= 0 || seconds > 1e6) {
        *error = "--timeout " + text + ": must be a number of seconds > 0 and <= 1000000";
        return ParseOutcome::kUsageError;
      }
      options->timeout_s = seconds;
    } else if (arg == "--force") {
      if (!no_value()) return ParseOutcome::kUsageError;
      force = true;
    } else if (arg == "--until-done") {
      if (!no_value()) return ParseOutcome::kUsageError;
      options->until_done = true;
    } else if (arg == "--format" || arg == "--out" || arg == "--camera-name") {
      std::string v;
      if (!take_value(&v)) return ParseOutcome::kUsageError;
      (arg == "--format" ? options->format
       : arg == "--out"  ? options->out
                         : options->camera_name) = v;
    } else if (arg.size() > 1 && arg[0] == '-') {
      *error = "unknown option " + arg;
      return ParseOutcome::kUsageError;
    } else {
      positional.push_back(args[i]);
    }
  }

  if (have_socket && have_camera) {
    *error = "--socket and --camera both name a socket: give one";
    return ParseOutcome::kUsageError;
  }
  if (positional.empty()) {
    *error = "no command given";
    return ParseOutcome::kUsageError;
  }
  if (positional.size() > 1) {
    *error =
        "one command at a time: got \"" + positional[0] + "\" and then \"" + positional[1] + "\"";
    return ParseOutcome::kUsageError;
  }
  options->command = positional[0];
  const CommandWord* word = nullptr;
  for (const auto& w : CommandWords()) {
    if (options->command == w.word) word = &w;
  }
  if (word == nullptr) {
    std::vector<std::string> names;
    for (const auto& w : CommandWords()) names.push_back(w.word);
    *error = "unknown command \"" + options->command + "\" (commands: " + Join(names, ", ") + ")";
    return ParseOutcome::kUsageError;
  }
  if (force && word->command != ControlCommand::kSave) {
    *error = "--force only applies to save, not to " + options->command;
    return ParseOutcome::kUsageError;
  }
  const bool writes = options->command == "export" || options->command == "report";
  if (!writes &&
      (!options->format.empty() || !options->out.empty() || !options->camera_name.empty())) {
    *error = "--format, --out and --camera-name only apply to export and report";
    return ParseOutcome::kUsageError;
  }
  if (writes && options->out.empty()) {
    *error = options->command + " needs --out " + (options->command == "export" ? "FILE" : "DIR");
    return ParseOutcome::kUsageError;
  }
  if (options->command == "export" && options->format.empty()) {
    *error = "export needs --format opencv|ros|mrcal";
    return ParseOutcome::kUsageError;
  }
  if (options->command == "report" && (!options->format.empty() || !options->camera_name.empty())) {
    *error = "report takes --out DIR only";
    return ParseOutcome::kUsageError;
  }
  if (options->until_done && options->command != "watch") {
    *error = "--until-done only applies to watch, not to " + options->command;
    return ParseOutcome::kUsageError;
  }

  if (have_socket) {
    options->socket_path = socket_flag;
  } else if (have_camera) {
    options->socket_path = "/run/calibd/" + camera + ".sock";
  } else if (env_socket != nullptr && env_socket[0] != '\0') {
    options->socket_path = env_socket;
  } else {
    options->socket_path = kDefaultSocket;
  }

  ControlRequest request;
  request.command = word->command;
  request.force = force;
  options->request = RequestToJson(request);
  return ParseOutcome::kRun;
}

// ---- Bars ----

std::string ProgressBar(double fraction, int width) {
  if (width < 1) width = 1;
  std::string bar = "[";
  if (!std::isfinite(fraction)) {
    bar.append(static_cast<size_t>(width), '.');
    return bar + "]   -";
  }
  fraction = std::clamp(fraction, 0.0, 1.0);
  const int filled = static_cast<int>(std::lround(fraction * width));
  bar.append(static_cast<size_t>(filled), '#');
  bar.append(static_cast<size_t>(width - filled), '.');
  // Rounded down, so "100%" means complete; the epsilon keeps 0.47 (46.999...) at 47.
  const int percent = static_cast<int>(std::floor(fraction * 100.0 + 1e-9));
  char tail[16];
  std::snprintf(tail, sizeof(tail), "] %3d%%", percent);
  return bar + tail;
}

std::string ProgressBar(const json& fraction, int width) {
  return ProgressBar(fraction.is_number() ? fraction.get<double>() : NAN, width);
}

// ---- Replies ----

const json& StatusOf(const json& reply) { return protocol::StatusObjectOf(reply); }

json ResultOf(const json& reply) { return protocol::ResultDocumentOf(reply); }

std::string FormatStatus(const json& status_json) {
  const auto status = status_json.get<protocol::Status>();
  std::string out;
  std::string state = Text(status.state);
  if (status.state_since) state += " since " + *status.state_since;
  out += Line("state", state);
  if (const auto failure = FailureText(status)) out += Line("error", *failure);

  if (!status.camera) {
    out += Line("camera", "-");
  } else {
    const protocol::CameraStatus& camera = *status.camera;
    std::string text = Text(camera.source);
    text += !camera.connected ? ", connected -"
                              : (*camera.connected ? ", connected" : ", NOT CONNECTED");
    if (camera.state) text += " (" + *camera.state + ")";
    text += "; " + Count(camera.frames) + " frames, " + Count(camera.incomplete) + " incomplete";
    if (camera.skipped) text += ", " + Count(camera.skipped) + " skipped";
    // Frames that never became images are shown only when there are some.
    if (camera.unreadable && *camera.unreadable > 0) {
      text += ", " + Count(camera.unreadable) + " unreadable";
    }
    if (camera.invalid && *camera.invalid > 0) text += ", " + Count(camera.invalid) + " invalid";
    text += ", " + Number(camera.fps, "%.2f") + " fps";
    out += Line("camera", text);
    if (camera.last_unreadable) out += Line("  last", "unreadable " + *camera.last_unreadable);
    if (camera.last_invalid) out += Line("  last", "invalid " + *camera.last_invalid);
    if (camera.latency) {  // the daemon's time over each frame (status.camera.latency)
      const protocol::FrameLatency& l = *camera.latency;
      out +=
          Line("  latency", "p50 " + Number(l.p50_ms, "%.1f") + " ms, p99 " +
                                Number(l.p99_ms, "%.1f") + " ms, max " + Number(l.max_ms, "%.1f") +
                                " ms over the latest " + Count(l.samples) + " frames");
    }
  }

  if (!status.capture) {
    out += Line("capture", "-");
  } else {
    const protocol::CaptureStatus& capture = *status.capture;
    // "11 views kept, 10 wanted": the target is not a limit, so never "11/10".
    const std::string kept = Count(capture.kept);
    std::string text = kept + (kept == "1" ? " view" : " views") + " kept, " +
                       Count(capture.target) + " wanted, coverage " +
                       ProgressBar(OrNan(capture.coverage));
    if (capture.border_coverage) text += ", border " + Percent(capture.border_coverage);
    text += ", ready: " +
            (capture.ready ? std::string(*capture.ready ? "yes" : "no") : std::string("-"));
    out += Line("capture", text);
    if (capture.missing) {
      for (size_t i = 0; i < capture.missing->size(); ++i) {
        out += Line(i == 0 ? "  missing" : "", (*capture.missing)[i]);
      }
    }
    // The scheduler's suggestion, as the operator page shows it (a coded target's names the
    // image corner or edge to push the board past).
    if (capture.next_pose && !capture.next_pose->empty()) out += Line("  next", *capture.next_pose);
    std::string rejections;
    if (capture.rejected) {
      std::vector<std::string> parts;
      for (const auto& [reason, count] : *capture.rejected) {
        parts.push_back(reason + " " + std::to_string(count));
      }
      rejections = parts.empty() ? "none" : Join(parts, ", ");
    }
    if (capture.frames_seen) {
      rejections += (rejections.empty() ? "" : "; ") + Count(capture.frames_seen) + " frames seen";
    }
    if (!rejections.empty()) out += Line("  rejected", rejections);
    if (capture.error) out += Line("  problem", *capture.error);
    if (capture.session_save_error) {
      out += Line("  problem", "session not saved: " + *capture.session_save_error);
    }
  }

  if (!status.optimizer) {
    out += Line("optimizer", "-");
  } else {
    const protocol::OptimizerStatus& optimizer = *status.optimizer;
    std::string text =
        Text(optimizer.method) + (optimizer.model ? ", model " + *optimizer.model : "") +
        ", phase " + Text(optimizer.phase) + " " +
        OptimizerBarText(std::nullopt, optimizer.iteration, optimizer.iterations, 20) +
        ", best fitness " + Number(optimizer.best_fitness, "%.6g");
    if (optimizer.running) text += *optimizer.running ? " (running)" : " (not running)";
    out += Line("optimizer", text);
  }

  out += Line("result", status.result ? ResultSummaryText(*status.result) : "none yet");

  if (!status.active) {
    out += Line("active", "none");
  } else {
    const protocol::ActiveSummary& active = *status.active;
    std::string text = Text(active.id);
    if (active.activated_at) text += ", activated " + *active.activated_at;
    text += ", RMS " + RmsText(active.rms_px);
    if (active.verdict) text += ", verdict " + *active.verdict;
    out += Line("active", text);
  }
  if (status.history) {
    out += Line("history",
                Count(status.history) + " calibrations activated (the active one included)");
  }
  if (status.counters) {  // totals since the daemon started (what /metrics exposes)
    const protocol::Counters& c = *status.counters;
    auto by = [](const std::optional<std::map<std::string, uint64_t>>& counts) {
      std::string text;
      if (counts) {
        for (const auto& [name, n] : *counts) {
          if (n > 0) text += (text.empty() ? "" : ", ") + name + " " + std::to_string(n);
        }
      }
      return text.empty() ? std::string() : " (" + text + ")";
    };
    uint64_t calibrations = 0, verifications = 0;
    if (c.calibrations) {
      for (const auto& [name, n] : *c.calibrations) calibrations += n;
    }
    if (c.verifications) {
      for (const auto& [name, n] : *c.verifications) verifications += n;
    }
    out +=
        Line("totals", "since start " + Count(c.views_kept) + " views kept, " +
                           std::to_string(calibrations) + " calibrations" + by(c.calibrations) +
                           ", " + Count(c.activations) + " activations, " +
                           std::to_string(verifications) + " verifications" + by(c.verifications));
  }
  if (status.mqtt) {
    const protocol::MqttStatus& m = *status.mqtt;
    std::string text =
        Text(m.broker) + (m.connected && *m.connected ? ", connected" : ", NOT CONNECTED") +
        ", topics " + Text(m.topic_prefix) + "/...; " + Count(m.published) + " published";
    if (m.status_dropped && *m.status_dropped > 0) {
      text += ", " + Count(m.status_dropped) + " statuses dropped";
    }
    if (m.events_dropped && *m.events_dropped > 0) {
      text += ", " + Count(m.events_dropped) + " EVENTS DROPPED";
    }
    if (m.queued && *m.queued > 0) text += ", " + Count(m.queued) + " waiting";
    out += Line("mqtt", text);
    if (m.last_error && !(m.connected && *m.connected)) out += Line("  problem", *m.last_error);
  }
  return out;
}

std::string FormatResult(const json& result_json) {
  if (!result_json.is_object()) return "no calibration result yet\n";
  const auto result = result_json.get<protocol::CalibrationView>();
  std::string out;
  out += Line("method", Text(result.method));
  // A document without "model" is of the opencv5 model (core/calibration_document.h).
  out += Line("model", result.model ? *result.model : std::string("opencv5"));
  if (result.model_reason) out += Line("  chosen", *result.model_reason);
  std::string rms = RmsText(result.rms_px);
  if (result.num_corners) rms += " over " + Count(result.num_corners) + " corners";
  if (result.views) {
    int used = 0;
    for (const auto& v : *result.views) used += v.used.value_or(false) ? 1 : 0;
    rms += ", " + std::to_string(used) + "/" + std::to_string(result.views->size()) + " views used";
  } else if (result.view_count) {
    rms += ", " + Count(result.view_count) + " views";
  }
  out += Line("RMS", rms);
  const std::string held_out = RmsText(result.held_out_rms_px);
  if (held_out != "-") out += Line("held-out", held_out + " (leave one view out)");
  const bool unusable = result.usable && !*result.usable;
  if (result.termination || unusable) {
    out += Line("end", Text(result.termination) + (unusable ? ", NOT usable" : ""));
  }
  std::string verdict = Text(result.verdict);
  const auto reasons = ReasonTexts(result.verdict_reasons);
  if (!reasons.empty()) verdict += ": " + Join(reasons, "; ");
  out += Line("verdict", verdict);
  if (result.error) out += Line("error", *result.error);

  // The model's distortion coefficients, in OpenCV's order for it (a document without a model
  // is opencv5; a model this calibctl does not know shows every coefficient it has).
  std::vector<std::string> distortion_names = {"k1", "k2", "p1", "p2", "k3"};
  const std::string model = result.model.value_or("opencv5");
  if (model == "rational" || model == "thin_prism") {
    distortion_names.insert(distortion_names.end(), {"k4", "k5", "k6"});
  }
  if (model == "thin_prism")
    distortion_names.insert(distortion_names.end(), {"s1", "s2", "s3", "s4"});
  if (model == "fisheye") distortion_names = {"k1", "k2", "k3", "k4"};
  const bool known_model =
      model == "opencv5" || model == "rational" || model == "thin_prism" || model == "fisheye";
  if (!known_model) {
    distortion_names = {"k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4"};
  }
  // The parameters: "intrinsics" by name, else the camera matrix and distortion arrays.
  protocol::Intrinsics params;
  if (result.intrinsics) {
    params = *result.intrinsics;
  } else {
    auto at = [&](size_t r, size_t c) -> std::optional<double> {
      if (result.camera_matrix.size() <= r || result.camera_matrix[r].size() <= c) return {};
      return result.camera_matrix[r][c];
    };
    params.fx = at(0, 0);
    params.skew = at(0, 1);
    params.cx = at(0, 2);
    params.fy = at(1, 1);
    params.cy = at(1, 2);
    for (size_t i = 0; i < distortion_names.size() && i < result.distortion.size(); ++i) {
      for (const protocol::IntrinsicsField& f : protocol::kIntrinsicsFields) {
        if (distortion_names[i] == f.name) params.*f.member = result.distortion[i];
      }
    }
  }
  const protocol::Intrinsics stds = result.uncertainty && result.uncertainty->std
                                        ? *result.uncertainty->std
                                        : protocol::Intrinsics{};
  const std::optional<std::vector<std::string>> estimated =
      result.uncertainty ? result.uncertainty->estimated : std::nullopt;
  auto is_estimated = [&](const std::string& name) {
    return !estimated || std::find(estimated->begin(), estimated->end(), name) != estimated->end();
  };
  std::vector<std::string> names = {"fx", "fy", "cx", "cy", "skew"};
  for (const std::string& name : distortion_names) {
    // An unknown model's rows: only the coefficients it has.
    if (known_model || Param(params, name)) names.push_back(name);
  }
  for (const std::string& name_text : names) {
    const char* name = name_text.c_str();
    const bool pixels = name[0] == 'f' || name[0] == 'c' || name_text == "skew";
    const char* format = pixels ? "%.3f" : "%.6f";
    std::string text = Number(Param(params, name), format);
    if (text.size() < 12) text.insert(0, 12 - text.size(), ' ');
    const bool known = text.back() != '-';
    const std::string unit = pixels ? " px" : "";
    if (Param(stds, name) && is_estimated(name)) {
      text += " +- " + Number(Param(stds, name), format) + unit;
    } else if (result.uncertainty && !is_estimated(name)) {
      text += " (fixed)";
    } else if (pixels && known) {
      text += unit;
    }
    out += Line(std::string("  ") + name, text);
  }
  return out;
}

std::string FormatOkReply(const std::string& command, const json& reply_json) {
  const auto reply = reply_json.get<protocol::CommandReply>();
  std::string text;
  if (command == "start") {
    text = "capture started";
  } else if (command == "stop") {
    text = "capture stopped";
  } else if (command == "calibrate") {
    text = "calibration started";
  } else if (command == "cancel") {
    text = "cancelled";
  } else if (command == "save") {
    std::optional<std::string> id = reply.id_saved;
    if (!id && reply.active) id = reply.active->id;
    if (!id) id = reply.active_id;
    text = "saved";
    if (id) text += ": active calibration " + *id;
    if (reply.path) text += " (" + *reply.path + ")";
  } else if (command == "reset") {
    text = "session reset";
  } else if (command == "watch") {
    text = "subscribed";
  } else {
    text = "ok";
  }
  if (reply.state) text += " (state: " + *reply.state + ")";
  if (reply.message) text += ": " + *reply.message;
  return text;
}

std::string FormatErrorReply(const json& reply) {
  const auto view = reply.get<protocol::ErrorReplyView>();
  if (view.error) return "calibctl: " + Text(view.error->code) + ": " + Text(view.error->message);
  if (view.error_text) return "calibctl: error: " + *view.error_text;
  std::string dump = reply.dump(-1, ' ', false, json::error_handler_t::replace);
  if (dump.size() > 200) dump = dump.substr(0, 200) + "...";
  return "calibctl: the daemon replied an error without a code: " + dump;
}

// ---- watch ----

void WatchRenderer::TakeStatus(const protocol::Status& status) {
  if (status.state) state_ = *status.state;
  error_ = FailureText(status).value_or("");
  if (status.capture) {
    kept_ = status.capture->kept;
    target_ = status.capture->target;
    coverage_ = status.capture->coverage;
  }
  if (status.optimizer) {
    phase_ = status.optimizer->phase;
    iteration_ = status.optimizer->iteration;
    iterations_ = status.optimizer->iterations;
    best_fitness_ = status.optimizer->best_fitness;
  }
}

std::string WatchRenderer::BarLine() const {
  std::string out = "capture " + CaptureBarText(kept_, target_, coverage_, 12) + " | optimizer " +
                    OptimizerBarText(phase_, iteration_, iterations_, 12);
  if (best_fitness_) out += " best " + Number(best_fitness_, "%.6g");
  return out;
}

// A line printed above the bar (on a terminal the bar is wiped and drawn again below it).
std::string WatchRenderer::Message(const std::string& line) {
  if (!tty_) return line + "\n";
  std::string out = bar_drawn_ ? "\r\033[K" : "";
  out += line + "\n";
  bar_drawn_ = false;
  return out;
}

std::string WatchRenderer::Redraw() {
  const std::string bar = BarLine();
  if (!tty_) {
    if (bar == last_bar_) return "";
    last_bar_ = bar;
    return bar + "\n";
  }
  if (bar_drawn_ && bar == last_bar_) return "";
  last_bar_ = bar;
  bar_drawn_ = true;
  return "\r\033[K" + bar;
}

std::string WatchRenderer::Begin(const json& status_json) {
  const auto status = status_json.get<protocol::Status>();
  // Nothing is taken from a status that is not an object (not even the absence of an error).
  if (status_json.is_object()) TakeStatus(status);
  std::string text = "state " + state_;
  if (status.state_since) text += " since " + *status.state_since;
  if (!error_.empty()) text += ": " + error_;
  std::string out = Message(text);  // before Redraw(): it changes what Message() wipes
  return out + Redraw();
}

std::string WatchRenderer::OnEvent(const json& event) {
  const std::string kind = protocol::EventKindOf(event).value_or("-");
  std::string out;
  if (kind == "state") {
    const auto e = event.get<protocol::StateEvent>();
    const std::string previous = e.previous ? *e.previous : state_;
    if (e.status) TakeStatus(*e.status);
    if (e.state) state_ = *e.state;
    std::string text = "state " + previous + " -> " + state_;
    if (state_ == "failed" && !error_.empty()) text += ": " + error_;
    out += Message(text);
  } else if (kind == "view") {
    const auto e = event.get<protocol::ViewEvent>();
    if (e.kept_count) kept_ = e.kept_count;
    if (e.coverage) coverage_ = e.coverage;
    std::string text = "view frame " + Count(e.frame);
    if (e.kept.value_or(false)) {
      text += " kept (" + Count(e.kept_count) + " kept, coverage " + Percent(e.coverage) + ")";
    } else {
      text += " rejected: " + Text(e.reason);
    }
    out += Message(text);
  } else if (kind == "progress") {
    const auto e = event.get<protocol::ProgressEvent>();
    if (e.phase) phase_ = e.phase;
    if (e.iteration) iteration_ = e.iteration;
    if (e.iterations) iterations_ = e.iterations;
    if (e.best_fitness) best_fitness_ = e.best_fitness;
  } else if (kind == "result") {
    const auto e = event.get<protocol::ResultEvent>();
    out += Message("result " + ResultSummaryText(e.result.value_or(protocol::ResultSummary{})));
  } else {
    // No struct is shown field by field here (drift, status, kinds of later versions): the
    // payload as JSON.
    out += Message(
        (kind == "-" ? std::string("event") : kind) + " " +
        protocol::EventPayloadOf(event).dump(-1, ' ', false, json::error_handler_t::replace));
  }
  return out + Redraw();
}

std::string WatchRenderer::Finish() {
  if (tty_ && bar_drawn_) {
    bar_drawn_ = false;
    return "\n";
  }
  return "";
}

std::string PageUrl(const protocol::Status& status, const std::string& token_file_text,
                    std::string* error) {
  if (!status.http || !status.http->url) {
    *error = "the daemon serves no page: set http.listen in its configuration";
    return "";
  }
  std::string token = token_file_text;
  while (!token.empty() && (token.back() == '\n' || token.back() == '\r')) token.pop_back();
  const bool hex = !token.empty() && token.size() <= 256 &&
                   token.find_first_not_of("0123456789abcdef") == std::string::npos;
  if (!hex) {
    *error = "the token file '" + status.http->token_file.value_or("") +
             "' does not hold a token (hex digits)";
    return "";
  }
  return *status.http->url + "?token=" + token;
}

}  // namespace calibd::ctl
