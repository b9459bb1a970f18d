// The live view (daemon/live_view.h) with explicit clock values: frames are offered only while
// a page asks and at most 5 a second, downscaled by an integer factor to at most 960 px wide, and
// the overlay's figures follow the pixel convention into the downscaled image.
#include "daemon/live_view.h"

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

namespace calibd {
namespace {

using nlohmann::json;
constexpr int64_t kMs = 1'000'000;

TEST(LiveViewTest, OfferedOnlyWhileWatchedAndAtMostFiveAFrameASecond) {
  LiveView live;
  EXPECT_FALSE(live.Wanted(1000 * kMs)) << "nobody asked";
  EXPECT_EQ(json::parse(live.Json(1000 * kMs))["seq"], 0);
  EXPECT_TRUE(live.Wanted(1001 * kMs));
  EXPECT_FALSE(live.Wanted(1000 * kMs + LiveView::kWatchNs)) << "the page stopped asking";
  const cv::Mat gray(1234, 1624, CV_8UC1, cv::Scalar(90));
  LiveFrameInfo info;
  info.frame_id = 7;
  info.state = "kept";
  live.Offer(gray, info, 1100 * kMs);
  EXPECT_FALSE(live.Wanted(1100 * kMs + LiveView::kMinIntervalNs - 1));
  EXPECT_TRUE(live.Wanted(1100 * kMs + LiveView::kMinIntervalNs));
}

TEST(LiveViewTest, DownscaledWithTheOverlayInTheSmallImagesPixels) {
  LiveView live;
  live.Json(0);  // a page asks
  cv::Mat gray(1234, 1624, CV_8UC1, cv::Scalar(0));
  gray(cv::Rect(800, 600, 24, 24)).setTo(255);
  LiveFrameInfo info;
  info.frame_id = 42;
  info.state = "holding still";
  info.corners_px = {{-0.5, -0.5}, {1623.5, 1233.5}};
  info.outline_px = {{0, 0}, {10, 0}, {10, 10}, {0, 10}};
  info.missing = {{0, 0, 203, 205.75, "top-left corner"}};
  info.has_next_pose = true;
  info.next_u_px = 101;
  info.next_v_px = 102;
  info.next_size = 0.25;
  info.next_tilt_x_deg = 40;
  info.next_text = "move the board towards the top-left corner";
  info.kept = 3;
  info.target = 10;
  ASSERT_TRUE(live.Wanted(1));
  live.Offer(gray, info, 1);
  const json j = json::parse(live.Json(2));
  EXPECT_EQ(j["seq"], 1);
  EXPECT_EQ(j["frame"], 42);
  EXPECT_EQ(j["state"], "holding still");
  EXPECT_EQ(j["width"], 812) << "halved: the integer factor that fits 960 px";
  EXPECT_EQ(j["height"], 617);
  const double s = j["scale"];
  EXPECT_DOUBLE_EQ(s, 0.5);
  // The image's outer edges map onto the small image's.
  EXPECT_NEAR(j["corners"][0][0].get<double>(), -0.5, 1e-12);
  EXPECT_NEAR(j["corners"][1][0].get<double>(), 811.5, 1e-9);
  EXPECT_EQ(j["outline"].size(), 4u);
  EXPECT_NEAR(j["missing"][0]["u1"].get<double>(), 203 * s, 1e-9);
  EXPECT_EQ(j["missing"][0]["name"], "top-left corner");
  EXPECT_NEAR(j["next_pose"]["u"].get<double>(), 101.5 * s - 0.5, 1e-9);
  EXPECT_NEAR(j["next_pose"]["side"].get<double>(), 0.25 * std::sqrt(812.0 * 617), 1e-9);
  EXPECT_EQ(j["next_pose"]["tilt_x_deg"], 40);
  EXPECT_EQ(j["kept"], 3);
  // The JPEG decodes to the small image, the bright square where it was.
  const std::string url = j["jpeg"];
  ASSERT_EQ(url.rfind("data:image/jpeg;base64,", 0), 0u);
  const std::string b64 = url.substr(23);
  std::vector<uchar> bytes;
  int bits = 0, value = 0;
  for (char ch : b64) {
    const char* alphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    if (ch == '=') break;
    value = (value << 6) | static_cast<int>(std::strchr(alphabet, ch) - alphabet);
    bits += 6;
    if (bits >= 8) {
      bits -= 8;
      bytes.push_back(static_cast<uchar>((value >> bits) & 255));
    }
  }
  const cv::Mat small = cv::imdecode(bytes, cv::IMREAD_GRAYSCALE);
  ASSERT_EQ(small.cols, 812);
  ASSERT_EQ(small.rows, 617);
  EXPECT_GT(small.at<uchar>(static_cast<int>(612 * s), static_cast<int>(812 * s)), 200);
  EXPECT_LT(small.at<uchar>(100, 100), 20);
  // Asked again before a new frame: the same JSON (encoded once).
  EXPECT_EQ(live.Json(3), j.dump());
}

// The outline around a detection: a chessboard's four outer corners; for a partial view (ids)
// the rectangle of grid corners the ids span, from the detection where it has them, else
// through the homography of the corners seen; none for what does not fit the board.
TEST(LiveOutlineTest, WholeBoardsPartialViewsAndWhatDoesNotFit) {
  const BoardSpec board{4, 3, 30.0};
  // Corner (col, row) at pixel (100 + 20 col, 50 + 10 row): an affine grid.
  auto px = [](int id) { return Eigen::Vector2d(100 + 20 * (id % 4), 50 + 10 * (id / 4)); };
  std::vector<Eigen::Vector2d> all;
  for (int id = 0; id < 12; ++id) all.push_back(px(id));
  std::vector<Eigen::Vector2d> outline = LiveOutline(board, all, {});
  ASSERT_EQ(outline.size(), 4u);
  EXPECT_EQ(outline[0], px(0));
  EXPECT_EQ(outline[1], px(3));
  EXPECT_EQ(outline[2], px(11));
  EXPECT_EQ(outline[3], px(8));
  EXPECT_TRUE(LiveOutline(board, {px(0), px(1)}, {}).empty()) << "a chessboard count differs";

  // Columns 1..3 of rows 0..1 seen, corner (3, 0) missing: the rectangle's corners, that one
  // placed by the homography (exact on an affine grid).
  const std::vector<int> ids = {1, 2, 5, 6, 7};
  std::vector<Eigen::Vector2d> seen;
  for (int id : ids) seen.push_back(px(id));
  outline = LiveOutline(board, seen, ids);
  ASSERT_EQ(outline.size(), 4u);
  const int expected[4] = {1, 3, 7, 5};
  for (int k = 0; k < 4; ++k) {
    EXPECT_NEAR((outline[k] - px(expected[k])).norm(), 0.0, 1e-6) << k;
  }
  // One row only, too few, an id off the board, a count that differs: no outline.
  EXPECT_TRUE(LiveOutline(board, {px(0), px(1), px(2), px(3)}, {0, 1, 2, 3}).empty());
  EXPECT_TRUE(LiveOutline(board, {px(0), px(1), px(5)}, {0, 1, 5}).empty());
  EXPECT_TRUE(LiveOutline(board, {px(0), px(1), px(5), px(6)}, {0, 1, 5, 12}).empty());
  EXPECT_TRUE(LiveOutline(board, {px(0), px(1), px(5)}, {0, 1, 5, 6}).empty());
  // Corners on one line of the image (a degenerate homography): none, never a throw.
  const std::vector<Eigen::Vector2d> line = {{0, 0}, {1, 1}, {2, 2}, {3, 3}, {4, 4}};
  EXPECT_NO_THROW(LiveOutline(board, line, {1, 2, 5, 6, 7}));
  const Eigen::Vector2d nan(std::nan(""), 0);
  EXPECT_TRUE(LiveOutline(board, {px(1), px(2), nan, px(6), px(7)}, ids).empty());
}

}  // namespace
}  // namespace calibd
