// Prometheus metrics (GET /metrics on the HTTP server, issue 15): the typed status as the text
// exposition format 0.0.4, for a plant's Prometheus to scrape. A pure function of the status
// and the clock, so every metric can be tested from a hand-made status
// (tests/daemon/metrics_test.cpp, which also runs `promtool check metrics` on it).
//
// Conventions (prometheus.io/docs/practices/naming): every name starts with `calibd_`,
// counters end in `_total`, values are in base units (seconds, not ms; ratios as fractions),
// each family has its HELP and TYPE line. Counters come from status.counters (totals since
// the daemon started: they never go down while it runs) and the camera's frame counts; a
// label value is escaped as the format says (backslash, double quote, newline). A state is
// a state set: one gauge per possible value, 1 for the current one and 0 for the others, so a
// query needs no knowledge of which values exist. A family whose input the status does not
// carry (no active calibration, no verification yet, no frame processed yet) is left out
// rather than written as 0, which would be a value.
//
// The metrics (README "Prometheus metrics" has the table):
//   calibd_info{version, source}                   gauge, always 1
//   calibd_state{state}                            gauge, state set of the service's states
//   calibd_camera_connected                        gauge 0/1
//   calibd_camera_frames_received_total            counter (camera.frames)
//   calibd_camera_frames_incomplete_total          counter
//   calibd_camera_frames_skipped_total             counter: dropped because processing lagged
//   calibd_camera_frames_unreadable_total          counter
//   calibd_camera_frames_invalid_total             counter
//   calibd_camera_buffer_underruns_total           counter
//   calibd_camera_frames_per_second                gauge (camera.fps)
//   calibd_frame_processing_seconds{quantile}      summary over the latest 300 frames:
//                                                  quantiles 0.5, 0.99 and 1 (the maximum);
//                                                  _sum and _count since the start
//   calibd_capture_views_kept_total                counter (counters.views_kept)
//   calibd_capture_views_rejected_total{reason}    counter (counters.views_rejected)
//   calibd_capture_session_views_kept              gauge: the current session's (capture.kept)
//   calibd_capture_session_views_target            gauge (capture.target)
//   calibd_capture_coverage_ratio                  gauge in [0, 1] (capture.coverage)
//   calibd_capture_ready                           gauge 0/1
//   calibd_calibrations_total{outcome}             counter: pass, fail, failed, cancelled
//   calibd_activations_total                       counter
//   calibd_optimizer_running                       gauge 0/1
//   calibd_history_calibrations                    gauge: calibrations kept in the history
//   calibd_active_calibration_age_seconds          gauge: now - active.activated_at
//   calibd_active_calibration_rms_pixels           gauge: its reprojection RMS
//   calibd_verifications_total{verdict}            counter: ok, degraded, drifted, undecided
//   calibd_verification_verdict{verdict}           gauge, state set of the last verification's
//   calibd_verification_residual_ratio             gauge: the last one's residuals over their
//                                                  prediction (about 1 when nothing changed)
//   calibd_verification_timestamp_seconds          gauge: when it ran, Unix time
//   calibd_mqtt_connected                          gauge 0/1 (when the daemon runs MQTT)
//   calibd_mqtt_connects_total, _messages_published_total, _statuses_dropped_total,
//   _events_dropped_total, _commands_total         counters (status.mqtt)
//   calibd_mqtt_queued_messages                    gauge
#pragma once

#include <chrono>
#include <optional>
#include <string>
#include <string_view>

#include "protocol/status.h"

namespace calibd {

// The Content-Type of the exposition (text format 0.0.4).
inline constexpr char kPrometheusContentType[] = "text/plain; version=0.0.4; charset=utf-8";

struct MetricsContext {
  // The time the ages are computed against (calibd_active_calibration_age_seconds).
  std::chrono::system_clock::time_point now = std::chrono::system_clock::now();
  // calibd_info's version label (the daemon's CALIBD_VERSION).
  std::string version;
};

// The exposition of `status`: HELP, TYPE and samples of every metric above whose input the
// status carries, each line ending in "\n".
std::string PrometheusExposition(const protocol::Status& status, const MetricsContext& context);

// A label value as the format writes it between double quotes: backslash, double quote and
// line feed escaped ("a\"b" for a"b).
std::string EscapeLabelValue(std::string_view value);

// The Unix time of the status's timestamps ("2026-12-13T18:15:00.123Z": UTC, ISO 8601, the
// milliseconds optional), s; nullopt for anything else ("" included).
std::optional<double> UnixSecondsOfIso(const std::string& text);

}  // namespace calibd
