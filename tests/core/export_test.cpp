// Export formats read back by the tools that consume them: OpenCV's FileStorage, a YAML parser
// (PyYAML, as ROS's Python tools use) and mrcal's own Python module, which must project
// points where our camera model does.
#include "core/export.h"

#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include <opencv2/calib3d.hpp>

#include "core/calibration.h"
#include "core/calibration_document.h"
#include "tools/render/board_renderer.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

constexpr const char* kPython = "/usr/bin/python3";  // Debian's, with python3-mrcal and yaml

ExportCalibration SampleCalibration() {
  ExportCalibration c;
  c.image_size = {1624, 1234};
  c.intrinsics.fx_px = 1712.3456789012345;
  c.intrinsics.fy_px = 1709.8765432109876;
  c.intrinsics.cx_px = 815.25;
  c.intrinsics.cy_px = 611.75;
  c.intrinsics.k1 = -0.2131;
  c.intrinsics.k2 = 0.1573;
  c.intrinsics.p1 = 1.2e-4;
  c.intrinsics.p2 = -3.4e-5;
  c.intrinsics.k3 = -0.0211;
  c.rms_px = 0.0512;
  c.method = "hybrid";
  return c;
}

constexpr LensModel kEveryModel[] = {LensModel::kOpenCv5, LensModel::kRational,
                                     LensModel::kThinPrism, LensModel::kFisheye};

// A calibration of `model` with realistic coefficients, every one non-zero: opencv5 the
// sample above; rational the renderer's wide-angle lens (fx 1000 px on the Manta's image)
// with its zero k3 k5 k6 made non-zero; thin_prism that lens with thin prism terms; fisheye
// the renderer's (80 degrees off the axis at the image corners). Each one's mapping is valid
// over the whole image (CheckModelValidity, asserted by the tests that use them).
ExportCalibration CalibrationOfModel(LensModel model) {
  ExportCalibration c = SampleCalibration();
  switch (model) {
    case LensModel::kOpenCv5:
      break;
    case LensModel::kRational:
    case LensModel::kThinPrism:
      c.image_size = MantaG201ImageSize();
      c.intrinsics = WideAngleCamera();
      c.intrinsics.k3 = -0.004;
      c.intrinsics.k5 = 0.006;
      c.intrinsics.k6 = -0.002;
      if (model == LensModel::kThinPrism) {
        c.intrinsics.model = LensModel::kThinPrism;
        c.intrinsics.s1 = 1.2e-3;
        c.intrinsics.s2 = -2.5e-4;
        c.intrinsics.s3 = -8.0e-4;
        c.intrinsics.s4 = 1.5e-4;
      }
      break;
    case LensModel::kFisheye:
      c.image_size = MantaG201ImageSize();
      c.intrinsics = FisheyeCamera();
      break;
  }
  return c;
}

// 3-D points in the camera (mm, at depths from 600 to 1400) whose images under our model
// make a 9 x 7 grid over the whole image, its four corners and edges included.
std::vector<Eigen::Vector3d> PointsOverTheImage(const ExportCalibration& c) {
  std::vector<Eigen::Vector3d> points;
  const int nu = 9, nv = 7;
  for (int iv = 0; iv < nv; ++iv) {
    for (int iu = 0; iu < nu; ++iu) {
      const Eigen::Vector2d uv(iu * (c.image_size.width - 1.0) / (nu - 1),
                               iv * (c.image_size.height - 1.0) / (nv - 1));
      Eigen::Vector2d xy;
      EXPECT_TRUE(Unproject(c.intrinsics, uv, &xy)) << uv.transpose();
      const double depth_mm = 600.0 + 200.0 * ((iu + 2 * iv) % 5);
      points.emplace_back(xy.x() * depth_mm, xy.y() * depth_mm, depth_mm);
      EXPECT_LT((Project(c.intrinsics, points.back()) - uv).norm(), 1e-6) << uv.transpose();
    }
  }
  return points;
}

json PointsJson(const std::vector<Eigen::Vector3d>& points) {
  json j = json::array();
  for (const Eigen::Vector3d& p : points) j.push_back({p.x(), p.y(), p.z()});
  return j;
}

