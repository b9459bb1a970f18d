// `calibd export` as a user runs it: the real binary, its exit status, its one-line errors,
// and the file it leaves (or does not leave) on disk.
#include <gtest/gtest.h>

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/calibration.h"
#include "tests/commands/calibd_process.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using testing::CommandRun;

CommandRun Export(const std::string& args) { return testing::RunCalibd("export " + args); }

class ExportCommandTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("calibd_export_cli_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_ / "out");
    WriteCalibration(0.0);
  }
  void TearDown() override { fs::remove_all(dir_); }

  // A result document as calibrate writes it.
  void WriteCalibration(double skew_px) {
    CalibrationResult r;
    r.termination = CalibrationTermination::kConverged;
    r.usable = true;
    r.method = CalibrationMethod::kHybrid;
    r.image_size = {1624, 1234};
    r.intrinsics.fx_px = 1710.5;
    r.intrinsics.fy_px = 1708.25;
    r.intrinsics.skew_px = skew_px;
    r.intrinsics.cx_px = 812.0;
    r.intrinsics.cy_px = 617.5;
    r.intrinsics.k1 = -0.21;
    r.intrinsics.k2 = 0.16;
    r.free_parameters = {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"};
    r.rms_px = 0.05;
    std::ofstream(Calibration()) << nlohmann::json(r).dump(2);
  }
  std::string Calibration() const { return (dir_ / "result.json").string(); }
  std::string Out(const std::string& name) const { return (dir_ / "out" / name).string(); }
  std::string Read(const std::string& path) const {
    std::stringstream s;
    s << std::ifstream(path).rdbuf();
    return s.str();
  }
  size_t NumOutFiles() const {
    return std::distance(fs::directory_iterator(dir_ / "out"), fs::directory_iterator());
  }
  fs::path dir_;
};

TEST_F(ExportCommandTest, OpenCv) {
  const CommandRun r =
      Export("--calibration " + Calibration() + " --format opencv --out " + Out("camera.yaml"));
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("wrote " + Out("camera.yaml") + " (opencv, 1624x1234"), std::string::npos)
      << r.output;
  cv::FileStorage fs(Out("camera.yaml"), cv::FileStorage::READ);
  ASSERT_TRUE(fs.isOpened());
  cv::Mat k;
  fs["camera_matrix"] >> k;
  EXPECT_EQ(k.at<double>(0, 0), 1710.5);
  EXPECT_EQ(static_cast<int>(fs["image_width"]), 1624);
  EXPECT_EQ(static_cast<std::string>(fs["method"]), "hybrid");
  EXPECT_EQ(NumOutFiles(), 1u);  // no temporary left behind
}

TEST_F(ExportCommandTest, RosWithCameraName) {
  const CommandRun r = Export("--calibration " + Calibration() + " --format ros --out " +
                              Out("camera_info.yaml") + " --camera-name manta_g201");
  ASSERT_EQ(r.status, 0) << r.output;
  const std::string text = Read(Out("camera_info.yaml"));
  EXPECT_NE(text.find("camera_name: manta_g201\n"), std::string::npos) << text;
  EXPECT_NE(text.find("distortion_model: plumb_bob\n"), std::string::npos) << text;
  EXPECT_NE(text.find("  data: [1710.5, 0.0, 812.0, 0.0, 1708.25, 617.5, 0.0, 0.0, 1.0]\n"),
            std::string::npos)
      << text;
}

TEST_F(ExportCommandTest, RosDefaultCameraName) {
  const CommandRun r =
      Export("--calibration " + Calibration() + " --format ros --out " + Out("c.yaml"));
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(Read(Out("c.yaml")).find("camera_name: camera\n"), std::string::npos);
}

TEST_F(ExportCommandTest, Mrcal) {
  const CommandRun r = Export("--calibration " + Calibration() + " --format mrcal --out " +
                              Out("camera.cameramodel"));
  ASSERT_EQ(r.status, 0) << r.output;
  const std::string text = Read(Out("camera.cameramodel"));
  EXPECT_NE(text.find("'lensmodel':  'LENSMODEL_OPENCV5'"), std::string::npos) << text;
  EXPECT_NE(text.find("'intrinsics': [1710.5, 1708.25, 812.0, 617.5, -0.21, 0.16, 0.0, 0.0, 0.0]"),
            std::string::npos)
      << text;
}

TEST_F(ExportCommandTest, MrcalRefusesSkewAndWritesNothing) {
  WriteCalibration(0.5);
  const CommandRun r = Export("--calibration " + Calibration() + " --format mrcal --out " +
                              Out("camera.cameramodel"));
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("calibd export: cannot export '" + Calibration() +
                          "' as mrcal: intrinsics skew = 0.5 px: mrcal's LENSMODEL_OPENCV5 has no "
                          "skew term"),
            std::string::npos)
      << r.output;
  EXPECT_EQ(NumOutFiles(), 0u);
}

TEST_F(ExportCommandTest, UnknownFormat) {
  const CommandRun r =
      Export("--calibration " + Calibration() + " --format colmap --out " + Out("x"));
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("calibd export: --format 'colmap': must be one of opencv, ros, mrcal"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("usage: calibd export"), std::string::npos);
  EXPECT_EQ(NumOutFiles(), 0u);
}

TEST_F(ExportCommandTest, UsageErrors) {
  CommandRun r = Export("--format ros --out " + Out("x"));
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("calibd export: missing --calibration"), std::string::npos) << r.output;
  r = Export("--calibration " + Calibration() + " --format opencv --out " + Out("x") +
             " --camera-name a");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("--camera-name goes with --format ros"), std::string::npos) << r.output;
  r = Export("--calibration " + Calibration() + " --format ros --out " + Out("x") +
             " --camera-name 'a b'");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("camera_name 'a b': must be"), std::string::npos) << r.output;
  r = Export("--calibration");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("option --calibration needs a value"), std::string::npos) << r.output;
  EXPECT_EQ(NumOutFiles(), 0u);
}

TEST_F(ExportCommandTest, UnreadableCalibration) {
  const std::string missing = (dir_ / "nope.json").string();
  CommandRun r = Export("--calibration " + missing + " --format opencv --out " + Out("x"));
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("calibd export: --calibration '" + missing + "'"), std::string::npos)
      << r.output;
  std::ofstream(Calibration()) << "{\"schema\": \"calibd.calibration/1\", ";
  r = Export("--calibration " + Calibration() + " --format opencv --out " + Out("x"));
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("calibd export: --calibration '" + Calibration() + "'"),
            std::string::npos)
      << r.output;
  std::ofstream(Calibration()) << "{\"schema\": \"calibd.calibration/1\", \"usable\": false}";
  r = Export("--calibration " + Calibration() + " --format opencv --out " + Out("x"));
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("usable"), std::string::npos) << r.output;
  EXPECT_EQ(NumOutFiles(), 0u);
}

TEST_F(ExportCommandTest, MissingOutputDirectory) {
  const std::string out = (dir_ / "no_such_dir" / "c.yaml").string();
  const CommandRun r = Export("--calibration " + Calibration() + " --format opencv --out " + out);
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("--out '" + out + "': directory"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace calibd
