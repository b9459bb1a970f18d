// Export formats read back by the tools that consume them: OpenCV's FileStorage, a YAML parser
// (PyYAML, as ROS's Python tools use) and mrcal's own Python module, which must project
// points where our camera model does.
#include "core/export.h"

#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/calibration.h"
#include "core/calibration_document.h"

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

// Empty when /usr/bin/python3 can import `module`, otherwise why not.
std::string PythonMissing(const std::string& module) {
  if (::access(kPython, X_OK) != 0) return std::string(kPython) + " is not installed";
  if (RunCommand(std::string(kPython) + " -c 'import " + module + "' 2>/dev/null").status != 0) {
    return std::string(kPython) + " cannot import " + module + " (Debian package python3-" +
           module + ")";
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

TEST_F(ExportTest, MrcalModelLoadsAndProjectsLikeOurModel) {
  if (const std::string why = PythonMissing("mrcal"); !why.empty()) GTEST_SKIP() << why;
  const ExportCalibration c = SampleCalibration();
  std::string model, error;
  ASSERT_TRUE(ToMrcalCameraModel(c, &model, &error)) << error;
  const fs::path file = Write("camera.cameramodel", model);
  // Points over the whole field of view, some near the image corners where distortion is
  // largest, at several depths.
  json points = json::array();
  std::vector<Eigen::Vector2d> ours;
  for (const double x : {-0.45, -0.2, 0.0, 0.1, 0.46}) {
    for (const double y : {-0.34, 0.0, 0.05, 0.35}) {
      const Eigen::Vector3d p(x * 1500.0, y * 1500.0, 1500.0 + 100 * x);
      points.push_back({p.x(), p.y(), p.z()});
      ours.push_back(Project(c.intrinsics, p));
    }
  }
  const fs::path points_file = Write("points.json", points.dump());
  const json j = RunPython(R"(
import json, sys
import numpy as np
import mrcal
m = mrcal.cameramodel(sys.argv[1])
lensmodel, intrinsics = m.intrinsics()
q = mrcal.project(np.array(json.load(open(sys.argv[2])), dtype=float), lensmodel, intrinsics)
print(json.dumps({"lensmodel": lensmodel, "intrinsics": intrinsics.tolist(),
                  "imagersize": [int(v) for v in m.imagersize()],
                  "extrinsics": m.extrinsics_rt_fromref().tolist(), "q": q.tolist()}))
)",
                           file.string() + " " + points_file.string());
  ASSERT_TRUE(j.is_object());
  EXPECT_EQ(j["lensmodel"], "LENSMODEL_OPENCV5");
  EXPECT_EQ(j["imagersize"], json::array({1624, 1234}));
  EXPECT_EQ(j["extrinsics"], json::array({0, 0, 0, 0, 0, 0}));
  const auto& k = c.intrinsics;
  EXPECT_EQ(j["intrinsics"],
            json::array({k.fx_px, k.fy_px, k.cx_px, k.cy_px, k.k1, k.k2, k.p1, k.p2, k.k3}));
  ASSERT_EQ(j["q"].size(), ours.size());
  for (size_t i = 0; i < ours.size(); ++i) {
    EXPECT_NEAR(j["q"][i][0].get<double>(), ours[i].x(), 1e-6) << "point " << i;
    EXPECT_NEAR(j["q"][i][1].get<double>(), ours[i].y(), 1e-6) << "point " << i;
  }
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

}  // namespace
}  // namespace calibd