// The largest distance, px, between another tool's projections `theirs` (a JSON list of
// [u, v], or cv::Point2d) and ours of the same points; printed for the README's figures.
double MaxDifferencePx(const ExportCalibration& c, const std::vector<Eigen::Vector3d>& points,
                       const std::vector<Eigen::Vector2d>& theirs, const std::string& what) {
  EXPECT_EQ(theirs.size(), points.size()) << what;
  double max_px = 0.0;
  for (size_t i = 0; i < std::min(theirs.size(), points.size()); ++i) {
    max_px = std::max(max_px, (theirs[i] - Project(c.intrinsics, points[i])).norm());
  }
  std::printf("[ measured ] %s, %s: max |theirs - ours| = %.2e px over %zu points\n", what.c_str(),
              LensModelName(c.intrinsics.model), max_px, points.size());
  return max_px;
}

std::vector<Eigen::Vector2d> PointsFromJson(const json& q) {
  std::vector<Eigen::Vector2d> out;
  if (!q.is_array()) return out;
  for (const json& p : q) out.emplace_back(p[0].get<double>(), p[1].get<double>());
  return out;
}

constexpr double kAgreementPx = 1e-4;

struct CommandResult {
  int status = -1;
  std::string output;  // stdout only
};

CommandResult RunCommand(const std::string& command) {
  CommandResult r;
  FILE* p = ::popen(command.c_str(), "r");
  if (p == nullptr) return r;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) r.output.append(buf.data(), n);
  const int status = ::pclose(p);
  r.status = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

// Empty when /usr/bin/python3 can import `module`, otherwise why not (`package`: the Debian
// package that has it, python3-<module> unless given).
std::string PythonMissing(const std::string& module, const std::string& package = "") {
  if (::access(kPython, X_OK) != 0) return std::string(kPython) + " is not installed";
  if (RunCommand(std::string(kPython) + " -c 'import " + module + "' 2>/dev/null").status != 0) {
    return std::string(kPython) + " cannot import " + module + " (Debian package " +
           (package.empty() ? "python3-" + module : package) + ")";
  }
  return "";
}

class ExportTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("calibd_export_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path Write(const std::string& name, const std::string& text) const {
    std::ofstream(dir_ / name) << text;
    return dir_ / name;
  }
  // Runs a Python script (written to a file) with arguments; its stdout must be JSON.
  json RunPython(const std::string& script, const std::string& args) const {
    const fs::path path = Write("script.py", script);
    const CommandResult r = RunCommand(std::string(kPython) + " " + path.string() + " " + args);
    EXPECT_EQ(r.status, 0) << r.output;
    const json j = json::parse(r.output, nullptr, false);
    EXPECT_FALSE(j.is_discarded()) << r.output;
    return j;
  }
  fs::path dir_;
};

TEST_F(ExportTest, OpenCvYamlReadsBackWithFileStorage) {
  const ExportCalibration c = SampleCalibration();
  const std::string yaml = ToOpenCvYaml(c);
  cv::FileStorage fs(yaml, cv::FileStorage::READ | cv::FileStorage::MEMORY);
  ASSERT_TRUE(fs.isOpened());
  EXPECT_EQ(static_cast<int>(fs["image_width"]), 1624);
  EXPECT_EQ(static_cast<int>(fs["image_height"]), 1234);
  cv::Mat k, d;
  fs["camera_matrix"] >> k;
  fs["distortion_coefficients"] >> d;
  ASSERT_EQ(k.rows, 3);
  ASSERT_EQ(k.cols, 3);
  EXPECT_EQ(k.at<double>(0, 0), c.intrinsics.fx_px);
  EXPECT_EQ(k.at<double>(1, 1), c.intrinsics.fy_px);
  EXPECT_EQ(k.at<double>(0, 2), c.intrinsics.cx_px);
  EXPECT_EQ(k.at<double>(1, 2), c.intrinsics.cy_px);
  EXPECT_EQ(k.at<double>(0, 1), 0.0);
  ASSERT_EQ(d.total(), 5u);
  const auto expected = c.intrinsics.Distortion();
  for (int i = 0; i < 5; ++i) EXPECT_EQ(d.at<double>(i), expected[i]) << i;
  EXPECT_EQ(static_cast<double>(fs["avg_reprojection_error"]), 0.0512);
  EXPECT_EQ(static_cast<std::string>(fs["method"]), "hybrid");
  EXPECT_EQ(static_cast<std::string>(fs["distortion_model"]), "opencv5");
  EXPECT_EQ(static_cast<int>(fs["fisheye"]), 0);
}

