#include "core/camera_model.h"

#include <gtest/gtest.h>
#include <opencv2/calib3d.hpp>

#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

CameraIntrinsics SeedCamera() {
  // The seed paper's final Table 1 camera, with a little k3 and skew added so every term of
  // the model is exercised.
  CameraIntrinsics c = MantaG201Camera();
  c.skew_px = 0.4;
  c.k3 = 0.01;
  return c;
}

TEST(CameraModel, MatchesOpenCvProjectPoints) {
  CameraIntrinsics c = SeedCamera();
  c.skew_px = 0.0;  // cv::projectPoints has no skew term
  const Pose pose{Eigen::Vector3d(0.3, -0.2, 0.1), Eigen::Vector3d(-150, -100, 900)};
  std::vector<cv::Point3d> object;
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < 20; ++i) {
    points.emplace_back(30.0 * (i % 5), 30.0 * (i / 5), 0.0);
    object.emplace_back(points.back().x(), points.back().y(), 0.0);
  }
  std::vector<cv::Point2d> expected;
  const auto d = c.Distortion();
  cv::projectPoints(object, cv::Vec3d(pose.rvec.x(), pose.rvec.y(), pose.rvec.z()),
                    cv::Vec3d(pose.tvec_mm.x(), pose.tvec_mm.y(), pose.tvec_mm.z()),
                    cv::Mat(c.CameraMatrix()), std::vector<double>(d.begin(), d.end()), expected);
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector2d uv = ProjectBoardPoint(c, pose, points[i]);
    EXPECT_NEAR(uv.x(), expected[i].x, 1e-9);
    EXPECT_NEAR(uv.y(), expected[i].y, 1e-9);
  }
}

TEST(CameraModel, UnprojectInvertsProjectOverTheWholeImage) {
  const CameraIntrinsics c = SeedCamera();
  for (double u = 0; u <= 1623; u += 101.3) {
    for (double v = 0; v <= 1233; v += 97.1) {
      Eigen::Vector2d xy;
      ASSERT_TRUE(Unproject(c, {u, v}, &xy)) << u << "," << v;
      const Eigen::Vector2d back = Project(c, Eigen::Vector3d(xy.x(), xy.y(), 1.0));
      EXPECT_NEAR(back.x(), u, 1e-8);
      EXPECT_NEAR(back.y(), v, 1e-8);
    }
  }
}

TEST(CameraModel, AngleAxisAgreesWithEigenIncludingNearZero) {
  for (const Eigen::Vector3d& aa : {Eigen::Vector3d(0.5, -1.0, 2.0), Eigen::Vector3d(1e-20, 0, 0),
                                    Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(3.0, 0.1, 0.0)}) {
    const Eigen::Vector3d p(1.0, -2.0, 3.0);
    Eigen::Vector3d out;
    AngleAxisRotatePoint(aa.data(), p.data(), out.data());
    EXPECT_TRUE(out.isApprox(RotationFromAngleAxis(aa) * p, 1e-12)) << aa.transpose();
  }
  const Eigen::Vector3d aa(0.3, -0.7, 1.1);
  EXPECT_TRUE(AngleAxisFromRotation(RotationFromAngleAxis(aa)).isApprox(aa, 1e-12));
}

TEST(CameraModel, PackedArrayRoundTripsAndJson) {
  const CameraIntrinsics c = SeedCamera();
  const auto a = c.ToArray();
  const CameraIntrinsics d = CameraIntrinsics::FromArray(a.data());
  EXPECT_EQ(d.ToArray(), a);
  const nlohmann::json j = c;
  EXPECT_EQ(j.get<CameraIntrinsics>().ToArray(), a);
}

}  // namespace
}  // namespace calibd
