// `calibd calibrate --replay`: the real binary over a rendered hand-held
// recording (half the Manta's resolution, rendered at test time from fixed
// seeds), checked against the recording's per-frame ground truth.
#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "core/calibration_document.h"
#include "core/model_comparison.h"
#include "tests/commands/calibd_process.h"
#include "tests/support/test_data_cache.h"
#include "tools/render/handheld_sequence.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

using testing::CommandRun;

CommandRun Calibd(const std::string& args) { return testing::RunCalibd("calibrate " + args); }

class CalibrateReplayTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ =
        new fs::path(fs::temp_directory_path() / ("calibd_replay_" + std::to_string(::getpid())));
    fs::create_directories(*dir_);
    CameraIntrinsics camera = MantaG201Camera();
    camera.fx_px /= 2;
    camera.fy_px /= 2;
    camera.cx_px = (camera.cx_px + 0.5) / 2 - 0.5;
    camera.cy_px = (camera.cy_px + 0.5) / 2 - 0.5;
    HandheldSequenceOptions o;
    o.num_poses = 5;
    o.views.seed = o.seed = o.render.seed = 3;
    o.hold_frames = 7;
    o.move_frames = 6;
    o.out_of_view_probability = 0.3;
    o.out_of_view_frames = 2;
    o.render.supersample = 2;
    o.render.edge_samples = 55;
    o.render.num_time_samples = 4;
    HandheldSequence seq(camera, {812, 617}, BoardSpec(), o);
    ASSERT_TRUE(seq.error().empty()) << seq.error();
    truth_ = new std::vector<HandheldFrameTruth>(seq.frames());
    // The frames are rendered once for every case (tests/support/test_data_cache.h), read only.
    in_ = new fs::path(
        calibd::testing::CachedTestData("calibrate_replay_frames", [&seq](const fs::path& in) {
          for (int i = 0; i < seq.NumFrames(); ++i) {
            char name[32];
            std::snprintf(name, sizeof(name), "frame%04d.png", i);
            cv::imwrite((in / name).string(), seq.Render(i));
          }
        }));
    ASSERT_FALSE(in_->empty());
  }
  static void TearDownTestSuite() {
    fs::remove_all(*dir_);
    delete dir_;
    delete in_;
    delete truth_;
  }
  static fs::path* dir_;  // this process's outputs
  static fs::path* in_;   // the rendered frames, shared
  static std::vector<HandheldFrameTruth>* truth_;
};
fs::path* CalibrateReplayTest::dir_ = nullptr;
fs::path* CalibrateReplayTest::in_ = nullptr;
std::vector<HandheldFrameTruth>* CalibrateReplayTest::truth_ = nullptr;

TEST_F(CalibrateReplayTest, KeepsOnlyStillViewsAndReportsTheCapture) {
  const fs::path out = *dir_ / "result.json";
  const CommandRun r =
      Calibd("--replay " + in_->string() +
             " --board 11x8 --square-mm 30 --method lm --quiet --out " + out.string());
  // 12: written, but 4 or 5 views fail the quality gate (it wants 10).
  ASSERT_EQ(r.status, 12) << r.output;
  std::ifstream in(out);
  const nlohmann::json doc = nlohmann::json::parse(in);
  EXPECT_EQ(doc.at("verdict"), "fail");
  const auto& capture = doc.at("capture");
  EXPECT_EQ(capture.at("frames_seen").get<int>(), static_cast<int>(truth_->size()));
  const int kept = capture.at("kept").get<int>();
  EXPECT_GE(kept, 4);
  EXPECT_LE(kept, 5);
  int total = kept;
  for (const char* reason :
       {"moving", "blurred", "duplicate", "no_board", "border", "detection_failed"}) {
    total += capture.at("rejected").at(reason).get<int>();
  }
  EXPECT_EQ(total, static_cast<int>(truth_->size()));
  EXPECT_GT(capture.at("rejected").at("moving").get<int>(), 0);
  EXPECT_FALSE(capture.at("ready").get<bool>());  // 5 views are too few
  EXPECT_FALSE(capture.at("missing").empty());
  EXPECT_GT(capture.at("coverage").get<double>(), 0.0);
  // "views" lists only the kept frames, each with its reason, and none of them
  // moves.
  ASSERT_EQ(doc.at("views").size(), static_cast<size_t>(kept));
  std::set<int> holds;
  for (const auto& v : doc.at("views")) {
    EXPECT_TRUE(v.at("used").get<bool>());
    EXPECT_FALSE(v.at("reason").get<std::string>().empty());
    const int frame = v.at("frame").get<int>();
    char name[32];
    std::snprintf(name, sizeof(name), "frame%04d.png", frame);
    EXPECT_EQ(v.at("image").get<std::string>(), name);
    const HandheldFrameTruth& t = truth_->at(frame);
    EXPECT_FALSE(t.moving) << name;
    EXPECT_GE(t.hold, 0) << name;
    EXPECT_TRUE(holds.insert(t.hold).second) << "hold " << t.hold << " kept twice";
  }
  EXPECT_LT(doc.at("rms_px").get<double>(), 0.05);
}

