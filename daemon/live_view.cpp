#include "daemon/live_view.h"

#include <algorithm>
#include <cmath>
#include <map>

#include <nlohmann/json.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace calibd {
namespace {

using nlohmann::json;

std::string Base64(const std::vector<uchar>& bytes) {
  static constexpr char kAlphabet[] =
      "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((bytes.size() + 2) / 3 * 4);
  size_t i = 0;
  for (; i + 2 < bytes.size(); i += 3) {
    const uint32_t v = (bytes[i] << 16) | (bytes[i + 1] << 8) | bytes[i + 2];
    out += kAlphabet[v >> 18];
    out += kAlphabet[(v >> 12) & 63];
    out += kAlphabet[(v >> 6) & 63];
    out += kAlphabet[v & 63];
  }
  if (i + 1 == bytes.size()) {
    const uint32_t v = bytes[i] << 16;
    out += kAlphabet[v >> 18];
    out += kAlphabet[(v >> 12) & 63];
    out += "==";
  } else if (i + 2 == bytes.size()) {
    const uint32_t v = (bytes[i] << 16) | (bytes[i + 1] << 8);
    out += kAlphabet[v >> 18];
    out += kAlphabet[(v >> 12) & 63];
    out += kAlphabet[(v >> 6) & 63];
    out += '=';
  }
  return out;
}

// A full-image pixel position in the downscaled image (pixel centres map onto each other).
json Scaled(const Eigen::Vector2d& p, double s) {
  return json::array({(p.x() + 0.5) * s - 0.5, (p.y() + 0.5) * s - 0.5});
}

}  // namespace

std::vector<Eigen::Vector2d> LiveOutline(const BoardSpec& board,
                                         const std::vector<Eigen::Vector2d>& corners_px,
                                         const std::vector<int>& corner_ids) {
  const int nx = board.cols, ny = board.rows;
  if (nx < 1 || ny < 1) return {};
  if (corner_ids.empty()) {
    if (static_cast<int>(corners_px.size()) != nx * ny) return {};
    return {corners_px[0], corners_px[nx - 1], corners_px[nx * ny - 1], corners_px[nx * (ny - 1)]};
  }
  if (corner_ids.size() != corners_px.size() || corner_ids.size() < 4) return {};
  int col0 = nx, col1 = -1, row0 = ny, row1 = -1;
  std::map<int, Eigen::Vector2d> by_id;
  std::vector<cv::Point2d> grid, pixels;
  for (size_t k = 0; k < corner_ids.size(); ++k) {
    const int id = corner_ids[k];
    if (id < 0 || id >= nx * ny || !corners_px[k].allFinite()) return {};
    const int col = id % nx, row = id / nx;
    col0 = std::min(col0, col);
    col1 = std::max(col1, col);
    row0 = std::min(row0, row);
    row1 = std::max(row1, row);
    by_id[id] = corners_px[k];
    grid.emplace_back(col, row);
    pixels.emplace_back(corners_px[k].x(), corners_px[k].y());
  }
  if (col0 == col1 || row0 == row1) return {};
  const int ids[4] = {row0 * nx + col0, row0 * nx + col1, row1 * nx + col1, row1 * nx + col0};
  std::vector<Eigen::Vector2d> outline;
  bool all_seen = true;
  for (const int id : ids) all_seen = all_seen && by_id.count(id) > 0;
  if (all_seen) {
    for (const int id : ids) outline.push_back(by_id[id]);
    return outline;
  }
  // Least squares over every corner seen (method 0): no outliers to fear, the detector fitted
  // each corner.
  cv::Mat h;
  try {
    h = cv::findHomography(grid, pixels, 0);
  } catch (const cv::Exception&) {
    return {};  // degenerate points: no outline, the corners are drawn all the same
  }
  if (h.empty()) return {};
  std::vector<cv::Point2d> rect = {{double(col0), double(row0)},
                                   {double(col1), double(row0)},
                                   {double(col1), double(row1)},
                                   {double(col0), double(row1)}};
  std::vector<cv::Point2d> mapped;
  cv::perspectiveTransform(rect, mapped, h);
  for (const cv::Point2d& p : mapped) {
    if (!std::isfinite(p.x) || !std::isfinite(p.y)) return {};
    outline.emplace_back(p.x, p.y);
  }
  return outline;
}

