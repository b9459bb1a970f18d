#include "core/camera_model.h"

#include <stdexcept>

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

// The terminal text of calibd calibrate and calibd run: opencv5's five named coefficients, any
// other model's in OpenCV's order after its name.
TEST(CameraModel, TextNamesTheModelsCoefficients) {
  CameraIntrinsics k;
  k.fx_px = 1000;
  k.fy_px = 1000.5;
  k.cx_px = 818.3;
  k.cy_px = 611.7;
  k.k1 = -0.13;
  EXPECT_EQ(k.Text(),
            "fx 1000.0000  fy 1000.5000  skew 0.00000  cx 818.3000  cy 611.7000\n"
            "k1 -0.130000  k2 0.000000  p1 0.000000e+00  p2 0.000000e+00  k3 0.000000\n");
  k.model = LensModel::kRational;
  k.k4 = 0.05;
  EXPECT_EQ(k.Text().substr(k.Text().find('\n') + 1),
            "model rational, distortion (OpenCV's order): -0.13 0 0 0 0 0.05 0 0\n");
  k.model = LensModel::kFisheye;
  EXPECT_EQ(k.Text().substr(k.Text().find('\n') + 1),
            "model fisheye, distortion (OpenCV's order): -0.13 0 0 0.05\n");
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
  const CameraIntrinsics d = CameraIntrinsics::FromArray(LensModel::kOpenCv5, a.data());
  EXPECT_EQ(d.ToArray(), a);
  const nlohmann::json j = c;
  EXPECT_EQ(j.get<CameraIntrinsics>().ToArray(), a);
  // opencv5 is written as it always was: its ten keys, no "model".
  EXPECT_EQ(j.size(), 10u);
  EXPECT_FALSE(j.contains("model"));
}

// A camera of each model with every one of its coefficients non-zero.
CameraIntrinsics ModelCamera(LensModel model) {
  if (model == LensModel::kFisheye) {
    CameraIntrinsics c = FisheyeCamera();
    c.skew_px = 0.3;
    return c;
  }
  CameraIntrinsics c = model == LensModel::kOpenCv5 ? SeedCamera() : WideAngleCamera();
  c.model = model;
  if (model != LensModel::kOpenCv5) {
    c.k3 = 0.002;
    c.k5 = 0.003;
    c.k6 = 0.0004;
  }
  if (model == LensModel::kThinPrism) {
    c.s1 = 1.5e-3;
    c.s2 = -2e-4;
    c.s3 = -1e-3;
    c.s4 = 3e-4;
  }
  return c;
}

constexpr LensModel kModels[] = {LensModel::kOpenCv5, LensModel::kRational, LensModel::kThinPrism,
                                 LensModel::kFisheye};

TEST(CameraModel, EveryModelMatchesOpenCvsOwnProjection) {
  const Pose pose{Eigen::Vector3d(0.3, -0.2, 0.1), Eigen::Vector3d(-250, -200, 500)};
  std::vector<cv::Point3d> object;
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < 30; ++i) {
    points.emplace_back(40.0 * (i % 6), 40.0 * (i / 6), 0.0);
    object.emplace_back(points.back().x(), points.back().y(), 0.0);
  }
  const cv::Vec3d rvec(pose.rvec.x(), pose.rvec.y(), pose.rvec.z());
  const cv::Vec3d tvec(pose.tvec_mm.x(), pose.tvec_mm.y(), pose.tvec_mm.z());
  for (LensModel model : kModels) {
    SCOPED_TRACE(LensModelName(model));
    CameraIntrinsics c = ModelCamera(model);
    c.skew_px = 0.0;  // cv::projectPoints has none; cv::fisheye's alpha is tested below
    const std::vector<double> d = c.Distortion();
    ASSERT_EQ(d.size(), static_cast<size_t>(NumDistortionCoefficients(model)));
    std::vector<cv::Point2d> expected;
    if (model == LensModel::kFisheye) {
      cv::fisheye::projectPoints(object, expected, rvec, tvec, cv::Mat(c.CameraMatrix()), d);
    } else {
      cv::projectPoints(object, rvec, tvec, cv::Mat(c.CameraMatrix()), d, expected);
    }
    for (size_t i = 0; i < points.size(); ++i) {
      const Eigen::Vector2d uv = ProjectBoardPoint(c, pose, points[i]);
      EXPECT_NEAR(uv.x(), expected[i].x, 1e-8) << i;
      EXPECT_NEAR(uv.y(), expected[i].y, 1e-8) << i;
    }
    // FromOpenCv reads back what Distortion() gives.
    EXPECT_EQ(CameraIntrinsics::FromOpenCv(model, c.CameraMatrix(), d).ToArray(), c.ToArray());
  }
  // cv::fisheye's skew: alpha = skew / fx.
  const CameraIntrinsics f = ModelCamera(LensModel::kFisheye);
  std::vector<cv::Point2d> expected;
  cv::fisheye::projectPoints(object, expected, rvec, tvec,
                             cv::Matx33d(f.fx_px, 0, f.cx_px, 0, f.fy_px, f.cy_px, 0, 0, 1),
                             f.Distortion(), f.skew_px / f.fx_px);
  for (size_t i = 0; i < points.size(); ++i) {
    EXPECT_NEAR(
        (ProjectBoardPoint(f, pose, points[i]) - Eigen::Vector2d(expected[i].x, expected[i].y))
            .norm(),
        0.0, 1e-8);
  }
}

