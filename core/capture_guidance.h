// What the capture scheduler tells the operator: readiness, what the collected views still
// lack and a suggested next pose (CaptureScheduler::Guidance(), core/capture_scheduler.h),
// and its JSON (the `guidance` of the daemon's status and of `calibd calibrate --replay`).
#pragma once

#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace calibd {

// What the operator should do next.
struct CaptureGuidance {
  bool ready = false;
  int num_kept = 0;
  int min_views = 0;
  double coverage = 0.0;         // fraction of cells covered, [0, 1]
  double border_coverage = 0.0;  // fraction of outer-ring cells covered
  // Uncovered cells: names like "cell r0c7 (top-right corner)" with their rectangle.
  struct Region {
    int row = 0, col = 0;
    std::string name;                       // "top-left corner", "top edge", "centre", ...
    double u0 = 0, v0 = 0, u1 = 0, v1 = 0;  // px, cell bounds
  };
  std::vector<Region> missing_regions;
  // Tilt directions not yet reached by min_tilt_deg: "left", "right", "up", "down".
  std::vector<std::string> missing_tilts;
  // "closer" and/or "farther" when the size range is short.
  std::vector<std::string> missing_distances;
  // Everything missing as short text lines (the `missing` list of the replay output).
  std::vector<std::string> missing;
  // A suggested next pose: where to put the board centre, how big, how tilted.
  struct Suggestion {
    bool valid = false;
    double center_u_px = 0.0, center_v_px = 0.0;
    double size = 0.0;  // apparent size as in ViewDescriptor
    double tilt_x_deg = 0.0, tilt_y_deg = 0.0;
    std::string text;  // e.g. "move the board to the top-right corner, tilt it left ~40 deg"
  } next_pose;
  std::map<std::string, int> rejected;  // by RejectReasonName, every reason present (0 too)
  int frames_seen = 0;
};
void to_json(nlohmann::json& j, const CaptureGuidance& g);

}  // namespace calibd