// Every model, read as an OpenCV user would: cv::FileStorage, the fisheye flag choosing
// cv::fisheye::projectPoints (with alpha = K(0, 1) / K(0, 0), so the fisheye case carries a
// skew) or cv::projectPoints (which ignores K(0, 1): the pinhole cases have skew 0).
TEST_F(ExportTest, OpenCvYamlProjectsLikeOurModelForEveryModel) {
  for (const LensModel model : kEveryModel) {
    SCOPED_TRACE(LensModelName(model));
    ExportCalibration c = CalibrationOfModel(model);
    if (model == LensModel::kFisheye) c.intrinsics.skew_px = 0.35;
    ASSERT_TRUE(CheckModelValidity(c.intrinsics, c.image_size).valid);
    const std::vector<Eigen::Vector3d> points = PointsOverTheImage(c);
    cv::FileStorage fs(ToOpenCvYaml(c), cv::FileStorage::READ | cv::FileStorage::MEMORY);
    ASSERT_TRUE(fs.isOpened());
    EXPECT_EQ(static_cast<std::string>(fs["distortion_model"]), LensModelName(model));
    const int fisheye = static_cast<int>(fs["fisheye"]);
    EXPECT_EQ(fisheye, model == LensModel::kFisheye ? 1 : 0);
    cv::Mat k, d;
    fs["camera_matrix"] >> k;
    fs["distortion_coefficients"] >> d;
    ASSERT_EQ(k.rows, 3);
    ASSERT_EQ(k.cols, 3);
    EXPECT_EQ(d.rows, 1);
    ASSERT_EQ(d.cols, NumDistortionCoefficients(model));
    const std::vector<double> expected = c.intrinsics.Distortion();
    for (int i = 0; i < d.cols; ++i) EXPECT_EQ(d.at<double>(i), expected[i]) << i;
    std::vector<cv::Point3d> object;
    for (const Eigen::Vector3d& p : points) object.emplace_back(p.x(), p.y(), p.z());
    std::vector<cv::Point2d> image;
    if (fisheye == 1) {
      const double alpha = k.at<double>(0, 1) / k.at<double>(0, 0);
      cv::fisheye::projectPoints(object, image, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), k, d,
                                 alpha);
    } else {
      cv::projectPoints(object, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), k, d, image);
    }
    std::vector<Eigen::Vector2d> theirs;
    for (const cv::Point2d& q : image) theirs.emplace_back(q.x, q.y);
    EXPECT_LT(MaxDifferencePx(c, points, theirs,
                              fisheye == 1 ? "opencv (cv::fisheye::projectPoints)"
                                           : "opencv (cv::projectPoints)"),
              kAgreementPx);
  }
}

