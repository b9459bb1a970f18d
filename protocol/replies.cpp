#include "protocol/replies.h"

#include "protocol/json_fields.h"

namespace calibd::protocol {

using detail::As;
using detail::Find;
using detail::Read;
using detail::ReadList;
using nlohmann::json;

bool IsOkReply(const json& reply) {
  const json* ok = Find(reply, "ok");
  return ok != nullptr && ok->is_boolean() && ok->get<bool>();
}

void from_json(const json& j, ErrorDetail& v) {
  v = {};
  Read(j, "code", v.code);
  Read(j, "message", v.message);
}

void from_json(const json& j, ErrorReplyView& v) {
  v = {};
  Read(j, "error", v.error);
  if (!v.error) Read(j, "error", v.error_text);
}

void from_json(const json& j, CommandReply& v) {
  v = {};
  Read(j, "state", v.state);
  Read(j, "views", v.views);
  Read(j, "active", v.active);
  Read(j, "history", v.history);
  Read(j, "message", v.message);
  Read(j, "id_saved", v.id_saved);
  Read(j, "active_id", v.active_id);
  Read(j, "path", v.path);
}

void from_json(const json& j, HistoryEntry& v) {
  v = {};
  Read(j, "id", v.id);
  Read(j, "activated_at", v.activated_at);
  Read(j, "rms_px", v.rms_px);
  Read(j, "verdict", v.verdict);
  Read(j, "active", v.active);
}

void from_json(const json& j, ActiveReply& v) {
  v = {};
  if (j.is_object()) {
    if (const auto it = j.find("result"); it != j.end()) v.document = *it;
  }
  if (const json* document = Find(j, "result")) {
    Read(*document, "id", v.id);
    Read(*document, "activated_at", v.activated_at);
  }
  ReadList(j, "history", v.history);
  Read(j, "folder", v.folder);
}

void from_json(const json& j, DocumentViewUse& v) {
  v = {};
  Read(j, "used", v.used);
}

void from_json(const json& j, DocumentUncertainty& v) {
  v = {};
  Read(j, "std", v.std);
  ReadList(j, "estimated", v.estimated);
}

void from_json(const json& j, CalibrationView& v) {
  v = {};
  Read(j, "method", v.method);
  Read(j, "model", v.model);
  Read(j, "model_reason", v.model_reason);
  if (const json* selection = Find(j, "model_selection"); selection && selection->is_object()) {
    Read(*selection, "reason", v.model_reason);
  }
  Read(j, "rms_px", v.rms_px);
  Read(j, "num_corners", v.num_corners);
  if (const json* views = Find(j, "views"); views && views->is_array()) {
    // Every element counts as a view; one that is not an object is a view not used.
    v.views.emplace();
    for (const json& view : *views)
      v.views->push_back(As<DocumentViewUse>(view).value_or(DocumentViewUse{}));
  } else {
    Read(j, "views", v.view_count);
  }
  if (const json* validation = Find(j, "validation")) {
    Read(*validation, "held_out_rms_px", v.held_out_rms_px);
  }
  Read(j, "usable", v.usable);
  Read(j, "termination", v.termination);
  Read(j, "verdict", v.verdict);
  if (const json* reasons = Find(j, "verdict_reasons"); reasons && reasons->is_array()) {
    v.verdict_reasons.emplace();
    for (const json& r : *reasons) {
      if (r.is_string() || r.is_object()) v.verdict_reasons->push_back(r.get<VerdictReason>());
    }
  }
  Read(j, "error", v.error);
  Read(j, "intrinsics", v.intrinsics);
  if (const json* k = Find(j, "camera_matrix"); k && k->is_array()) {
    for (const json& row : *k) {
      std::vector<std::optional<double>> values;
      if (row.is_array()) {
        for (const json& x : row) values.push_back(As<double>(x));
      }
      v.camera_matrix.push_back(std::move(values));
    }
  }
  if (const json* d = Find(j, "distortion"); d && d->is_array()) {
    for (const json& x : *d) v.distortion.push_back(As<double>(x));
  }
  Read(j, "uncertainty", v.uncertainty);
}

json ResultDocumentOf(const json& reply) {
  if (!reply.is_object()) return nullptr;
  if (const auto it = reply.find("result"); it != reply.end()) return *it;
  json document = reply;
  document.erase("id");
  document.erase("ok");
  return document;
}

}  // namespace calibd::protocol
