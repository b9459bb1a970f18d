// The calibration's input: views that hold any subset of the board's corners, each with its
// corner id, checked by Validate() with the view and the field named, and kept by every
// selection (Subset, OutlierResult::Apply).
#include "core/calibration_data.h"

#include <gtest/gtest.h>

#include "core/outlier_rejection.h"
#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

CalibrationData PartialData() {
  const CharucoBoardSpec charuco;
  const BoardSpec board = charuco.ChessboardEquivalent();
  const auto poses =
      testing::SyntheticPoses(testing::SeedCamera(), testing::MantaSize(), board, 5, 2);
  return testing::AsPartialCharucoViews(
      testing::SyntheticData(testing::SeedCamera(), testing::MantaSize(), board, poses, 0.0, 1),
      charuco, 3);
}

std::string Errors(const CalibrationData& data) {
  std::string all;
  for (const auto& e : data.Validate()) all += e + "\n";
  return all;
}

TEST(CalibrationDataTest, PartialViewsWithIdsAreValid) {
  const CalibrationData data = PartialData();
  EXPECT_EQ(Errors(data), "");
  for (const auto& v : data.views) {
    ASSERT_EQ(v.corner_ids.size(), v.p_in_board.size());
    EXPECT_LT(v.NumPoints(), data.board.NumCorners());
    for (int k = 0; k < v.NumPoints(); ++k) {
      const int id = v.CornerId(k);
      EXPECT_EQ(v.p_in_board[k], data.board.CornersInBoard()[id]);
    }
  }
}

TEST(CalibrationDataTest, ValidateNamesTheViewAndTheFieldOfBadIds) {
  const CalibrationData good = PartialData();
  const std::string where = "views[2] ('" + good.views[2].name + "')";
  {
    CalibrationData d = good;
    d.views[2].corner_ids.pop_back();
    EXPECT_NE(
        Errors(d).find(where + ".corner_ids: " + std::to_string(good.views[2].NumPoints() - 1) +
                       " ids for " + std::to_string(good.views[2].NumPoints()) + " points"),
        std::string::npos)
        << Errors(d);
  }
  {
    CalibrationData d = good;
    d.views[2].corner_ids[1] = 88;
    EXPECT_NE(Errors(d).find(where + ".corner_ids[1] = 88: must be in [0, 88)"), std::string::npos)
        << Errors(d);
    d.views[2].corner_ids[1] = -3;
    EXPECT_NE(Errors(d).find(where + ".corner_ids[1] = -3: must be in [0, 88)"), std::string::npos)
        << Errors(d);
  }
  {
    CalibrationData d = good;
    d.views[2].corner_ids[4] = d.views[2].corner_ids[0];
    d.views[2].p_in_board[4] = d.views[2].p_in_board[0];
    EXPECT_NE(Errors(d).find(where + ".corner_ids[4] = " +
                             std::to_string(good.views[2].corner_ids[0]) + ": a duplicate"),
              std::string::npos)
        << Errors(d);
  }
  {
    // An id that does not say where the point is on the board.
    CalibrationData d = good;
    std::swap(d.views[2].corner_ids[0], d.views[2].corner_ids[1]);
    EXPECT_NE(
        Errors(d).find(where + ".corner_ids[0] = " + std::to_string(good.views[2].corner_ids[1]) +
                       ": p_in_board[0] is not that corner's position on the board"),
        std::string::npos)
        << Errors(d);
  }
  {
    // Without ids a view is the canonical order, so it cannot hold more than the board.
    CalibrationData d = good;
    d.charuco.reset();
    d.views[0] = CalibrationData::FullBoardView(d.board, "whole",
                                                std::vector<Eigen::Vector2d>(88, {10.0, 10.0}));
    d.views[0].p_in_board.push_back(d.views[0].p_in_board[0]);
    d.views[0].corners_px.push_back({1.0, 1.0});
    EXPECT_NE(Errors(d).find("views[0] ('whole'): 89 points without corner_ids: the board has 88"),
              std::string::npos)
        << Errors(d);
  }
  {
    // The ChArUco definition and the board must be the same corners.
    CalibrationData d = good;
    d.board.cols = 10;
    EXPECT_NE(Errors(d).find("must be the ChArUco board's corners"), std::string::npos)
        << Errors(d);
  }
}

TEST(CalibrationDataTest, SelectionsKeepTheIdsAndTheTarget) {
  const CalibrationData data = PartialData();
  const CalibrationData subset = data.Subset({3, 1});
  ASSERT_TRUE(subset.charuco.has_value());
  ASSERT_EQ(subset.views.size(), 2u);
  EXPECT_EQ(subset.views[0].corner_ids, data.views[3].corner_ids);
  EXPECT_EQ(subset.views[1].corner_ids, data.views[1].corner_ids);

  // Outlier rejection's selection: view 1 out, two corners of view 2 out.
  OutlierResult r;
  r.view_used.assign(data.views.size(), true);
  r.view_used[1] = false;
  for (const auto& v : data.views) r.corner_used.emplace_back(v.NumPoints(), true);
  r.corner_used[2][0] = false;
  r.corner_used[2][5] = false;
  std::vector<int> used;
  const CalibrationData clean = r.Apply(data, &used);
  EXPECT_EQ(used, (std::vector<int>{0, 2, 3, 4}));
  ASSERT_TRUE(clean.charuco.has_value());
  EXPECT_EQ(Errors(clean), "");
  const CalibrationView& v = clean.views[1];
  ASSERT_EQ(v.NumPoints(), data.views[2].NumPoints() - 2);
  EXPECT_EQ(v.corner_ids[0], data.views[2].corner_ids[1]);
  EXPECT_EQ(v.corner_ids[4], data.views[2].corner_ids[6]);
  EXPECT_EQ(v.corners_px[4], data.views[2].corners_px[6]);
}

}  // namespace
}  // namespace calibd
