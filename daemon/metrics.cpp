#include "daemon/metrics.h"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <map>
#include <utility>
#include <vector>

#include "core/verification.h"
#include "daemon/service_status.h"

namespace calibd {
namespace {

using Labels = std::vector<std::pair<std::string, std::string>>;

// A float as the format reads it (Go's ParseFloat): the shortest text that reads back as the
// same double, and NaN, +Inf, -Inf.
std::string FormatValue(double v) {
  if (std::isnan(v)) return "NaN";
  if (std::isinf(v)) return v > 0 ? "+Inf" : "-Inf";
  char buf[64];
  const auto [end, ec] = std::to_chars(buf, buf + sizeof buf, v);
  return ec == std::errc() ? std::string(buf, end) : "NaN";
}

// HELP text: backslash and line feed escaped (a double quote is allowed as it is).
std::string EscapeHelp(std::string_view text) {
  std::string out;
  for (const char c : text) {
    if (c == '\\') {
      out += "\\\\";
    } else if (c == '\n') {
      out += "\\n";
    } else {
      out += c;
    }
  }
  return out;
}

// One metric family: its samples are collected, and the family is written (HELP, TYPE, the
// samples, together as the format requires) only when it has one.
class Family {
 public:
  Family(std::string name, const char* type, const char* help)
      : name_(std::move(name)), type_(type), help_(help) {}

  // A sample of the family itself, or with a suffix (a summary's "_sum", "_count").
  void Add(double value, const Labels& labels = {}, const char* suffix = "") {
    Add(FormatValue(value), labels, suffix);
  }
  void AddCount(uint64_t value, const Labels& labels = {}, const char* suffix = "") {
    Add(std::to_string(value), labels, suffix);
  }

  void WriteTo(std::string* out) const {
    if (samples_.empty()) return;
    *out += "# HELP " + name_ + " " + EscapeHelp(help_) + "\n";
    *out += "# TYPE " + name_ + " " + type_ + "\n";
    *out += samples_;
  }

 private:
  void Add(const std::string& value, const Labels& labels, const char* suffix) {
    samples_ += name_ + suffix;
    if (!labels.empty()) {
      samples_ += "{";
      for (size_t i = 0; i < labels.size(); ++i) {
        if (i > 0) samples_ += ",";
        samples_ += labels[i].first + "=\"" + EscapeLabelValue(labels[i].second) + "\"";
      }
      samples_ += "}";
    }
    samples_ += " " + value + "\n";
  }

