// `calibd export` as a user runs it: the real binary, its exit status, its one-line errors,
// and the file it leaves (or does not leave) on disk.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

#include "core/calibration.h"
#include "core/export.h"
#include "tests/commands/calibd_process.h"
#include "tools/render/board_renderer.h"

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
  // A result document of `model`: opencv5 as above, the others the renderer's lenses
  // (rational and thin_prism its wide-angle one, thin_prism with thin prism terms; fisheye
  // its fisheye), every coefficient of the model free.
  void WriteCalibrationOfModel(LensModel model) {
    CalibrationResult r;
    r.termination = CalibrationTermination::kConverged;
    r.usable = true;
    r.method = CalibrationMethod::kLm;
    r.image_size = MantaG201ImageSize();
    r.intrinsics = model == LensModel::kFisheye ? FisheyeCamera() : WideAngleCamera();
    if (model == LensModel::kOpenCv5) {
      r.intrinsics = CameraIntrinsics::FromOpenCv(LensModel::kOpenCv5, r.intrinsics.CameraMatrix(),
                                                  {-0.21, 0.16, 1e-4, -2e-4, -0.02});
    } else if (model == LensModel::kThinPrism) {
      r.intrinsics.model = LensModel::kThinPrism;
      r.intrinsics.s1 = 1.2e-3;
      r.intrinsics.s2 = -2.5e-4;
      r.intrinsics.s3 = -8.0e-4;
      r.intrinsics.s4 = 1.5e-4;
    }
    for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
      if (i != CameraIntrinsics::kSkew && ModelHasParam(model, i)) {
        r.free_parameters.push_back(CameraIntrinsics::kParamNames[i]);
      }
    }
    r.initial_intrinsics = r.intrinsics;  // the document's "initial" is of the model too
    r.rms_px = 0.12;
    intrinsics_ = r.intrinsics;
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
  CameraIntrinsics intrinsics_;  // of WriteCalibrationOfModel's document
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

constexpr LensModel kEveryModel[] = {LensModel::kOpenCv5, LensModel::kRational,
                                     LensModel::kThinPrism, LensModel::kFisheye};

// Every model to every format: the file names the model the format's way (with the model's
// number of coefficients), or the refusal names the model and the format and leaves nothing.
TEST_F(ExportCommandTest, EveryModelToEveryFormat) {
  struct Expected {
    LensModel model;
    const char* opencv;
    const char* ros;    // nullptr: refused
    const char* mrcal;  // nullptr: refused
  };
  const Expected cases[] = {
      {LensModel::kOpenCv5, "opencv5", "plumb_bob", "LENSMODEL_OPENCV5"},
      {LensModel::kRational, "rational", "rational_polynomial", "LENSMODEL_OPENCV8"},
      {LensModel::kThinPrism, "thin_prism", nullptr, "LENSMODEL_OPENCV12"},
      {LensModel::kFisheye, "fisheye", "equidistant", nullptr}};
  for (const Expected& e : cases) {
    const std::string model = LensModelName(e.model);
    SCOPED_TRACE(model);
    WriteCalibrationOfModel(e.model);
    const int n = NumDistortionCoefficients(e.model);

    CommandRun r =
        Export("--calibration " + Calibration() + " --format opencv --out " + Out(model + ".yaml"));
    ASSERT_EQ(r.status, 0) << r.output;
    EXPECT_NE(r.output.find("(opencv, 1624x1234, model " + model + " as distortion_model " +
                            e.opencv + ", fx "),
              std::string::npos)
        << r.output;
    cv::FileStorage yaml(Out(model + ".yaml"), cv::FileStorage::READ);
    ASSERT_TRUE(yaml.isOpened());
    EXPECT_EQ(static_cast<std::string>(yaml["distortion_model"]), e.opencv);
    EXPECT_EQ(static_cast<int>(yaml["fisheye"]), e.model == LensModel::kFisheye ? 1 : 0);
    cv::Mat d;
    yaml["distortion_coefficients"] >> d;
    EXPECT_EQ(d.rows, 1);
    EXPECT_EQ(d.cols, n);

    r = Export("--calibration " + Calibration() + " --format ros --out " + Out(model + ".ros"));
    if (e.ros != nullptr) {
      ASSERT_EQ(r.status, 0) << r.output;
      EXPECT_NE(r.output.find("model " + model + " as distortion_model " + e.ros),
                std::string::npos)
          << r.output;
      const std::string text = Read(Out(model + ".ros"));
      EXPECT_NE(text.find(std::string("distortion_model: ") + e.ros + "\n"), std::string::npos)
          << text;
      EXPECT_NE(
          text.find("distortion_coefficients:\n  rows: 1\n  cols: " + std::to_string(n) + "\n"),
          std::string::npos)
          << text;
    } else {
      EXPECT_EQ(r.status, 1);
      EXPECT_NE(r.output.find("calibd export: cannot export '" + Calibration() +
                              "' as ros: lens model " + model +
                              " has no ROS camera_info distortion_model (ROS's "
                              "camera_calibration_parsers and image_geometry know plumb_bob, "
                              "rational_polynomial and equidistant"),
                std::string::npos)
          << r.output;
      EXPECT_FALSE(fs::exists(Out(model + ".ros")));
    }

    r = Export("--calibration " + Calibration() + " --format mrcal --out " +
               Out(model + ".cameramodel"));
    if (e.mrcal != nullptr) {
      ASSERT_EQ(r.status, 0) << r.output;
      EXPECT_NE(r.output.find("model " + model + " as lensmodel " + e.mrcal), std::string::npos)
          << r.output;
      const std::string text = Read(Out(model + ".cameramodel"));
      EXPECT_NE(text.find(std::string("'lensmodel':  '") + e.mrcal + "'"), std::string::npos)
          << text;
      const auto& k = intrinsics_;
      std::string intrinsics = "'intrinsics': [" + nlohmann::json(k.fx_px).dump() + ", " +
                               nlohmann::json(k.fy_px).dump() + ", ";
      EXPECT_NE(text.find(intrinsics), std::string::npos) << text;
      // fx fy cx cy and the model's coefficients.
      const size_t start = text.find("'intrinsics': [");
      const size_t end = text.find(']', start);
      ASSERT_NE(start, std::string::npos);
      const std::string list = text.substr(start, end - start);
      EXPECT_EQ(std::count(list.begin(), list.end(), ','), 4 + n - 1) << list;
    } else {
      EXPECT_EQ(r.status, 1);
      EXPECT_NE(r.output.find("calibd export: cannot export '" + Calibration() +
                              "' as mrcal: lens model " + model +
                              " (cv::fisheye's Kannala-Brandt) has no mrcal lens model"),
                std::string::npos)
          << r.output;
      EXPECT_NE(r.output.find("calibrate with --model rational (LENSMODEL_OPENCV8) or "
                              "thin_prism (LENSMODEL_OPENCV12)"),
                std::string::npos)
          << r.output;
      EXPECT_FALSE(fs::exists(Out(model + ".cameramodel")));
    }
  }
}