TEST_F(ExportTest, RosCameraInfoParsesAsYamlWithEveryField) {
  if (const std::string why = PythonMissing("yaml"); !why.empty()) GTEST_SKIP() << why;
  ExportCalibration c = SampleCalibration();
  c.intrinsics.skew_px = 0.25;  // written as it is into K and P
  std::string yaml, error;
  ASSERT_TRUE(ToRosCameraInfoYaml(c, "line3/manta_g201", &yaml, &error)) << error;
  const fs::path file = Write("camera.yaml", yaml);
  // Prints the parsed document with each value's Python type, so an int/float/str mix-up
  // (YAML 1.1 reads "1e-05" as a string) fails here.
  const json j = RunPython(R"(
import json, sys, yaml
doc = yaml.safe_load(open(sys.argv[1]))
def typed(v):
    if isinstance(v, dict): return {k: typed(x) for k, x in v.items()}
    if isinstance(v, list): return [typed(x) for x in v]
    return {"type": type(v).__name__, "value": v}
print(json.dumps(typed(doc)))
)",
                           file.string());
  ASSERT_TRUE(j.is_object());
  EXPECT_EQ(j["image_width"], (json{{"type", "int"}, {"value", 1624}}));
  EXPECT_EQ(j["image_height"], (json{{"type", "int"}, {"value", 1234}}));
  EXPECT_EQ(j["camera_name"], (json{{"type", "str"}, {"value", "line3/manta_g201"}}));
  EXPECT_EQ(j["distortion_model"], (json{{"type", "str"}, {"value", "plumb_bob"}}));
  auto matrix = [&](const char* key, int rows, int cols, const std::vector<double>& data) {
    SCOPED_TRACE(key);
    ASSERT_TRUE(j.contains(key));
    const json& m = j[key];
    EXPECT_EQ(m["rows"]["value"], rows);
    EXPECT_EQ(m["cols"]["value"], cols);
    ASSERT_EQ(m["data"].size(), data.size());
    for (size_t i = 0; i < data.size(); ++i) {
      EXPECT_EQ(m["data"][i]["type"], "float") << i;
      EXPECT_EQ(m["data"][i]["value"].get<double>(), data[i]) << i;  // shortest round trip
    }
  };
  const auto& k = c.intrinsics;
  matrix("camera_matrix", 3, 3, {k.fx_px, 0.25, k.cx_px, 0, k.fy_px, k.cy_px, 0, 0, 1});
  matrix("distortion_coefficients", 1, 5, {k.k1, k.k2, k.p1, k.p2, k.k3});
  matrix("rectification_matrix", 3, 3, {1, 0, 0, 0, 1, 0, 0, 0, 1});
  matrix("projection_matrix", 3, 4,
         {k.fx_px, 0.25, k.cx_px, 0, 0, k.fy_px, k.cy_px, 0, 0, 0, 1, 0});
  EXPECT_EQ(j.size(), 8u) << j.dump();
}

TEST_F(ExportTest, RosCameraNameMustBeARosName) {
  std::string yaml, error;
  EXPECT_FALSE(ToRosCameraInfoYaml(SampleCalibration(), "", &yaml, &error));
  EXPECT_NE(error.find("camera_name ''"), std::string::npos) << error;
  EXPECT_FALSE(ToRosCameraInfoYaml(SampleCalibration(), "a: b", &yaml, &error));
  EXPECT_NE(error.find("camera_name 'a: b': must be"), std::string::npos) << error;
  EXPECT_TRUE(yaml.empty());
}

// Every model ROS has, read as ROS's Python tools would (PyYAML), projected with the
// function image_geometry uses for its distortion_model: cv2.projectPoints for plumb_bob and
// rational_polynomial, cv2.fisheye.projectPoints for equidistant.
TEST_F(ExportTest, RosCameraInfoProjectsLikeOurModelForEveryRosModel) {
  if (const std::string why = PythonMissing("yaml"); !why.empty()) GTEST_SKIP() << why;
  if (const std::string why = PythonMissing("cv2", "python3-opencv"); !why.empty()) {
    GTEST_SKIP() << why;
  }
  const std::pair<LensModel, const char*> cases[] = {{LensModel::kOpenCv5, "plumb_bob"},
                                                     {LensModel::kRational, "rational_polynomial"},
                                                     {LensModel::kFisheye, "equidistant"}};
  for (const auto& [model, ros_name] : cases) {
    SCOPED_TRACE(LensModelName(model));
    const ExportCalibration c = CalibrationOfModel(model);
    ASSERT_TRUE(CheckModelValidity(c.intrinsics, c.image_size).valid);
    EXPECT_STREQ(ExportedModelName(ExportFormat::kRos, model), ros_name);
    std::string yaml, error;
    ASSERT_TRUE(ToRosCameraInfoYaml(c, "camera", &yaml, &error)) << error;
    const std::vector<Eigen::Vector3d> points = PointsOverTheImage(c);
    const fs::path file = Write("camera.yaml", yaml);
    const fs::path points_file = Write("points.json", PointsJson(points).dump());
    const json j = RunPython(R"(
import json, sys
import numpy as np
import cv2, yaml
doc = yaml.safe_load(open(sys.argv[1]))
K = np.array(doc["camera_matrix"]["data"], dtype=float).reshape(3, 3)
D = np.array(doc["distortion_coefficients"]["data"], dtype=float)
p = np.array(json.load(open(sys.argv[2])), dtype=float).reshape(-1, 1, 3)
model = doc["distortion_model"]
if model == "equidistant":
    q, _ = cv2.fisheye.projectPoints(p, np.zeros((3, 1)), np.zeros((3, 1)), K, D)
elif model in ("plumb_bob", "rational_polynomial"):
    q, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, D)
else:
    sys.exit("unknown distortion_model " + model)
print(json.dumps({"distortion_model": model, "cols": doc["distortion_coefficients"]["cols"],
                  "D": D.tolist(), "q": q.reshape(-1, 2).tolist()}))
)",
                             file.string() + " " + points_file.string());
    ASSERT_TRUE(j.is_object());
    EXPECT_EQ(j["distortion_model"], ros_name);
    EXPECT_EQ(j["cols"], NumDistortionCoefficients(model));
    EXPECT_EQ(j["D"], json(c.intrinsics.Distortion()));
    EXPECT_LT(MaxDifferencePx(c, points, PointsFromJson(j["q"]),
                              std::string("ros ") + ros_name + " (PyYAML, cv2)"),
              kAgreementPx);
  }
}