  std::string name_;
  const char* type_;
  const char* help_;
  std::string samples_;
};

// A family of 0/1 gauges, one per possible value of `label` (a state set): 1 for `current`.
// A current value that is not among `values` (a newer peer's) gets its own 1.
void StateSet(std::string* out, const char* name, const char* help, const char* label,
              const std::vector<std::string>& values, const std::string& current) {
  Family f(name, "gauge", help);
  bool found = false;
  for (const std::string& v : values) {
    f.Add(v == current ? 1.0 : 0.0, {{label, v}});
    found = found || v == current;
  }
  if (!found) f.Add(1.0, {{label, current}});
  f.WriteTo(out);
}

// A counter family with one sample per entry of `counts`, labelled `label`.
void CounterMap(std::string* out, const char* name, const char* help, const char* label,
                const std::optional<std::map<std::string, uint64_t>>& counts) {
  if (!counts) return;
  Family f(name, "counter", help);
  for (const auto& [key, count] : *counts) f.AddCount(count, {{label, key}});
  f.WriteTo(out);
}

template <typename T>
void Gauge(std::string* out, const char* name, const char* help, const std::optional<T>& value) {
  if (!value) return;
  Family f(name, "gauge", help);
  f.Add(static_cast<double>(*value));
  f.WriteTo(out);
}

void Counter(std::string* out, const char* name, const char* help,
             const std::optional<uint64_t>& value) {
  if (!value) return;
  Family f(name, "counter", help);
  f.AddCount(*value);
  f.WriteTo(out);
}

std::optional<double> OneIf(const std::optional<bool>& b) {
  if (!b) return std::nullopt;
  return *b ? 1.0 : 0.0;
}

}  // namespace

std::string EscapeLabelValue(std::string_view value) {
  std::string out;
  out.reserve(value.size());
  for (const char c : value) {
    if (c == '\\') {
      out += "\\\\";
    } else if (c == '"') {
      out += "\\\"";
    } else if (c == '\n') {
      out += "\\n";
    } else {
      out += c;
    }
  }
  return out;
}

std::optional<double> UnixSecondsOfIso(const std::string& text) {
  int year = 0, month = 0, day = 0, hour = 0, minute = 0, second = 0, consumed = 0;
  if (std::sscanf(text.c_str(), "%4d-%2d-%2dT%2d:%2d:%2d%n", &year, &month, &day, &hour, &minute,
                  &second, &consumed) != 6 ||
      consumed != 19) {
    return std::nullopt;
  }
  if (year < 1970 || month < 1 || month > 12 || day < 1 || day > 31 || hour < 0 || hour > 23 ||
      minute < 0 || minute > 59 || second < 0 || second > 60) {
    return std::nullopt;
  }
  double fraction = 0.0;
  size_t at = 19;
  if (at < text.size() && text[at] == '.') {
    double scale = 0.1;
    ++at;
    const size_t digits_from = at;
    while (at < text.size() && text[at] >= '0' && text[at] <= '9') {
      fraction += (text[at] - '0') * scale;
      scale /= 10.0;
      ++at;
    }
    if (at == digits_from) return std::nullopt;
  }
  if (at + 1 != text.size() || text[at] != 'Z') return std::nullopt;
  std::tm tm{};
  tm.tm_year = year - 1900;
  tm.tm_mon = month - 1;
  tm.tm_mday = day;
  tm.tm_hour = hour;
  tm.tm_min = minute;
  tm.tm_sec = second;
  const time_t t = ::timegm(&tm);
  return static_cast<double>(t) + fraction;
}

std::string PrometheusExposition(const protocol::Status& s, const MetricsContext& context) {
  std::string out;
  {
    Family f("calibd_info", "gauge", "The daemon's version and frame source; always 1.");
    Labels labels = {{"version", context.version}};
    if (s.camera && s.camera->source) labels.emplace_back("source", *s.camera->source);
    f.Add(1.0, labels);
    f.WriteTo(&out);
  }
  if (s.state) {
    std::vector<std::string> states;
    for (ServiceState st :
         {ServiceState::kIdle, ServiceState::kCapturing, ServiceState::kCalibrating,
          ServiceState::kDone, ServiceState::kFailed, ServiceState::kVerifying}) {
      states.push_back(ServiceStateName(st));
    }
    StateSet(&out, "calibd_state", "The service's state: 1 for the current one.", "state", states,
             *s.state);
  }

  if (const auto& c = s.camera) {
    Gauge(&out, "calibd_camera_connected", "1 while the camera streams, else 0.",
          OneIf(c->connected));
    Counter(&out, "calibd_camera_frames_received_total", "Frames received from the camera.",
            c->frames);
    Counter(&out, "calibd_camera_frames_incomplete_total",
            "Frames the camera delivered incomplete.", c->incomplete);
    Counter(&out, "calibd_camera_frames_skipped_total",
            "Frames dropped because the processing of an earlier one was not done.", c->skipped);
    Counter(&out, "calibd_camera_frames_unreadable_total",
            "Frames that could not be read or decoded.", c->unreadable);
    Counter(&out, "calibd_camera_frames_invalid_total",
            "Frames refused before detection (empty, too large, of a contradictory type).",
            c->invalid);
    Counter(&out, "calibd_camera_buffer_underruns_total", "The camera stream's buffer underruns.",
            c->underruns);
    Gauge(&out, "calibd_camera_frames_per_second", "The frames' arrival rate, smoothed.", c->fps);
    if (const auto& l = c->latency) {
      Family f("calibd_frame_processing_seconds", "summary",
               "Time from a frame's arrival to the end of its processing; quantiles over the "
               "latest 300 frames (1: their maximum), sum and count since the start.");
      if (l->p50_ms) f.Add(*l->p50_ms / 1000.0, {{"quantile", "0.5"}});
      if (l->p99_ms) f.Add(*l->p99_ms / 1000.0, {{"quantile", "0.99"}});
      if (l->max_ms) f.Add(*l->max_ms / 1000.0, {{"quantile", "1"}});
      if (l->total_ms) f.Add(*l->total_ms / 1000.0, {}, "_sum");
      if (l->frames) f.AddCount(*l->frames, {}, "_count");
      f.WriteTo(&out);
    }
  }

  const std::optional<protocol::Counters>& n = s.counters;
  if (n) {
    Counter(&out, "calibd_capture_views_kept_total",
            "Views the capture kept, every session since the daemon started.", n->views_kept);
    CounterMap(&out, "calibd_capture_views_rejected_total",
               "Frames the capture rejected as views, by reason, since the daemon started.",
               "reason", n->views_rejected);
  }
  if (const auto& c = s.capture) {
    Gauge(&out, "calibd_capture_session_views_kept", "Views kept in the current capture session.",
          c->kept);
    Gauge(&out, "calibd_capture_session_views_target",
          "Views the capture session wants (capture.min_views).", c->target);
    Gauge(&out, "calibd_capture_coverage_ratio",
          "Fraction of the image's cells the session's views cover.", c->coverage);
    Gauge(&out, "calibd_capture_ready", "1 when the session has enough views to calibrate well.",
          OneIf(c->ready));
  }
  if (n) {
    CounterMap(&out, "calibd_calibrations_total",
               "Calibrations that ended since the daemon started, by outcome: pass or fail "
               "(the quality gate's verdict), failed (no usable result), cancelled.",
               "outcome", n->calibrations);
    Counter(&out, "calibd_activations_total",
            "Calibrations activated by save since the daemon started.", n->activations);
  }
  if (s.optimizer) {
    Gauge(&out, "calibd_optimizer_running", "1 while a calibration runs, else 0.",
          OneIf(s.optimizer->running));
  }
  Gauge(&out, "calibd_history_calibrations", "Calibrations kept in the history.", s.history);
  if (const auto& a = s.active) {
    if (const auto at = a->activated_at ? UnixSecondsOfIso(*a->activated_at) : std::nullopt) {
      const double now_s = std::chrono::duration<double>(context.now.time_since_epoch()).count();
      Gauge(&out, "calibd_active_calibration_age_seconds",
            "Time since the active calibration was activated.", std::optional(now_s - *at));
    }
    Gauge(&out, "calibd_active_calibration_rms_pixels",
          "The active calibration's reprojection RMS.", a->rms_px);
  }
  if (n) {
    CounterMap(&out, "calibd_verifications_total",
               "Verifications that ended since the daemon started, by verdict (undecided: it "
               "could not decide).",
               "verdict", n->verifications);
  }
  if (const auto& v = s.verification) {
    std::vector<std::string> verdicts;
    for (const auto& [verdict, name] : kVerdictNames) verdicts.emplace_back(name);
    verdicts.emplace_back(kUndecidedVerification);
    StateSet(&out, "calibd_verification_verdict",
             "The last verification's verdict: 1 for it (undecided: it could not decide).",
             "verdict", verdicts, v->verdict.value_or(kUndecidedVerification));
    Gauge(&out, "calibd_verification_residual_ratio",
          "The last verification's residuals over their prediction (about 1 when nothing "
          "changed).",
          v->residual_ratio);
    if (const auto at = v->verified_at ? UnixSecondsOfIso(*v->verified_at) : std::nullopt) {
      Gauge(&out, "calibd_verification_timestamp_seconds",
            "When the last verification ended, Unix time.", at);
    }
  }
  if (const auto& q = s.mqtt) {
    Gauge(&out, "calibd_mqtt_connected", "1 while connected to the MQTT broker, else 0.",
          OneIf(q->connected));
    Counter(&out, "calibd_mqtt_connects_total", "Connections made to the MQTT broker.",
            q->connects);
    Counter(&out, "calibd_mqtt_messages_published_total", "Messages handed to the MQTT broker.",
            q->published);
    Counter(&out, "calibd_mqtt_statuses_dropped_total",
            "Periodic statuses replaced by a newer one before they were sent.", q->status_dropped);
    Counter(&out, "calibd_mqtt_events_dropped_total",
            "Events dropped because the MQTT queue was full.", q->events_dropped);
    Gauge(&out, "calibd_mqtt_queued_messages", "Messages waiting for the MQTT broker.", q->queued);
    Counter(&out, "calibd_mqtt_commands_total", "Command messages received over MQTT.",
            q->commands);
  }
  return out;
}

}  // namespace calibd