// The file calibd export writes, read back by OpenCV, projects where the document's model
// does, over the whole image (corners included), for every model.
TEST_F(ExportCommandTest, OpenCvFileProjectsLikeTheDocumentForEveryModel) {
  for (const LensModel model : kEveryModel) {
    SCOPED_TRACE(LensModelName(model));
    WriteCalibrationOfModel(model);
    const std::string out = Out(std::string(LensModelName(model)) + ".yaml");
    const CommandRun r = Export("--calibration " + Calibration() + " --format opencv --out " + out);
    ASSERT_EQ(r.status, 0) << r.output;
    cv::FileStorage yaml(out, cv::FileStorage::READ);
    ASSERT_TRUE(yaml.isOpened());
    cv::Mat k, d;
    yaml["camera_matrix"] >> k;
    yaml["distortion_coefficients"] >> d;
    const ImageSize size = MantaG201ImageSize();
    std::vector<cv::Point3d> object;
    std::vector<Eigen::Vector2d> ours;
    for (int iv = 0; iv <= 4; ++iv) {
      for (int iu = 0; iu <= 4; ++iu) {
        const Eigen::Vector2d uv(iu * (size.width - 1.0) / 4, iv * (size.height - 1.0) / 4);
        Eigen::Vector2d xy;
        ASSERT_TRUE(Unproject(intrinsics_, uv, &xy)) << uv.transpose();
        const Eigen::Vector3d p(xy.x() * 900.0, xy.y() * 900.0, 900.0);
        object.emplace_back(p.x(), p.y(), p.z());
        ours.push_back(Project(intrinsics_, p));
      }
    }
    std::vector<cv::Point2d> image;
    if (static_cast<int>(yaml["fisheye"]) == 1) {
      cv::fisheye::projectPoints(object, image, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), k, d);
    } else {
      cv::projectPoints(object, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), k, d, image);
    }
    ASSERT_EQ(image.size(), ours.size());
    for (size_t i = 0; i < ours.size(); ++i) {
      EXPECT_NEAR(image[i].x, ours[i].x(), 1e-4) << i;
      EXPECT_NEAR(image[i].y, ours[i].y(), 1e-4) << i;
    }
  }
}

TEST_F(ExportCommandTest, UsageNamesWhatEachFormatCarries) {
  const CommandRun r = Export("--help");
  EXPECT_EQ(r.status, 0) << r.output;
  for (const char* text :
       {"--format opencv  OpenCV FileStorage YAML", "every\n                   model",
        "opencv5 as plumb_bob", "rational_polynomial", "fisheye as equidistant", "not thin_prism",
        "opencv5 as LENSMODEL_OPENCV5", "rational as\n                   LENSMODEL_OPENCV8",
        "thin_prism as LENSMODEL_OPENCV12", "not fisheye"}) {
    EXPECT_NE(r.output.find(text), std::string::npos) << text << "\n" << r.output;
  }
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
