// The operator page's live view (issue 14): the latest frame, downscaled by an integer factor
// to at most 960 px wide, with what the capture made of it (its state, the detected corners and the
// board's outline) and the guidance (the image regions still missing corners, the next pose), at
// most 5 frames a second and only while a page asks for them.
//
// The acquisition thread asks Wanted() for each frame (a page asked within the last 2 s, and
// 200 ms passed since the last frame offered) and, only then, converts and offers one
// (Offer: a downscale, ~1 ms). The HTTP thread takes the latest as JSON (Json: the JPEG
// encoded once per frame, as a data: URL, with the overlay's figures in the downscaled
// image's pixels), which also marks the view as watched. Coordinates follow ARCHITECTURE.md's
// pixel convention (the centre of the top-left pixel is (0, 0)).
//
// Threads: any; one mutex, held for copies only (never while encoding or downscaling).
#pragma once

#include <cstdint>
#include <limits>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "core/board.h"

namespace calibd {

struct LiveFrameInfo {
  uint64_t frame_id = 0;
  // What became of the frame: "kept", "holding still" (in a still window), a rejection
  // ("moving", "blurred", "duplicate", "no_board", "border", "detection_failed"),
  // "not capturing", "verifying".
  std::string state;
  std::vector<Eigen::Vector2d> corners_px;  // the detected corners, full-image pixels
  // The outline of what was seen of the board (LiveOutline), 4 points in order; empty when none.
  std::vector<Eigen::Vector2d> outline_px;
  struct Region {
    double u0 = 0, v0 = 0, u1 = 0, v1 = 0;  // px, full image
    std::string name;
  };
  std::vector<Region> missing;  // image cells still missing corners
  bool has_next_pose = false;
  double next_u_px = 0, next_v_px = 0;
  double next_size = 0;  // sqrt(board area / image area)
  double next_tilt_x_deg = 0, next_tilt_y_deg = 0;
  std::string next_text;
  int kept = 0, target = 0;
};

// The outline the page draws around a detection: its outer inner-corners, 4, in order (top-left,
// top-right, bottom-right, bottom-left of the board grid). `corner_ids` empty: `corners_px` is
// every corner of `board` in canonical order (a chessboard; another count gives no outline).
// Otherwise corners_px[k] is corner corner_ids[k] (a ChArUco view of part of the board): the
// outline is the rectangle of grid corners spanned by the ids seen (columns and rows from the
// smallest to the largest seen), its corners taken from the detection when it holds them and
// placed by the homography of the corners seen otherwise (at least 4, not on one line). Empty
// when the ids do not fit the board (a count that differs, an id out of range) or the corners
// seen span a single row or column.
std::vector<Eigen::Vector2d> LiveOutline(const BoardSpec& board,
                                         const std::vector<Eigen::Vector2d>& corners_px,
                                         const std::vector<int>& corner_ids);

class LiveView {
 public:
  static constexpr int kMaxWidth = 960;
  static constexpr int64_t kMinIntervalNs = 200'000'000;  // 5 frames a second
  static constexpr int64_t kWatchNs = 2'000'000'000;      // a page asked within this long

  // The acquisition thread: whether to offer the frame arriving at `now_ns` (steady clock).
  bool Wanted(int64_t now_ns) const;
  // The acquisition thread: the frame (8-bit gray, full size) and what became of it.
  void Offer(const cv::Mat& gray, const LiveFrameInfo& info, int64_t now_ns);

  // The HTTP thread: the latest frame as JSON {"seq", "frame", "width", "height", "scale",
  // "state", "corners", "outline", "missing", "next_pose", "kept", "target", "jpeg"} (jpeg: a
  // data: URL), or {"seq": 0} before the first; marks the view watched from `now_ns`.
  std::string Json(int64_t now_ns);

 private:
  mutable std::mutex mu_;
  int64_t watched_until_ns_ = 0;
  int64_t last_offer_ns_ = std::numeric_limits<int64_t>::min() / 2;  // none yet
  uint64_t seq_ = 0;
  cv::Mat image_;  // downscaled
  double scale_ = 1.0;
  LiveFrameInfo info_;
  uint64_t encoded_seq_ = 0;
  std::string encoded_;  // the JSON of encoded_seq_
};

}  // namespace calibd
