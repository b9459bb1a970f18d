// The capture session document, "calibd.capture_session/1": CaptureScheduler::SessionToJson()
// and FromSessionJson() (core/capture_scheduler.h says what they keep and refuse).
#include <limits>
#include <sstream>

#include "core/calibration_document.h"
#include "core/capture_scheduler.h"
#include "core/internal/charuco_names.h"
#include "core/internal/option_checks.h"

namespace calibd {
namespace {

constexpr const char* kSessionSchema = "calibd.capture_session/1";

}  // namespace

nlohmann::json CaptureScheduler::SessionToJson() const {
  nlohmann::json views = nlohmann::json::array();
  for (const auto& v : kept_) {
    nlohmann::json corners = nlohmann::json::array();
    for (const auto& c : v.corners_px) corners.push_back({c.x(), c.y()});
    nlohmann::json view = {{"frame_id", v.frame_id},
                           {"timestamp_s", v.timestamp_s},
                           {"image", v.image},
                           {"corners_px", corners},
                           {"num_frames_averaged", v.num_frames_averaged},
                           {"averaged_frame_ids", v.averaged_frame_ids},
                           {"sharpness_per_px", v.sharpness_per_px},
                           {"motion_px_per_frame", v.motion_px_per_frame},
                           {"descriptor", v.descriptor},
                           {"reason", v.reason}};
    if (!v.corner_ids.empty()) view["corner_ids"] = v.corner_ids;
    views.push_back(std::move(view));
  }
  nlohmann::json rejected;
  for (const auto& [r, name] : kRejectReasonNames) {
    if (r != RejectReason::kNone) rejected[name] = rejected_.at(r);
  }
  nlohmann::json j = {{"schema", kSessionSchema}, {"board", board_}, {"image_size", image_size_},
                      {"options", options_},      {"views", views},  {"frames_seen", frames_seen_},
                      {"rejected", rejected}};
  if (charuco_) {
    j["charuco"] = *charuco_;
    j["min_corners"] = min_corners_;
  }
  return j;
}

namespace {

// Strict readers for the session document: each checks the JSON type (and range) before it
// converts, so a hostile file is an error naming the field, never a throw or an
// out-of-range conversion (nlohmann's get<int>() of 1e300 is undefined behaviour).
struct SessionFieldError {
  std::string message;
};

// Bounds of a session's board and image: the calibration document's board bound, and an
// image side far beyond any sensor (the coverage arithmetic stays exact in int).
constexpr int64_t kMaxSessionBoardSide = kMaxBoardSideCorners;
constexpr int64_t kMaxSessionImageSide = 100000;

[[noreturn]] void SessionFail(const std::string& field, const std::string& what) {
  throw SessionFieldError{field + ": " + what};
}

const nlohmann::json& SessionRequire(const nlohmann::json& parent, const std::string& path,
                                     const char* key) {
  const std::string field = path.empty() ? key : path + "." + key;
  if (!parent.is_object()) SessionFail(path, "expected an object, got " + JsonForMessage(parent));
  if (!parent.contains(key)) SessionFail(field, "missing");
  return parent[key];
}

int64_t SessionInteger(const nlohmann::json& v, const std::string& field, int64_t lo, int64_t hi) {
  if (!v.is_number_integer()) SessionFail(field, "expected an integer, got " + JsonForMessage(v));
  if (v.is_number_unsigned() ? v.get<uint64_t>() > static_cast<uint64_t>(hi)
                             : v.get<int64_t>() < lo || v.get<int64_t>() > hi) {
    SessionFail(field, JsonForMessage(v) + ": must be in [" + std::to_string(lo) + ", " +
                           std::to_string(hi) + "]");
  }
  return v.get<int64_t>();
}

uint64_t SessionFrameId(const nlohmann::json& v, const std::string& field) {
  if (!v.is_number_integer() || (!v.is_number_unsigned() && v.get<int64_t>() < 0)) {
    SessionFail(field, "expected an integer >= 0, got " + JsonForMessage(v));
  }
  return v.get<uint64_t>();
}

double SessionNumber(const nlohmann::json& v, const std::string& field) {
  if (!v.is_number()) SessionFail(field, "expected a number, got " + JsonForMessage(v));
  const double d = v.get<double>();
  if (!std::isfinite(d)) SessionFail(field, "must be finite");
  return d;
}

std::string SessionString(const nlohmann::json& v, const std::string& field) {
  if (!v.is_string()) SessionFail(field, "expected a string, got " + JsonForMessage(v));
  return v.get<std::string>();
}

// The scheduler's options as saved: every key the options serialise, each of its default's
// JSON type (integers as integers, within int), nothing else.
CaptureSchedulerOptions SessionOptions(const nlohmann::json& v) {
  if (!v.is_object()) SessionFail("options", "expected an object, got " + JsonForMessage(v));
  const nlohmann::json defaults = CaptureSchedulerOptions();
  for (const auto& [key, value] : v.items()) {
    if (!defaults.contains(key)) SessionFail("options." + EscapeForMessage(key), "unknown key");
  }
  nlohmann::json merged = defaults;
  for (const auto& [key, d] : defaults.items()) {
    const std::string field = "options." + key;
    if (!v.contains(key)) SessionFail(field, "missing");
    const nlohmann::json& value = v[key];
    if (d.is_boolean()) {
      if (!value.is_boolean())
        SessionFail(field, "expected true or false, got " + JsonForMessage(value));
    } else if (d.is_number_integer()) {
      SessionInteger(value, field, std::numeric_limits<int>::min(),
                     std::numeric_limits<int>::max());
    } else if (d.is_number()) {
      SessionNumber(value, field);
    } else if (value.type() != d.type()) {
      SessionFail(field,
                  std::string("expected a ") + d.type_name() + ", got " + JsonForMessage(value));
    }
    merged[key] = value;
  }
  return merged.get<CaptureSchedulerOptions>();
}

// The ChArUco definition: every field of its type, a dictionary OpenCV 4.6 has, a layout it
// knows, valid, and the chessboard equivalent of the session's board.
CharucoBoardSpec SessionCharuco(const nlohmann::json& v, const BoardSpec& board) {
  if (!v.is_object()) SessionFail("charuco", "expected an object, got " + JsonForMessage(v));
  CharucoBoardSpec c;
  c.squares_x = static_cast<int>(
      SessionInteger(SessionRequire(v, "charuco", "squares_x"), "charuco.squares_x", 3, 100));
  c.squares_y = static_cast<int>(
      SessionInteger(SessionRequire(v, "charuco", "squares_y"), "charuco.squares_y", 3, 100));
  c.square_mm = SessionNumber(SessionRequire(v, "charuco", "square_mm"), "charuco.square_mm");
  c.marker_mm = SessionNumber(SessionRequire(v, "charuco", "marker_mm"), "charuco.marker_mm");
  c.dictionary = SessionString(SessionRequire(v, "charuco", "dictionary"), "charuco.dictionary");
  c.layout = SessionString(SessionRequire(v, "charuco", "layout"), "charuco.layout");
  if (std::string field, message; !internal::CharucoNamesAreKnown(c, &field, &message)) {
    SessionFail("charuco." + field, message);
  }
  if (const auto e = c.Validate(); !e.empty()) SessionFail("charuco", e.front());
  const BoardSpec equivalent = c.ChessboardEquivalent();
  if (equivalent.cols != board.cols || equivalent.rows != board.rows ||
      equivalent.square_mm != board.square_mm) {
    SessionFail("charuco", "its chessboard equivalent (" + std::to_string(equivalent.cols) + "x" +
                               std::to_string(equivalent.rows) +
                               " corners) is not the session's board");
  }
  return c;
}

// A view's corner ids: one per corner, each in [0, num_corners), increasing.
std::vector<int> SessionCornerIds(const nlohmann::json& v, const std::string& field,
                                  size_t num_points, int num_corners) {
  if (!v.is_array()) SessionFail(field, "expected an array, got " + JsonForMessage(v));
  if (v.size() != num_points) {
    SessionFail(field,
                std::to_string(v.size()) + " ids for " + std::to_string(num_points) + " corners");
  }
  std::vector<int> ids;
  ids.reserve(v.size());
  for (size_t k = 0; k < v.size(); ++k) {
    const std::string item = field + "[" + std::to_string(k) + "]";
    const int id = static_cast<int>(SessionInteger(v[k], item, 0, num_corners - 1));
    if (!ids.empty() && id <= ids.back()) {
      SessionFail(item, std::to_string(id) + ": ids must increase (a corner once), after " +
                            std::to_string(ids.back()));
    }
    ids.push_back(id);
  }
  return ids;
}

}  // namespace

std::optional<CaptureScheduler> CaptureScheduler::FromSessionJson(const nlohmann::json& j,
                                                                  std::string* error) {
  auto fail = [&](const std::string& what) -> std::optional<CaptureScheduler> {
    if (error) *error = "capture session: " + what;
    return std::nullopt;
  };
  try {
    if (!j.is_object()) return fail("expected a JSON object, got " + JsonForMessage(j));
    const nlohmann::json& schema = SessionRequire(j, "", "schema");
    if (schema != kSessionSchema) {
      return fail(std::string("schema: must be \"") + kSessionSchema + "\", got " +
                  JsonForMessage(schema));
    }
    const nlohmann::json& jb = SessionRequire(j, "", "board");
    BoardSpec board;
    board.cols = static_cast<int>(
        SessionInteger(SessionRequire(jb, "board", "cols"), "board.cols", 3, kMaxSessionBoardSide));
    board.rows = static_cast<int>(
        SessionInteger(SessionRequire(jb, "board", "rows"), "board.rows", 3, kMaxSessionBoardSide));
    board.square_mm = SessionNumber(SessionRequire(jb, "board", "square_mm"), "board.square_mm");
    const auto board_errors = board.Validate();
    if (!board_errors.empty()) return fail("board: " + board_errors.front());
    const nlohmann::json& js = SessionRequire(j, "", "image_size");
    ImageSize size;
    size.width = static_cast<int>(SessionInteger(SessionRequire(js, "image_size", "width"),
                                                 "image_size.width", 1, kMaxSessionImageSide));
    size.height = static_cast<int>(SessionInteger(SessionRequire(js, "image_size", "height"),
                                                  "image_size.height", 1, kMaxSessionImageSide));
    const CaptureSchedulerOptions options = SessionOptions(SessionRequire(j, "", "options"));
    const auto option_errors = options.Validate();
    if (!option_errors.empty()) return fail("options: " + option_errors.front());
    std::optional<CaptureScheduler> made;
    if (j.contains("charuco")) {
      const CharucoBoardSpec charuco = SessionCharuco(j["charuco"], board);
      const int min_corners = static_cast<int>(SessionInteger(
          SessionRequire(j, "", "min_corners"), "min_corners", 4, board.NumCorners()));
      made.emplace(charuco, size, options, min_corners);
    } else {
      if (j.contains("min_corners")) return fail("min_corners: only in a ChArUco session");
      made.emplace(board, size, options);
    }
    CaptureScheduler& s = *made;
    const nlohmann::json& views = SessionRequire(j, "", "views");
    if (!views.is_array()) return fail("views: expected an array, got " + JsonForMessage(views));
    for (size_t i = 0; i < views.size(); ++i) {
      const nlohmann::json& jv = views[i];
      const std::string where = "views[" + std::to_string(i) + "]";
      if (!jv.is_object()) return fail(where + ": expected an object, got " + JsonForMessage(jv));
      CapturedView v;
      v.frame_id = SessionFrameId(SessionRequire(jv, where, "frame_id"), where + ".frame_id");
      v.timestamp_s =
          SessionNumber(SessionRequire(jv, where, "timestamp_s"), where + ".timestamp_s");
      v.image = SessionString(SessionRequire(jv, where, "image"), where + ".image");
      v.sharpness_per_px =
          SessionNumber(SessionRequire(jv, where, "sharpness_per_px"), where + ".sharpness_per_px");
      v.motion_px_per_frame = SessionNumber(SessionRequire(jv, where, "motion_px_per_frame"),
                                            where + ".motion_px_per_frame");
      v.reason = SessionString(SessionRequire(jv, where, "reason"), where + ".reason");
      v.num_frames_averaged =
          jv.contains("num_frames_averaged")
              ? static_cast<int>(SessionInteger(jv["num_frames_averaged"],
                                                where + ".num_frames_averaged", 1, 1000000))
              : 1;
      if (jv.contains("averaged_frame_ids")) {
        const nlohmann::json& ids = jv["averaged_frame_ids"];
        const std::string field = where + ".averaged_frame_ids";
        if (!ids.is_array()) return fail(field + ": expected an array, got " + JsonForMessage(ids));
        if (ids.size() != static_cast<size_t>(v.num_frames_averaged)) {
          return fail(field + ": " + std::to_string(ids.size()) + " ids, num_frames_averaged is " +
                      std::to_string(v.num_frames_averaged));
        }
        for (size_t k = 0; k < ids.size(); ++k) {
          v.averaged_frame_ids.push_back(
              SessionFrameId(ids[k], field + "[" + std::to_string(k) + "]"));
        }
      } else {
        v.averaged_frame_ids = {v.frame_id};
      }
      const nlohmann::json& corners = SessionRequire(jv, where, "corners_px");
      const std::string field = where + ".corners_px";
      if (!corners.is_array()) {
        return fail(field + ": expected an array, got " + JsonForMessage(corners));
      }
      if (jv.contains("corner_ids")) {
        if (!s.charuco_) {
          return fail(where +
                      ".corner_ids: a view with corner ids needs the session's "
                      "\"charuco\" definition (a chessboard view holds every corner)");
        }
        if (!corners.is_array()) {
          return fail(field + ": expected an array, got " + JsonForMessage(corners));
        }
        v.corner_ids = SessionCornerIds(jv["corner_ids"], where + ".corner_ids", corners.size(),
                                        board.NumCorners());
        if (static_cast<int>(v.corner_ids.size()) < s.min_corners_) {
          return fail(where + ".corner_ids: " + std::to_string(v.corner_ids.size()) +
                      " corners, min_corners is " + std::to_string(s.min_corners_));
        }
      } else if (corners.size() != static_cast<size_t>(board.NumCorners())) {
        return fail(field + ": " + std::to_string(corners.size()) + " corners, the board has " +
                    std::to_string(board.NumCorners()));
      }
      for (size_t k = 0; k < corners.size(); ++k) {
        const nlohmann::json& c = corners[k];
        const std::string item = field + "[" + std::to_string(k) + "]";
        if (!c.is_array() || c.size() != 2) return fail(item + ": expected [u, v]");
        const Eigen::Vector2d p(SessionNumber(c[0], item + "[0]"),
                                SessionNumber(c[1], item + "[1]"));
        // A kept corner lies in the image (pixel centres at integers: [-0.5, size - 0.5]).
        if (p.x() < -0.5 || p.x() > size.width - 0.5 || p.y() < -0.5 || p.y() > size.height - 0.5) {
          return fail(item + ": outside the " + std::to_string(size.width) + "x" +
                      std::to_string(size.height) + " image");
        }
        v.corners_px.push_back(p);
      }
      if (!v.corner_ids.empty()) {
        const std::string why =
            CalibrationData::PartialView(board, "", v.corner_ids, v.corners_px).DegenerateReason();
        if (!why.empty()) return fail(where + ".corner_ids: " + why);
      }
      // Recomputed, so it always matches the corners.
      v.descriptor = s.Describe(v.corners_px, v.corner_ids);
      s.AddKept(v);
    }
    s.frames_seen_ = static_cast<int>(SessionInteger(
        SessionRequire(j, "", "frames_seen"), "frames_seen", 0, std::numeric_limits<int>::max()));
    const nlohmann::json& rejected = SessionRequire(j, "", "rejected");
    for (const auto& [r, reason_name] : kRejectReasonNames) {
      if (r == RejectReason::kNone) continue;
      const std::string name = reason_name;
      s.rejected_[r] =
          static_cast<int>(SessionInteger(SessionRequire(rejected, "rejected", name.c_str()),
                                          "rejected." + name, 0, std::numeric_limits<int>::max()));
    }
    return made;
  } catch (const SessionFieldError& e) {
    return fail(e.message);
  } catch (const std::exception& e) {
    // Not expected (every read checks its type first); a session must never throw out of
    // here (e.g. OpenCV refusing a degenerate homography, or memory).
    return fail("malformed session: " + EscapeForMessage(e.what(), 200));
  }
}

}  // namespace calibd
