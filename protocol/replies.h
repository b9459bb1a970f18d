// Typed, lenient views of the replies a client reads (besides the status, protocol/status.h):
// the error reply, the replies of the mutating commands, get_active's history, and the fields
// of a calibration document (calibd.calibration/1) that `calibctl result` shows.
//
// These are views for readers: from_json only, with the reading rules of protocol/status.h
// (a member that is missing, null or of another type is unset; nothing throws; unknown keys
// are ignored). The calibration document itself has its codec in core
// (core/calibration_document.h), which a client of the protocol does not link: the view reads
// only what is shown, and a reply's document is otherwise passed on as the JSON it came as.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "protocol/status.h"

namespace calibd::protocol {

// True when `reply` is an object whose "ok" is true.
bool IsOkReply(const nlohmann::json& reply);

// {"ok": false, "error": {"code": "<code>", "message": "..."}} (protocol/control_protocol.h).
struct ErrorDetail {
  std::optional<std::string> code;  // the ControlErrorCode's name
  std::optional<std::string> message;
};
struct ErrorReplyView {
  std::optional<ErrorDetail> error;       // when "error" is an object
  std::optional<std::string> error_text;  // when "error" is a string (another daemon version)
};
void from_json(const nlohmann::json& j, ErrorDetail& v);
void from_json(const nlohmann::json& j, ErrorReplyView& v);

// The successful reply of a command other than status, get_result and get_active:
//   start_capture, stop_capture, calibrate, cancel, reset:  state
//   verify:  state ("verifying"), views (fresh views to show)
//   save:    active {id, activated_at, rms_px}, history (calibrations in it)
// `message`, `id_saved`, `active_id` and `path` are read from daemons of other versions
// (today's sends none of them).
struct CommandReply {
  std::optional<std::string> state;
  std::optional<int> views;
  std::optional<ActiveSummary> active;
  std::optional<int> history;
  std::optional<std::string> message;
  std::optional<std::string> id_saved;
  std::optional<std::string> active_id;
  std::optional<std::string> path;
};
void from_json(const nlohmann::json& j, CommandReply& v);

// One entry of get_active's "history", newest first.
struct HistoryEntry {
  std::optional<std::string> id;
  std::optional<std::string> activated_at;  // UTC, ISO 8601
  std::optional<double> rms_px;             // null in the reply when the index has none
  std::optional<std::string> verdict;
  std::optional<bool> active;  // the active calibration
};
void from_json(const nlohmann::json& j, HistoryEntry& v);

// get_active's reply: {"result": document, "history": [...], "folder": "...",
// "verification_trend": [VerificationSummary, ...] (the latest 100, oldest first)}.
struct ActiveReply {
  nlohmann::json document;                  // "result" as sent: the document (null if absent)
  std::optional<std::string> id;            // the document's "id"
  std::optional<std::string> activated_at;  // the document's "activated_at"
  std::optional<std::vector<HistoryEntry>> history;  // entries that are not objects left out
  std::optional<std::string> folder;  // the calibration's folder in the state directory
};
void from_json(const nlohmann::json& j, ActiveReply& v);

// The fields of a calibration document (core: calibd.calibration/1) that calibctl shows.
struct DocumentViewUse {
  std::optional<bool> used;  // the view was used (not rejected as an outlier)
};
struct DocumentUncertainty {
  std::optional<Intrinsics> std;  // one standard deviation per parameter, its unit
  std::optional<std::vector<std::string>> estimated;  // the parameters estimated (not fixed)
};
struct CalibrationView {
  std::optional<std::string> method;
  // The lens model ("model": a document of the opencv5 model has none, a summary always) and,
  // when it was chosen, why (a document's model_selection.reason, a summary's model_reason).
  std::optional<std::string> model;
  std::optional<std::string> model_reason;
  std::optional<double> rms_px;
  std::optional<int64_t> num_corners;
  std::optional<std::vector<DocumentViewUse>> views;  // a document lists its views...
  std::optional<int64_t> view_count;                  // ...a summary counts them ("views")
  std::optional<double> held_out_rms_px;              // validation.held_out_rms_px
  std::optional<bool> usable;
  std::optional<std::string> termination;
  std::optional<std::string> verdict;
  std::optional<std::vector<VerdictReason>> verdict_reasons;
  std::optional<std::string> error;
  std::optional<Intrinsics> intrinsics;  // "intrinsics", by name
  // The same as a 3x3 camera matrix and a distortion array, element by element (an element
  // that is missing or not a number is unset).
  std::vector<std::vector<std::optional<double>>> camera_matrix;
  std::vector<std::optional<double>> distortion;
  std::optional<DocumentUncertainty> uncertainty;
};
void from_json(const nlohmann::json& j, DocumentViewUse& v);
void from_json(const nlohmann::json& j, DocumentUncertainty& v);
void from_json(const nlohmann::json& j, CalibrationView& v);

// The calibration document of a get_result or get_active reply: its "result" member when it
// has one (possibly null: no result), else the reply without "id" and "ok" (a reply whose
// data is the document). null when `reply` is not an object.
nlohmann::json ResultDocumentOf(const nlohmann::json& reply);

}  // namespace calibd::protocol