// The bundled recording (replay_data/handheld_seed3: four poses held with tremor, one out of
// focus, two moves out of view), against its sequence_truth.json.
TEST(CalibrateReplayBundled, KeepsOneViewPerInFocusHoldAndSaysWhatIsMissing) {
  const fs::path dir = CALIBD_SOURCE_DIR "/replay_data/handheld_seed3";
  std::ifstream truth_in(dir / "sequence_truth.json");
  ASSERT_TRUE(truth_in) << dir;
  const nlohmann::json truth = nlohmann::json::parse(truth_in);
  const auto& frames = truth.at("frames");
  std::set<int> in_focus_holds;
  for (const auto& f : frames) {
    if (f.at("hold").get<int>() >= 0 && !f.at("defocused").get<bool>()) {
      in_focus_holds.insert(f.at("hold").get<int>());
    }
  }
  ASSERT_EQ(in_focus_holds.size(), 3u);  // the recording's design: one hold of four defocused

  const fs::path out =
      fs::temp_directory_path() / ("calibd_bundled_" + std::to_string(::getpid()) + ".json");
  const CommandRun r =
      Calibd("--replay " + dir.string() +
             " --board 11x8 --square-mm 30 --method lm --quiet --out " + out.string());
  ASSERT_EQ(r.status, 12) << r.output;  // written; 4 views fail the quality gate
  std::ifstream in(out);
  const nlohmann::json doc = nlohmann::json::parse(in);
  fs::remove(out);
  fs::path yaml = out;
  fs::remove(yaml.replace_extension(".yaml"));

  const auto& capture = doc.at("capture");
  EXPECT_EQ(capture.at("frames_seen").get<size_t>(), frames.size());
  std::set<int> kept_holds;
  for (const auto& v : doc.at("views")) {
    const auto& t = frames.at(v.at("frame").get<size_t>());
    EXPECT_EQ(v.at("image").get<std::string>(), t.at("file").get<std::string>());
    EXPECT_FALSE(t.at("moving").get<bool>()) << t.at("file");
    EXPECT_FALSE(t.at("defocused").get<bool>()) << t.at("file");
    EXPECT_TRUE(t.at("in_view").get<bool>()) << t.at("file");
    EXPECT_TRUE(kept_holds.insert(t.at("hold").get<int>()).second) << t.at("file");
  }
  EXPECT_EQ(kept_holds, in_focus_holds);
  EXPECT_EQ(capture.at("kept").get<size_t>(), in_focus_holds.size());
  const auto& rejected = capture.at("rejected");
  EXPECT_GE(rejected.at("blurred").get<int>(), 1);  // the out-of-focus hold
  EXPECT_GT(rejected.at("moving").get<int>(), 0);
  EXPECT_GT(rejected.at("no_board").get<int>(), 0);  // out of view
  // Three views are not ready; what is missing is named.
  EXPECT_FALSE(capture.at("ready").get<bool>());
  const auto& missing = capture.at("missing");
  EXPECT_NE(std::find(missing.begin(), missing.end(), "region r0c0 (top-left corner)"),
            missing.end())
      << missing.dump();
  EXPECT_EQ(doc.at("verdict").get<std::string>(), "fail");
}