TEST_F(ExportTest, RosRefusesThinPrism) {
  const ExportCalibration c = CalibrationOfModel(LensModel::kThinPrism);
  EXPECT_EQ(ExportedModelName(ExportFormat::kRos, LensModel::kThinPrism), nullptr);
  std::string yaml, error;
  EXPECT_FALSE(ToRosCameraInfoYaml(c, "camera", &yaml, &error));
  EXPECT_EQ(error,
            "lens model thin_prism has no ROS camera_info distortion_model (ROS's "
            "camera_calibration_parsers and image_geometry know plumb_bob, rational_polynomial "
            "and equidistant, none with OpenCV's thin prism terms): export it as opencv or "
            "mrcal, or calibrate with --model rational (rational_polynomial) for ROS");
  EXPECT_TRUE(yaml.empty());
}

// Every model mrcal has, loaded and projected by mrcal itself.
TEST_F(ExportTest, MrcalModelLoadsAndProjectsLikeOurModelForEveryMrcalModel) {
  if (const std::string why = PythonMissing("mrcal"); !why.empty()) GTEST_SKIP() << why;
  const std::pair<LensModel, const char*> cases[] = {{LensModel::kOpenCv5, "LENSMODEL_OPENCV5"},
                                                     {LensModel::kRational, "LENSMODEL_OPENCV8"},
                                                     {LensModel::kThinPrism, "LENSMODEL_OPENCV12"}};
  for (const auto& [model, lensmodel] : cases) {
    SCOPED_TRACE(LensModelName(model));
    const ExportCalibration c = CalibrationOfModel(model);
    ASSERT_TRUE(CheckModelValidity(c.intrinsics, c.image_size).valid);
    EXPECT_STREQ(ExportedModelName(ExportFormat::kMrcal, model), lensmodel);
    std::string text, error;
    ASSERT_TRUE(ToMrcalCameraModel(c, &text, &error)) << error;
    const std::vector<Eigen::Vector3d> points = PointsOverTheImage(c);
    const fs::path file = Write("camera.cameramodel", text);
    const fs::path points_file = Write("points.json", PointsJson(points).dump());
    const json j = RunPython(R"(
import json, sys
import numpy as np
import mrcal
m = mrcal.cameramodel(sys.argv[1])
lensmodel, intrinsics = m.intrinsics()
q = mrcal.project(np.array(json.load(open(sys.argv[2])), dtype=float), lensmodel, intrinsics)
print(json.dumps({"lensmodel": lensmodel, "intrinsics": intrinsics.tolist(),
                  "num_params": mrcal.lensmodel_num_params(lensmodel),
                  "imagersize": [int(v) for v in m.imagersize()],
                  "extrinsics": m.extrinsics_rt_fromref().tolist(), "q": q.tolist()}))
)",
                             file.string() + " " + points_file.string());
    ASSERT_TRUE(j.is_object());
    EXPECT_EQ(j["lensmodel"], lensmodel);
    EXPECT_EQ(j["imagersize"], json::array({c.image_size.width, c.image_size.height}));
    EXPECT_EQ(j["extrinsics"], json::array({0, 0, 0, 0, 0, 0}));
    const auto& k = c.intrinsics;
    json intrinsics = json::array({k.fx_px, k.fy_px, k.cx_px, k.cy_px});
    for (const double v : k.Distortion()) intrinsics.push_back(v);
    EXPECT_EQ(j["intrinsics"], intrinsics);
    EXPECT_EQ(j["num_params"], 4 + NumDistortionCoefficients(model));
    EXPECT_LT(MaxDifferencePx(c, points, PointsFromJson(j["q"]),
                              std::string("mrcal ") + lensmodel + " (mrcal.project)"),
              kAgreementPx);
  }
}

