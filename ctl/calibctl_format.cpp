#include "ctl/calibctl_format.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <optional>

#include "protocol/control_protocol.h"

namespace calibd::ctl {
namespace {

using json = nlohmann::json;

// ---- Defensive access: a daemon of another version may send anything. ----

// The member `key` of `object` when `object` is an object and the member is not null.
const json* Get(const json& object, const char* key) {
  if (!object.is_object()) return nullptr;
  const auto it = object.find(key);
  if (it == object.end() || it->is_null()) return nullptr;
  return &*it;
}

const json& Member(const json& object, const char* key) {
  static const json kNull;
  const json* value = Get(object, key);
  return value == nullptr ? kNull : *value;
}

std::string Printf(const char* format, double value) {
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), format, value);
  return buffer;
}

// Any scalar as text: strings as they are, numbers and booleans as JSON writes them; "-" for
// missing, null, arrays and objects.
std::string Text(const json* value) {
  if (value == nullptr) return "-";
  if (value->is_string()) return value->get<std::string>();
  if (value->is_boolean()) return value->get<bool>() ? "yes" : "no";
  if (value->is_number()) return value->dump();
  return "-";
}
std::string Text(const json& object, const char* key) { return Text(Get(object, key)); }

// Why the last calibration failed, from a status: its "failure" {"message": ...} ("error" from
// a daemon before it was renamed: "error" is reserved in a reply). nullopt when there is none.
std::optional<std::string> FailureText(const json& status) {
  if (const json* failure = Get(status, "failure")) return Text(*failure, "message");
  if (const json* error = Get(status, "error")) return Text(error);
  return std::nullopt;
}

// A number with `format` (printf), "-" when it is not a finite number.
std::string Number(const json* value, const char* format) {
  if (value == nullptr || !value->is_number()) return "-";
  const double x = value->get<double>();
  if (!std::isfinite(x)) return "-";
  return Printf(format, x);
}
std::string Number(const json& object, const char* key, const char* format) {
  return Number(Get(object, key), format);
}

// An integer count; a float that is whole prints without decimals.
std::string Count(const json& object, const char* key) {
  const json* value = Get(object, key);
  if (value == nullptr || !value->is_number()) return "-";
  if (value->is_number_integer()) return value->dump();
  return Number(value, "%.0f");
}

bool IsTrue(const json& object, const char* key) {
  const json* value = Get(object, key);
  return value != nullptr && value->is_boolean() && value->get<bool>();
}

// A ratio as a percentage, "-" when not a number.
std::string Percent(const json& object, const char* key) {
  const json* value = Get(object, key);
  if (value == nullptr || !value->is_number()) return "-";
  const double x = value->get<double>();
  if (!std::isfinite(x)) return "-";
  return Printf("%.0f%%", std::floor(x * 100.0 + 1e-9));
}

double Fraction(const json& numerator, const json& denominator) {
  if (!numerator.is_number() || !denominator.is_number()) return NAN;
  const double d = denominator.get<double>();
  if (d <= 0) return NAN;
  return numerator.get<double>() / d;
}