TEST(CameraModel, EveryModelUnprojectsEveryPixelOfTheImage) {
  for (LensModel model : kModels) {
    SCOPED_TRACE(LensModelName(model));
    const CameraIntrinsics c = ModelCamera(model);
    for (double u = 0; u <= 1623; u += 54.1) {
      for (double v = 0; v <= 1233; v += 41.1) {
        Eigen::Vector2d xy;
        ASSERT_TRUE(Unproject(c, {u, v}, &xy)) << u << "," << v;
        const Eigen::Vector2d back = Project(c, Eigen::Vector3d(xy.x(), xy.y(), 1.0));
        EXPECT_NEAR(back.x(), u, 1e-7);
        EXPECT_NEAR(back.y(), v, 1e-7);
      }
    }
    Eigen::Vector2d xy;
    ASSERT_TRUE(Unproject(c, {c.cx_px, c.cy_px}, &xy));
    EXPECT_LT(xy.norm(), 1e-9);
  }
  // A fisheye pixel whose ray is at 90 degrees or more has no normalized coordinates.
  const CameraIntrinsics f = ModelCamera(LensModel::kFisheye);
  Eigen::Vector2d xy;
  EXPECT_FALSE(Unproject(f, {f.cx_px + f.fx_px * 1.75, f.cy_px}, &xy));
}

TEST(CameraModel, PackedVectorKeepsOnlyTheModelsParameters) {
  std::array<double, CameraIntrinsics::kNumParams> p;
  for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) p[i] = 1.0 + i;
  EXPECT_EQ(NumPackedParams(LensModel::kOpenCv5), 10);
  EXPECT_EQ(NumPackedParams(LensModel::kRational), 13);
  EXPECT_EQ(NumPackedParams(LensModel::kThinPrism), 17);
  EXPECT_EQ(NumPackedParams(LensModel::kFisheye), 11);
  for (LensModel model : kModels) {
    const auto back = CameraIntrinsics::FromArray(model, p.data()).ToArray();
    for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
      EXPECT_EQ(back[i], ModelHasParam(model, i) ? p[i] : 0.0)
          << LensModelName(model) << " " << CameraIntrinsics::kParamNames[i];
    }
  }
  EXPECT_FALSE(ModelHasParam(LensModel::kFisheye, CameraIntrinsics::kP1));
  EXPECT_TRUE(ModelHasParam(LensModel::kFisheye, CameraIntrinsics::kK4));
  EXPECT_FALSE(ModelHasParam(LensModel::kRational, CameraIntrinsics::kS1));
}

TEST(CameraModel, JsonRoundTripsEveryModelAndRefusesWhatDoesNotBelong) {
  for (LensModel model : kModels) {
    const CameraIntrinsics c = ModelCamera(model);
    const nlohmann::json j = c;
    const CameraIntrinsics back = j.get<CameraIntrinsics>();
    EXPECT_EQ(back.model, model);
    EXPECT_EQ(back.ToArray(), c.ToArray()) << j.dump();
    EXPECT_EQ(j.contains("model"), model != LensModel::kOpenCv5);
  }
  nlohmann::json j = ModelCamera(LensModel::kRational);
  j["model"] = "fish-eye";
  try {
    (void)j.get<CameraIntrinsics>();
    ADD_FAILURE() << "an unknown model was read";
  } catch (const std::invalid_argument& e) {
    EXPECT_EQ(std::string(e.what()),
              "model = \"fish-eye\": must be one of opencv5, rational, thin_prism, fisheye");
  }
  j = ModelCamera(LensModel::kOpenCv5);
  j["k4"] = 0.1;  // not opencv5's
  try {
    (void)j.get<CameraIntrinsics>();
    ADD_FAILURE() << "a coefficient of another model was read";
  } catch (const std::invalid_argument& e) {
    EXPECT_EQ(std::string(e.what()), "k4: not a coefficient of the opencv5 model");
  }
  j = ModelCamera(LensModel::kFisheye);
  j["p1"] = 0.0;
  EXPECT_THROW((void)j.get<CameraIntrinsics>(), std::invalid_argument);
}

TEST(CameraModel, TheGuardFindsWhereAModelFoldsBack) {
  const ImageSize size = MantaG201ImageSize();
  for (LensModel model : kModels) {
    const ModelValidity v = CheckModelValidity(ModelCamera(model), size);
    EXPECT_TRUE(v.valid) << LensModelName(model) << ": " << v.problem;
    EXPECT_EQ(v.valid_radius_px, v.image_radius_px);
    EXPECT_GT(v.image_radius_px, 1000.0);
  }
  // A radial mapping that turns back inside the image: r (1 - 0.3 r^2) peaks at r = 1 / 0.9487.
  CameraIntrinsics folding = WideAngleCamera();
  folding.k1 = -0.3;
  folding.k2 = folding.k3 = folding.k4 = folding.k5 = folding.k6 = 0.0;
  const ModelValidity v = CheckModelValidity(folding, size);
  EXPECT_FALSE(v.valid);
  // The peak's distorted radius: (1 / sqrt(0.9)) (1 - 0.3 / 0.9) = 0.7027, 703 px at fx 1000.
  EXPECT_NEAR(v.valid_radius_px, 702.7, 1.0);
  EXPECT_EQ(v.problem.rfind("rational: the radial mapping folds back at r = 70", 0), 0u)
      << v.problem;
  EXPECT_NE(v.problem.find("inside the image, which reaches 102"), std::string::npos) << v.problem;
  // A fisheye whose theta_d(theta) turns back before the corners' 80 degrees.
  CameraIntrinsics fold = FisheyeCamera();
  fold.k1 = -0.3;
  fold.k2 = fold.k3 = fold.k4 = 0.0;
  const ModelValidity f = CheckModelValidity(fold, size);
  EXPECT_FALSE(f.valid);
  EXPECT_EQ(f.problem.rfind("fisheye: the radial mapping folds back", 0), 0u) << f.problem;
}

}  // namespace
}  // namespace calibd
