#include "core/charuco_board.h"

#include <cmath>
#include <string>

#include <gtest/gtest.h>
#include <opencv2/aruco/charuco.hpp>

namespace calibd {
namespace {

bool Contains(const std::vector<std::string>& lines, const std::string& text) {
  for (const std::string& l : lines) {
    if (l.find(text) != std::string::npos) return true;
  }
  return false;
}

std::string Join(const std::vector<std::string>& lines) {
  std::string out;
  for (const std::string& l : lines) out += l + "\n";
  return out;
}

TEST(CharucoBoard, DefaultsAreTheIssuesBoardAndValid) {
  const CharucoBoardSpec b;
  EXPECT_TRUE(b.Validate().empty()) << Join(b.Validate());
  EXPECT_EQ(b.NumCorners(), 88);
  EXPECT_EQ(b.NumMarkers(), 54);
  const BoardSpec chess = b.ChessboardEquivalent();
  EXPECT_EQ(chess.cols, 11);
  EXPECT_EQ(chess.rows, 8);
  EXPECT_EQ(chess.square_mm, 30.0);
}

TEST(CharucoBoard, ValidateNamesEveryField) {
  CharucoBoardSpec b;
  b.squares_x = 2;
  b.squares_y = 101;
  b.square_mm = 0.0;
  b.marker_mm = -1.0;
  b.dictionary = "DICT_5X5_9999";
  b.layout = "new";
  const auto e = b.Validate();
  EXPECT_TRUE(Contains(e, "board.squares_x = 2: must be in [3, 100]")) << Join(e);
  EXPECT_TRUE(Contains(e, "board.squares_y = 101: must be in [3, 100]")) << Join(e);
  EXPECT_TRUE(Contains(e, "board.square_mm = 0: must be > 0")) << Join(e);
  EXPECT_TRUE(Contains(e, "board.marker_mm = -1: must be > 0")) << Join(e);
  EXPECT_TRUE(Contains(e, "board.dictionary = \"DICT_5X5_9999\": unknown; one of DICT_4X4_50"))
      << Join(e);
  EXPECT_TRUE(Contains(e, "board.layout = \"new\"")) << Join(e);
}

TEST(CharucoBoard, MarkerMustBeSmallerThanTheSquare) {
  CharucoBoardSpec b;
  b.marker_mm = 30.0;
  EXPECT_TRUE(Contains(b.Validate(), "board.marker_mm = 30: must be < board.square_mm = 30"))
      << Join(b.Validate());
}

TEST(CharucoBoard, MarkersBeyondTheDictionaryAreRefused) {
  CharucoBoardSpec b;
  b.dictionary = "DICT_5X5_50";  // 54 markers needed
  EXPECT_TRUE(Contains(b.Validate(),
                       "board.dictionary = DICT_5X5_50 has 50 markers: a 12x9 "
                       "board needs 54"))
      << Join(b.Validate());
  b.squares_x = 10;
  b.squares_y = 10;  // 50 markers: fits exactly
  EXPECT_TRUE(b.Validate().empty()) << Join(b.Validate());
}

TEST(CharucoBoard, TheLegacyLayoutIsRefusedForAnEvenNumberOfRows) {
  CharucoBoardSpec b;
  b.layout = "legacy";
  b.squares_y = 9;  // odd: the same board in both layouts
  EXPECT_TRUE(b.Validate().empty()) << Join(b.Validate());
  b.squares_y = 8;
  EXPECT_TRUE(Contains(b.Validate(), "board.layout = legacy with board.squares_y = 8 (even)"))
      << Join(b.Validate());
}

TEST(CharucoBoard, DictionaryTableMatchesOpenCv) {
  for (const ArucoDictionaryInfo& d : ArucoDictionaries()) {
    const cv::Ptr<cv::aruco::Dictionary> cv_dict = cv::aruco::getPredefinedDictionary(d.opencv_id);
    EXPECT_EQ(cv_dict->bytesList.rows, d.num_markers) << d.name;
    EXPECT_EQ(cv_dict->markerSize, d.marker_bits) << d.name;
  }
  EXPECT_EQ(FindArucoDictionary("DICT_5X5_1000")->opencv_id, cv::aruco::DICT_5X5_1000);
  EXPECT_EQ(FindArucoDictionary("DICT_APRILTAG_36h11")->opencv_id, cv::aruco::DICT_APRILTAG_36h11);
  EXPECT_EQ(FindArucoDictionary("dict_5x5_1000"), nullptr);
}

// OpenCV 4.6's own CharucoBoard: the same markers at the same places (OpenCV's board
// coordinates have their origin at the outer top-left corner, one square before calibd's), the
// same corners, for even and odd numbers of rows and columns.
TEST(CharucoBoard, LayoutIsOpenCv46s) {
  for (const auto& [sx, sy] : {std::pair{12, 9}, std::pair{5, 4}, std::pair{6, 7}, std::pair{4, 4},
                               std::pair{7, 5}, std::pair{3, 3}}) {
    CharucoBoardSpec b;
    b.squares_x = sx;
    b.squares_y = sy;
    b.square_mm = 30.0;
    b.marker_mm = 20.0;
    ASSERT_TRUE(b.Validate().empty()) << Join(b.Validate());
    const cv::Ptr<cv::aruco::CharucoBoard> cv_board = cv::aruco::CharucoBoard::create(
        sx, sy, 30.0f, 20.0f, cv::aruco::getPredefinedDictionary(cv::aruco::DICT_5X5_1000));
    ASSERT_EQ(static_cast<int>(cv_board->ids.size()), b.NumMarkers());
    for (size_t k = 0; k < cv_board->ids.size(); ++k) {
      const int id = cv_board->ids[k];
      const auto ours = b.MarkerCornersInBoard(id);
      for (int c = 0; c < 4; ++c) {
        EXPECT_NEAR(ours[c].x() + 30.0, cv_board->objPoints[k][c].x, 1e-4) << sx << "x" << sy;
        EXPECT_NEAR(ours[c].y() + 30.0, cv_board->objPoints[k][c].y, 1e-4) << sx << "x" << sy;
      }
      const Eigen::Vector2i sq = b.MarkerSquare(id);
      EXPECT_EQ(b.MarkerAt(sq.x(), sq.y()), id);
    }
    const auto corners = b.CornersInBoard();
    ASSERT_EQ(corners.size(), cv_board->chessboardCorners.size());
    for (size_t i = 0; i < corners.size(); ++i) {
      EXPECT_NEAR(corners[i].x() + 30.0, cv_board->chessboardCorners[i].x, 1e-4);
      EXPECT_NEAR(corners[i].y() + 30.0, cv_board->chessboardCorners[i].y, 1e-4);
    }
    // OpenCV's nearest markers of each corner are ours.
    for (int i = 0; i < b.NumCorners(); ++i) {
      const auto ours = b.MarkersAtCorner(i);
      for (const int k : cv_board->nearestMarkerIdx[i]) {
        const int id = cv_board->ids[k];
        EXPECT_TRUE(id == ours[0] || id == ours[1]) << "corner " << i << " marker " << id;
      }
    }
  }
}

// Our cells, drawn at 10 px per mm, against OpenCV 4.6's CharucoBoard::draw of the same board:
// the top-left square is black for an even and an odd number of rows, the marker bits match.
TEST(CharucoBoard, CellsMatchOpenCvsDrawing) {
  for (const auto& [sx, sy] : {std::pair{5, 4}, std::pair{5, 5}}) {
    CharucoBoardSpec b;
    b.squares_x = sx;
    b.squares_y = sy;
    b.square_mm = 14.0;  // marker 7 cells of 1.4 mm: 14 px per cell
    b.marker_mm = 9.8;
    const double px_per_mm = 10.0;
    const cv::Ptr<cv::aruco::CharucoBoard> cv_board = cv::aruco::CharucoBoard::create(
        sx, sy, 14.0f, 9.8f, cv::aruco::getPredefinedDictionary(cv::aruco::DICT_5X5_1000));
    cv::Mat drawn;
    cv_board->draw(cv::Size(sx * 140, sy * 140), drawn, 0, 1);
    ASSERT_EQ(drawn.cols, sx * 140);
    int mismatches = 0;
    for (int v = 0; v < drawn.rows; v += 3) {
      for (int u = 0; u < drawn.cols; u += 3) {
        // Board coordinates of the pixel centre (OpenCV's origin is one square before ours).
        const double x = (u + 0.5) / px_per_mm - 14.0, y = (v + 0.5) / px_per_mm - 14.0;
        const int i = static_cast<int>(std::floor(x / 14.0)) + 1;
        const int j = static_cast<int>(std::floor(y / 14.0)) + 1;
        // Skip pixels within 1.5 px of an edge (OpenCV's resampling).
        auto near_line = [](double t, double period) {
          const double f = std::fmod(t + 100.0 * period, period);
          return f < 0.15 || f > period - 0.15;
        };
        if (near_line(x, 14.0) || near_line(y, 14.0)) continue;
        bool black = (i + j) % 2 == 0;
        const int id = b.MarkerAt(i, j);
        if (id >= 0) {
          const auto c = b.MarkerCornersInBoard(id);
          const double lx = x - c[0].x(), ly = y - c[0].y();
          if (lx > -0.2 && ly > -0.2 && lx < 10.0 && ly < 10.0 &&
              (near_line(lx, 1.4) || near_line(ly, 1.4))) {
            continue;
          }
          black = false;
          if (lx >= 0 && ly >= 0 && lx < 9.8 && ly < 9.8) {
            const auto cells = b.MarkerCells(id);
            black = cells[static_cast<int>(ly / 1.4) * 7 + static_cast<int>(lx / 1.4)] != 0;
          }
        }
        if (black != (drawn.at<uchar>(v, u) < 128)) ++mismatches;
      }
    }
    EXPECT_EQ(mismatches, 0) << sx << "x" << sy;
  }
}

TEST(CharucoBoard, ParseSquaresRefusesMalformedText) {
  int x = 0, y = 0;
  std::string error;
  EXPECT_TRUE(CharucoBoardSpec::ParseSquares("12x9", &x, &y, &error));
  EXPECT_EQ(x, 12);
  EXPECT_EQ(y, 9);
  for (const char* bad : {"", "12", "12x", "x9", "2x9", "12x9x", "12 x 9", "-12x9", "101x9"}) {
    EXPECT_FALSE(CharucoBoardSpec::ParseSquares(bad, &x, &y, &error)) << bad;
    EXPECT_NE(error.find("expected XxY squares"), std::string::npos) << error;
  }
}

TEST(CharucoBoard, JsonRoundTrip) {
  CharucoBoardSpec b;
  b.squares_x = 7;
  b.dictionary = "DICT_4X4_250";
  const nlohmann::json j = b;
  EXPECT_EQ(j.at("dictionary"), "DICT_4X4_250");
  const CharucoBoardSpec back = j.get<CharucoBoardSpec>();
  EXPECT_EQ(back.squares_x, 7);
  EXPECT_EQ(back.Describe(), b.Describe());
}

}  // namespace
}  // namespace calibd