// The strings of an array. An object element is a check (core/quality_gate.h GateCheck:
// verdict_reasons in a result document) and shows as its "message", else its "figure";
// anything else that is not a scalar shows as "-".
std::vector<std::string> Strings(const json& value) {
  std::vector<std::string> out;
  if (!value.is_array()) return out;
  for (const auto& item : value) {
    if (item.is_object()) {
      out.push_back(Get(item, "message") != nullptr ? Text(item, "message") : Text(item, "figure"));
    } else {
      out.push_back(Text(&item));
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

std::string RmsText(const json& object, const char* key) {
  const std::string rms = Number(object, key, "%.4f");
  return rms == "-" ? "-" : rms + " px";
}

// "RMS 0.0120 px, 15 views, verdict pass, converged, finished T" for a result summary.
std::string ResultSummary(const json& result) {
  std::string out = "RMS " + RmsText(result, "rms_px");
  if (Get(result, "views") != nullptr) {
    const json& views = Member(result, "views");
    // A summary counts views; a full document lists them.
    out += ", " + (views.is_array() ? std::to_string(views.size()) : Count(result, "views")) +
           " views";
  }
  out += ", verdict " + Text(result, "verdict");
  const auto reasons = Strings(Member(result, "verdict_reasons"));
  if (!reasons.empty()) out += " (" + Join(reasons, "; ") + ")";
  if (Get(result, "termination") != nullptr) out += ", " + Text(result, "termination");
  if (Get(result, "finished_at") != nullptr) out += ", finished " + Text(result, "finished_at");
  return out;
}

std::string CaptureBarText(const json& kept, const json& target, const json& coverage,
                           int width) {
  return ProgressBar(coverage, width) + " " + Text(kept.is_null() ? nullptr : &kept) + "/" +
         Text(target.is_null() ? nullptr : &target) + " views";
}

std::string OptimizerBarText(const json& phase, const json& iteration, const json& iterations,
                             int width) {
  std::string out = phase.is_string() ? phase.get<std::string>() + " " : "";
  const double fraction = Fraction(iteration, iterations);
  out += ProgressBar(fraction, width);
  out += " " + Text(iteration.is_null() ? nullptr : &iteration) + "/" +
         Text(iterations.is_null() ? nullptr : &iterations);
  return out;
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
      (arg == "--format" ? options->format : arg == "--out" ? options->out : options->camera_name) =
          v;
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
    *error = "one command at a time: got \"" + positional[0] + "\" and then \"" + positional[1] +
             "\"";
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
  if (!writes && (!options->format.empty() || !options->out.empty() ||
                  !options->camera_name.empty())) {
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

const json& StatusOf(const json& reply) {
  const json* status = Get(reply, "status");
  if (status != nullptr && status->is_object() && Get(reply, "state") == nullptr) return *status;
  return reply;
}

json ResultOf(const json& reply) {
  if (!reply.is_object()) return nullptr;
  if (reply.contains("result")) return reply["result"];
  json result = reply;
  result.erase("id");
  result.erase("ok");
  return result;
}

std::string FormatStatus(const json& status) {
  std::string out;
  std::string state = Text(status, "state");
  if (Get(status, "state_since") != nullptr) state += " since " + Text(status, "state_since");
  out += Line("state", state);
  if (const auto failure = FailureText(status)) out += Line("error", *failure);

  const json& camera = Member(status, "camera");
  if (!camera.is_object()) {
    out += Line("camera", "-");
  } else {
    std::string text = Text(camera, "source");
    const json* connected = Get(camera, "connected");
    text += connected == nullptr || !connected->is_boolean()
                ? ", connected -"
                : (connected->get<bool>() ? ", connected" : ", NOT CONNECTED");
    if (Get(camera, "state") != nullptr) text += " (" + Text(camera, "state") + ")";
    text += "; " + Count(camera, "frames") + " frames, " + Count(camera, "incomplete") +
            " incomplete";
    if (Get(camera, "skipped") != nullptr) text += ", " + Count(camera, "skipped") + " skipped";
    // Frames that never became images are shown only when there are some.
    for (const char* kind : {"unreadable", "invalid"}) {
      const json* n = Get(camera, kind);
      if (n != nullptr && n->is_number() && n->get<double>() > 0) {
        text += ", " + Count(camera, kind) + " " + kind;
      }
    }
    text += ", " + Number(camera, "fps", "%.2f") + " fps";
    out += Line("camera", text);
    if (Get(camera, "last_unreadable") != nullptr) {
      out += Line("  last", "unreadable " + Text(camera, "last_unreadable"));
    }
    if (Get(camera, "last_invalid") != nullptr) {
      out += Line("  last", "invalid " + Text(camera, "last_invalid"));
    }
  }

  const json& capture = Member(status, "capture");
  if (!capture.is_object()) {
    out += Line("capture", "-");
  } else {
    // "11 views kept, 10 wanted": the target is not a limit, so never "11/10".
    const std::string kept = Count(capture, "kept");
    std::string text = kept + (kept == "1" ? " view" : " views") + " kept, " +
                       Count(capture, "target") + " wanted, coverage " +
                       ProgressBar(Member(capture, "coverage"));
    if (Get(capture, "border_coverage") != nullptr) {
      text += ", border " + Percent(capture, "border_coverage");
    }
    const json* ready = Get(capture, "ready");
    text += ", ready: " + (ready != nullptr && ready->is_boolean()
                               ? std::string(ready->get<bool>() ? "yes" : "no")
                               : std::string("-"));
    out += Line("capture", text);
    const auto missing = Strings(Member(capture, "missing"));
    for (size_t i = 0; i < missing.size(); ++i) {
      out += Line(i == 0 ? "  missing" : "", missing[i]);
    }
    const json& rejected = Member(capture, "rejected");
    std::string rejections;
    if (rejected.is_object()) {
      std::vector<std::string> parts;
      for (const auto& [reason, count] : rejected.items()) {
        parts.push_back(reason + " " + Text(&count));
      }
      rejections = parts.empty() ? "none" : Join(parts, ", ");
    }
    if (Get(capture, "frames_seen") != nullptr) {
      rejections += (rejections.empty() ? "" : "; ") + Count(capture, "frames_seen") +
                    " frames seen";
    }
    if (!rejections.empty()) out += Line("  rejected", rejections);
    if (Get(capture, "error") != nullptr) out += Line("  problem", Text(capture, "error"));
    if (Get(capture, "session_save_error") != nullptr) {
      out += Line("  problem", "session not saved: " + Text(capture, "session_save_error"));
    }
  }

  const json& optimizer = Member(status, "optimizer");
  if (!optimizer.is_object()) {
    out += Line("optimizer", "-");
  } else {
    std::string text = Text(optimizer, "method") + ", phase " + Text(optimizer, "phase") + " " +
                       OptimizerBarText(nullptr, Member(optimizer, "iteration"),
                                        Member(optimizer, "iterations"), 20) +
                       ", best fitness " + Number(optimizer, "best_fitness", "%.6g");
    if (Get(optimizer, "running") != nullptr) {
      text += IsTrue(optimizer, "running") ? " (running)" : " (not running)";
    }
    out += Line("optimizer", text);
  }

  const json& result = Member(status, "result");
  out += Line("result", result.is_object() ? ResultSummary(result) : "none yet");

  const json& active = Member(status, "active");
  if (!active.is_object()) {
    out += Line("active", "none");
  } else {
    std::string text = Text(active, "id");
    if (Get(active, "activated_at") != nullptr) {
      text += ", activated " + Text(active, "activated_at");
    }
    text += ", RMS " + RmsText(active, "rms_px");
    if (Get(active, "verdict") != nullptr) text += ", verdict " + Text(active, "verdict");
    out += Line("active", text);
  }
  if (Get(status, "history") != nullptr) {
    const json& history = Member(status, "history");
    out += Line("history", (history.is_array() ? std::to_string(history.size())
                                               : Count(status, "history")) +
                               " calibrations activated (the active one included)");
  }
  return out;
}

std::string FormatResult(const json& result) {
  if (!result.is_object()) return "no calibration result yet\n";
  std::string out;
  out += Line("method", Text(result, "method"));
  std::string rms = RmsText(result, "rms_px");
  if (Get(result, "num_corners") != nullptr) {
    rms += " over " + Count(result, "num_corners") + " corners";
  }
  const json& views = Member(result, "views");
  if (views.is_array()) {
    int used = 0;
    for (const auto& v : views) used += IsTrue(v, "used") ? 1 : 0;
    rms += ", " + std::to_string(used) + "/" + std::to_string(views.size()) + " views used";
  } else if (views.is_number()) {
    rms += ", " + Count(result, "views") + " views";
  }
  out += Line("RMS", rms);
  if (Get(result, "validation") != nullptr) {
    const std::string held_out = RmsText(Member(result, "validation"), "held_out_rms_px");
    if (held_out != "-") out += Line("held-out", held_out + " (leave one view out)");
  }
  const json* usable = Get(result, "usable");
  const bool unusable = usable != nullptr && usable->is_boolean() && !usable->get<bool>();
  if (Get(result, "termination") != nullptr || unusable) {
    out += Line("end", Text(result, "termination") + (unusable ? ", NOT usable" : ""));
  }
  std::string verdict = Text(result, "verdict");
  const auto reasons = Strings(Member(result, "verdict_reasons"));
  if (!reasons.empty()) verdict += ": " + Join(reasons, "; ");
  out += Line("verdict", verdict);
  if (Get(result, "error") != nullptr) out += Line("error", Text(result, "error"));

  // The parameters: "intrinsics" by name, else the camera matrix and distortion arrays.
  json params = Member(result, "intrinsics");
  if (!params.is_object()) {
    params = json::object();
    const json& k = Member(result, "camera_matrix");
    auto at = [](const json& m, size_t r, size_t c) -> json {
      if (!m.is_array() || m.size() <= r || !m[r].is_array() || m[r].size() <= c) return nullptr;
      return m[r][c];
    };
    params["fx"] = at(k, 0, 0);
    params["skew"] = at(k, 0, 1);
    params["cx"] = at(k, 0, 2);
    params["fy"] = at(k, 1, 1);
    params["cy"] = at(k, 1, 2);
    const json& d = Member(result, "distortion");
    const char* names[] = {"k1", "k2", "p1", "p2", "k3"};
    for (size_t i = 0; i < 5; ++i) {
      params[names[i]] = d.is_array() && d.size() > i ? d[i] : json(nullptr);
    }
  }
  const json& uncertainty = Member(result, "uncertainty");
  const json& stds = Member(uncertainty, "std");
  const json& estimated = Member(uncertainty, "estimated");
  auto is_estimated = [&](const std::string& name) {
    if (!estimated.is_array()) return true;
    for (const auto& e : estimated) {
      if (e == name) return true;
    }
    return false;
  };
  for (const char* name : {"fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3"}) {
    const bool pixels = name[0] == 'f' || name[0] == 'c' || std::string(name) == "skew";
    const char* format = pixels ? "%.3f" : "%.6f";
    std::string text = Number(params, name, format);
    if (text.size() < 12) text.insert(0, 12 - text.size(), ' ');
    const bool known = text.back() != '-';
    const std::string unit = pixels ? " px" : "";
    if (Get(stds, name) != nullptr && is_estimated(name)) {
      text += " +- " + Number(stds, name, format) + unit;
    } else if (uncertainty.is_object() && !is_estimated(name)) {
      text += " (fixed)";
    } else if (pixels && known) {
      text += unit;
    }
    out += Line(std::string("  ") + name, text);
  }
  return out;
}

std::string FormatOkReply(const std::string& command, const json& reply) {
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
    const json& active = Member(reply, "active");
    const json* id = Get(reply, "id_saved");
    if (id == nullptr) id = Get(active, "id");
    if (id == nullptr) id = Get(reply, "active_id");
    text = "saved";
    if (id != nullptr) text += ": active calibration " + Text(id);
    if (Get(reply, "path") != nullptr) text += " (" + Text(reply, "path") + ")";
  } else if (command == "reset") {
    text = "session reset";
  } else if (command == "watch") {
    text = "subscribed";
  } else {
    text = "ok";
  }
  if (Get(reply, "state") != nullptr) text += " (state: " + Text(reply, "state") + ")";
  if (Get(reply, "message") != nullptr) text += ": " + Text(reply, "message");
  return text;
}

std::string FormatErrorReply(const json& reply) {
  const json& error = Member(reply, "error");
  if (error.is_object()) {
    return "calibctl: " + Text(error, "code") + ": " + Text(error, "message");
  }
  if (error.is_string()) return "calibctl: error: " + error.get<std::string>();
  std::string dump = reply.dump(-1, ' ', false, json::error_handler_t::replace);
  if (dump.size() > 200) dump = dump.substr(0, 200) + "...";
  return "calibctl: the daemon replied an error without a code: " + dump;
}

// ---- watch ----

void WatchRenderer::TakeStatus(const json& status) {
  if (!status.is_object()) return;
  if (Get(status, "state") != nullptr) state_ = Text(status, "state");
  error_ = FailureText(status).value_or("");
  const json& capture = Member(status, "capture");
  if (capture.is_object()) {
    kept_ = Member(capture, "kept");
    target_ = Member(capture, "target");
    coverage_ = Member(capture, "coverage");
  }
  const json& optimizer = Member(status, "optimizer");
  if (optimizer.is_object()) {
    phase_ = Member(optimizer, "phase");
    iteration_ = Member(optimizer, "iteration");
    iterations_ = Member(optimizer, "iterations");
    best_fitness_ = Member(optimizer, "best_fitness");
  }
}

std::string WatchRenderer::BarLine() const {
  std::string out = "capture " + CaptureBarText(kept_, target_, coverage_, 12) +
                    " | optimizer " + OptimizerBarText(phase_, iteration_, iterations_, 12);
  if (best_fitness_.is_number()) out += " best " + Number(&best_fitness_, "%.6g");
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

std::string WatchRenderer::Begin(const json& status) {
  TakeStatus(status);
  std::string text = "state " + state_;
  if (Get(status, "state_since") != nullptr) text += " since " + Text(status, "state_since");
  if (!error_.empty()) text += ": " + error_;
  std::string out = Message(text);  // before Redraw(): it changes what Message() wipes
  return out + Redraw();
}

std::string WatchRenderer::OnEvent(const json& event) {
  const std::string kind = Text(event, "event");
  std::string out;
  if (kind == "state") {
    const std::string previous =
        Get(event, "previous") != nullptr ? Text(event, "previous") : state_;
    TakeStatus(Member(event, "status"));
    if (Get(event, "state") != nullptr) state_ = Text(event, "state");
    std::string text = "state " + previous + " -> " + state_;
    if (state_ == "failed" && !error_.empty()) text += ": " + error_;
    out += Message(text);
  } else if (kind == "view") {
    if (Get(event, "kept_count") != nullptr) kept_ = Member(event, "kept_count");
    if (Get(event, "coverage") != nullptr) coverage_ = Member(event, "coverage");
    const json* kept = Get(event, "kept");
    std::string text = "view frame " + Text(event, "frame");
    if (kept != nullptr && kept->is_boolean() && kept->get<bool>()) {
      text += " kept (" + Text(event, "kept_count") + " kept, coverage " +
              Percent(event, "coverage") + ")";
    } else {
      text += " rejected: " + Text(event, "reason");
    }
    out += Message(text);
  } else if (kind == "progress") {
    if (Get(event, "phase") != nullptr) phase_ = Member(event, "phase");
    if (Get(event, "iteration") != nullptr) iteration_ = Member(event, "iteration");
    if (Get(event, "iterations") != nullptr) iterations_ = Member(event, "iterations");
    if (Get(event, "best_fitness") != nullptr) best_fitness_ = Member(event, "best_fitness");
  } else if (kind == "result") {
    out += Message("result " + ResultSummary(Member(event, "result")));
  } else {
    json rest = event.is_object() ? event : json::object();
    rest.erase("event");
    out += Message((kind == "-" ? std::string("event") : kind) + " " +
                   rest.dump(-1, ' ', false, json::error_handler_t::replace));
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

}  // namespace calibd::ctl