bool LiveView::Wanted(int64_t now_ns) const {
  std::lock_guard<std::mutex> lock(mu_);
  return now_ns < watched_until_ns_ && now_ns - last_offer_ns_ >= kMinIntervalNs;
}

void LiveView::Offer(const cv::Mat& gray, const LiveFrameInfo& info, int64_t now_ns) {
  if (gray.empty() || gray.type() != CV_8UC1) return;
  // An integer factor: OpenCV's fast path for INTER_AREA (1624 px -> 812).
  const int factor = (gray.cols + kMaxWidth - 1) / kMaxWidth;
  const double scale = 1.0 / factor;
  cv::Mat small;
  if (factor > 1) {
    cv::resize(gray, small, cv::Size(gray.cols / factor, gray.rows / factor), 0, 0, cv::INTER_AREA);
  } else {
    small = gray.clone();  // the source's buffer is not ours to keep
  }
  std::lock_guard<std::mutex> lock(mu_);
  image_ = std::move(small);
  scale_ = scale;
  info_ = info;
  last_offer_ns_ = now_ns;
  ++seq_;
}

std::string LiveView::Json(int64_t now_ns) {
  cv::Mat image;
  LiveFrameInfo info;
  uint64_t seq = 0;
  double s = 1.0;
  {
    std::lock_guard<std::mutex> lock(mu_);
    watched_until_ns_ = now_ns + kWatchNs;
    if (seq_ == 0) return json{{"seq", 0}}.dump();
    if (encoded_seq_ == seq_) return encoded_;
    image = image_;  // shared, never written again (Offer replaces it)
    info = info_;
    seq = seq_;
    s = scale_;
  }
  std::vector<uchar> jpeg;
  cv::imencode(".jpg", image, jpeg, {cv::IMWRITE_JPEG_QUALITY, 75});
  json corners = json::array(), outline = json::array(), missing = json::array();
  for (const auto& c : info.corners_px) corners.push_back(Scaled(c, s));
  for (const auto& c : info.outline_px) outline.push_back(Scaled(c, s));
  for (const auto& r : info.missing) {
    missing.push_back(
        {{"u0", r.u0 * s}, {"v0", r.v0 * s}, {"u1", r.u1 * s}, {"v1", r.v1 * s}, {"name", r.name}});
  }
  json j = {{"seq", seq},
            {"frame", info.frame_id},
            {"width", image.cols},
            {"height", image.rows},
            {"scale", s},
            {"state", info.state},
            {"corners", corners},
            {"outline", outline},
            {"missing", missing},
            {"next_pose", nullptr},
            {"kept", info.kept},
            {"target", info.target},
            {"jpeg", "data:image/jpeg;base64," + Base64(jpeg)}};
  if (info.has_next_pose) {
    const double side = info.next_size * std::sqrt(static_cast<double>(image.cols) * image.rows);
    j["next_pose"] = {{"u", (info.next_u_px + 0.5) * s - 0.5},
                      {"v", (info.next_v_px + 0.5) * s - 0.5},
                      {"side", side},
                      {"tilt_x_deg", info.next_tilt_x_deg},
                      {"tilt_y_deg", info.next_tilt_y_deg},
                      {"text", info.next_text}};
  }
  std::string out = j.dump();
  std::lock_guard<std::mutex> lock(mu_);
  if (seq == seq_) {
    encoded_seq_ = seq;
    encoded_ = out;
  }
  return out;
}

}  // namespace calibd