TEST_F(ExportTest, MrcalRefusesFisheye) {
  ExportCalibration c = CalibrationOfModel(LensModel::kFisheye);
  c.intrinsics.skew_px = 0.3;  // the model is what is refused, first
  EXPECT_EQ(ExportedModelName(ExportFormat::kMrcal, LensModel::kFisheye), nullptr);
  std::string model, error;
  EXPECT_FALSE(ToMrcalCameraModel(c, &model, &error));
  EXPECT_EQ(error,
            "lens model fisheye (cv::fisheye's Kannala-Brandt) has no mrcal lens model (mrcal "
            "has LENSMODEL_OPENCV5, 8 and 12 of OpenCV's, none of cv::fisheye's): calibrate "
            "with --model rational (LENSMODEL_OPENCV8) or thin_prism (LENSMODEL_OPENCV12) to "
            "export to mrcal, or export this one as opencv or ros (equidistant)");
  EXPECT_TRUE(model.empty());
}

TEST_F(ExportTest, MrcalRefusesSkew) {
  ExportCalibration c = SampleCalibration();
  c.intrinsics.skew_px = 0.3;
  std::string model, error;
  EXPECT_FALSE(ToMrcalCameraModel(c, &model, &error));
  EXPECT_NE(error.find("skew = 0.3 px: mrcal's LENSMODEL_OPENCV5 has no skew term"),
            std::string::npos)
      << error;
  EXPECT_TRUE(model.empty());
  c = CalibrationOfModel(LensModel::kRational);
  c.intrinsics.skew_px = -0.25;
  EXPECT_FALSE(ToMrcalCameraModel(c, &model, &error));
  EXPECT_NE(error.find("skew = -0.25 px: mrcal's LENSMODEL_OPENCV8 has no skew term"),
            std::string::npos)
      << error;
  EXPECT_TRUE(model.empty());
}

TEST_F(ExportTest, ExportedModelNames) {
  EXPECT_STREQ(ExportedModelName(ExportFormat::kOpenCv, LensModel::kOpenCv5), "opencv5");
  EXPECT_STREQ(ExportedModelName(ExportFormat::kOpenCv, LensModel::kRational), "rational");
  EXPECT_STREQ(ExportedModelName(ExportFormat::kOpenCv, LensModel::kThinPrism), "thin_prism");
  EXPECT_STREQ(ExportedModelName(ExportFormat::kOpenCv, LensModel::kFisheye), "fisheye");
  EXPECT_STREQ(ExportedModelName(ExportFormat::kRos, LensModel::kOpenCv5), "plumb_bob");
  EXPECT_STREQ(ExportedModelName(ExportFormat::kRos, LensModel::kRational), "rational_polynomial");
  EXPECT_EQ(ExportedModelName(ExportFormat::kRos, LensModel::kThinPrism), nullptr);
  EXPECT_STREQ(ExportedModelName(ExportFormat::kRos, LensModel::kFisheye), "equidistant");
  EXPECT_STREQ(ExportedModelName(ExportFormat::kMrcal, LensModel::kOpenCv5), "LENSMODEL_OPENCV5");
  EXPECT_STREQ(ExportedModelName(ExportFormat::kMrcal, LensModel::kRational), "LENSMODEL_OPENCV8");
  EXPECT_STREQ(ExportedModelName(ExportFormat::kMrcal, LensModel::kThinPrism),
               "LENSMODEL_OPENCV12");
  EXPECT_EQ(ExportedModelName(ExportFormat::kMrcal, LensModel::kFisheye), nullptr);
}