// The bundled ChArUco recording (replay_data/charuco_seed1: the board held at the image
// centre and then pushed past each of the image's four corners), against its truth: the
// scheduler keeps partial views, the guidance asks for each image corner until it is covered,
// and the calibration of the kept views is close to the true camera.
TEST(CalibrateReplayBundled, CharucoPartialViewsFromTheImageCorners) {
  const fs::path dir = CALIBD_SOURCE_DIR "/replay_data/charuco_seed1";
  std::ifstream truth_in(dir / "sequence_truth.json");
  ASSERT_TRUE(truth_in) << dir;
  const nlohmann::json truth = nlohmann::json::parse(truth_in);
  const auto& frames = truth.at("frames");
  const fs::path out =
      fs::temp_directory_path() / ("calibd_charuco_" + std::to_string(::getpid()) + ".json");
  const CommandRun r = Calibd("--replay " + dir.string() +
                              " --target charuco --squares 12x9 --square-mm 30 --marker-mm 22 "
                              "--dictionary DICT_5X5_1000 --fps 20 --method lm --out " +
                              out.string());
  ASSERT_TRUE(r.status == 0 || r.status == 12) << r.output;
  std::ifstream in(out);
  const nlohmann::json doc = nlohmann::json::parse(in);
  fs::remove(out);
  fs::path yaml = out;
  fs::remove(yaml.replace_extension(".yaml"));

  // Kept: one view per hold, none moving, most of them partial (ids, fewer than 88 corners).
  const auto& views = doc.at("views");
  ASSERT_GE(views.size(), 4u) << r.output;
  std::set<int> holds;
  int partial = 0;
  for (const auto& v : views) {
    const auto& t = frames.at(v.at("frame").get<size_t>());
    EXPECT_FALSE(t.at("moving").get<bool>()) << t.at("file");
    EXPECT_TRUE(holds.insert(t.at("hold").get<int>()).second) << t.at("file");
    ASSERT_TRUE(v.contains("corner_ids")) << v.dump();
    EXPECT_EQ(v.at("corner_ids").size(), v.at("corners_px").size());
    partial += v.at("corner_ids").size() < 88u;
  }
  EXPECT_GE(partial, 3);

  // The guidance (printed before the first frame and after each kept view) names the image's
  // corners, each until a kept view covers it: holds 1-4 are the top-left, top-right,
  // bottom-left and bottom-right corners.
  std::vector<std::string> guidance;
  std::vector<std::string> lines;
  for (size_t a = 0, b; a < r.output.size(); a = b + 1) {
    b = r.output.find('\n', a);
    if (b == std::string::npos) b = r.output.size();
    lines.push_back(r.output.substr(a, b - a));
  }
  for (const auto& line : lines) {
    if (line.rfind("guidance: ", 0) == 0) guidance.push_back(line);
  }
  ASSERT_GE(guidance.size(), 2u) << r.output;
  EXPECT_NE(guidance[0].find("push the board past the top-left corner of the image"),
            std::string::npos)
      << guidance[0];
  const char* corner_names[] = {"top-left", "top-right", "bottom-left", "bottom-right"};
  std::set<std::string> covered;
  for (const auto& line : lines) {
    if (line.rfind("guidance: ", 0) == 0) {
      // Every corner this guidance names is one not yet covered.
      for (const char* c : corner_names) {
        if (line.find(std::string(c) + " corner") != std::string::npos) {
          EXPECT_EQ(covered.count(c), 0u) << line;
        }
      }
      continue;
    }
    const size_t at = line.find(" kept ");
    if (at == std::string::npos) continue;
    // "<frame fed>   kept <frame kept>: <what it added>"
    const std::string file = line.substr(at + 6, line.find(':', at) - (at + 6));
    for (const auto& f : frames) {
      if (f.at("file") != file) continue;
      const int hold = f.at("hold").get<int>();
      if (hold >= 1 && hold <= 4) covered.insert(corner_names[hold - 1]);
    }
  }
  EXPECT_EQ(covered.size(), 4u) << r.output;

  // The calibration against the true camera, over the whole image.
  const auto& c = truth.at("camera");
  CameraIntrinsics true_camera;
  true_camera.fx_px = c.at("fx");
  true_camera.fy_px = c.at("fy");
  true_camera.skew_px = c.at("skew");
  true_camera.cx_px = c.at("cx");
  true_camera.cy_px = c.at("cy");
  true_camera.k1 = c.at("k1");
  true_camera.k2 = c.at("k2");
  true_camera.p1 = c.at("p1");
  true_camera.p2 = c.at("p2");
  true_camera.k3 = c.at("k3");
  CalibrationDocument result;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(doc, &result, &error)) << error;
  const ImageSize size = truth.at("image_size").get<ImageSize>();
  const ProjectionDifferenceByRegion d =
      CompareProjectionsByRegion(result.intrinsics, true_camera, size);
  // Five views (154 corners) pin the focal length to about 0.9 px (0.12%): the error is what
  // the calibration's own uncertainty says it may be (its projection std over the image,
  // aligned as CompareProjections aligns), not the figure of a full capture.
  const double std_px =
      doc.at("uncertainty").at("projection").at("aligned_std_mean_px").get<double>();
  std::printf(
      "charuco replay: %zu views kept (%d partial), vs truth %.4f px rms over the image, "
      "%.4f px on the outer ring; reported projection std %.4f px (mean, aligned)\n",
      views.size(), partial, d.whole.rms_px, d.outer_ring.rms_px, std_px);
  EXPECT_LT(d.whole.rms_px, 3.0 * std_px);
  EXPECT_LT(d.whole.rms_px, 1.0);
  EXPECT_LT(d.outer_ring.rms_px, 1.5);
}

TEST_F(CalibrateReplayTest, BadReplayArgumentsAreUsageErrors) {
  const std::string in = in_->string();
  const std::string out = (*dir_ / "bad.json").string();
  CommandRun r =
      Calibd("--replay " + in + " --images " + in + " --board 11x8 --square-mm 30 --out " + out);
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("--images and --replay exclude each other"), std::string::npos)
      << r.output;
  r = Calibd("--images " + in + " --fps 30 --board 11x8 --square-mm 30 --out " + out);
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("--fps goes with --replay"), std::string::npos) << r.output;
  // The bounds of the config's camera.fps, both sides (frame i is at i / fps s).
  for (const char* fps : {"0", "1e-10", "0.0099", "10000.5", "inf", "nan"}) {
    r = Calibd("--replay " + in + " --fps " + fps + " --board 11x8 --square-mm 30 --out " + out);
    EXPECT_EQ(r.status, 2) << fps;
    EXPECT_NE(r.output.find("--fps '" + std::string(fps) + "': must be a number in [0.01, 10000]"),
              std::string::npos)
        << r.output;
  }
  r = Calibd("--replay /nonexistent/dir --board 11x8 --square-mm 30 --out " + out);
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("--replay '/nonexistent/dir': no such directory"), std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(out));
}

}  // namespace
}  // namespace calibd