TEST_F(ExportTest, FormatNames) {
  ExportFormat f;
  for (const auto& [name, format] :
       {std::pair{"opencv", ExportFormat::kOpenCv}, std::pair{"ros", ExportFormat::kRos},
        std::pair{"mrcal", ExportFormat::kMrcal}}) {
    ASSERT_TRUE(ParseExportFormat(name, &f)) << name;
    EXPECT_EQ(f, format);
    EXPECT_STREQ(ExportFormatName(f), name);
  }
  EXPECT_FALSE(ParseExportFormat("ROS", &f));
  EXPECT_FALSE(ParseExportFormat("", &f));
}

TEST_F(ExportTest, ReadsTheCalibrationResultDocument) {
  // A document as calibrate writes it.
  CalibrationResult r;
  r.termination = CalibrationTermination::kConverged;
  r.usable = true;
  r.method = CalibrationMethod::kLm;
  r.image_size = {640, 480};
  r.intrinsics = SampleCalibration().intrinsics;
  r.free_parameters = {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"};
  r.rms_px = 0.25;
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(json(r), &doc, &error)) << error;
  const ExportCalibration c = ExportCalibrationFromDocument(doc);
  EXPECT_EQ(c.image_size, (ImageSize{640, 480}));
  EXPECT_EQ(c.intrinsics.ToArray(), r.intrinsics.ToArray());
  EXPECT_EQ(c.rms_px, 0.25);
  EXPECT_EQ(c.method, "lm");
  std::string text;
  ASSERT_TRUE(ExportCalibrationAs(c, ExportFormat::kMrcal, "", &text, &error)) << error;
  EXPECT_NE(text.find("'imagersize': [640, 480]"), std::string::npos) << text;
}

TEST_F(ExportTest, TheDocumentsModelReachesEveryFormat) {
  for (const LensModel model : kEveryModel) {
    SCOPED_TRACE(LensModelName(model));
    const ExportCalibration from = CalibrationOfModel(model);
    CalibrationResult r;
    r.termination = CalibrationTermination::kConverged;
    r.usable = true;
    r.method = CalibrationMethod::kLm;
    r.image_size = from.image_size;
    r.intrinsics = from.intrinsics;
    r.initial_intrinsics = from.intrinsics;  // the document's "initial" is of the model too
    for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
      if (i != CameraIntrinsics::kSkew && ModelHasParam(model, i)) {
        r.free_parameters.push_back(CameraIntrinsics::kParamNames[i]);
      }
    }
    r.rms_px = 0.25;
    CalibrationDocument doc;
    std::string error;
    ASSERT_TRUE(CalibrationDocumentFromJson(json(r), &doc, &error)) << error;
    const ExportCalibration c = ExportCalibrationFromDocument(doc);
    EXPECT_EQ(c.intrinsics.model, model);
    EXPECT_EQ(c.intrinsics.ToArray(), from.intrinsics.ToArray());
    for (const ExportFormat format :
         {ExportFormat::kOpenCv, ExportFormat::kRos, ExportFormat::kMrcal}) {
      SCOPED_TRACE(ExportFormatName(format));
      std::string text;
      const char* name = ExportedModelName(format, model);
      ASSERT_EQ(ExportCalibrationAs(c, format, "camera", &text, &error), name != nullptr) << error;
      if (name == nullptr) {
        EXPECT_NE(error.find(std::string("lens model ") + LensModelName(model)), std::string::npos)
            << error;
        continue;
      }
      const std::string line = format == ExportFormat::kMrcal
                                   ? std::string("'lensmodel':  '") + name + "'"
                                   : std::string("distortion_model: ") + name + "\n";
      EXPECT_NE(text.find(line), std::string::npos) << text;
    }
  }
}

}  // namespace
}  // namespace calibd
