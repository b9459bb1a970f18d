// calibd_render_sequence: renders a hand-held capture sequence (tools/render/handheld_sequence.h)
// as a folder of frames with per-frame ground truth, for `calibd calibrate --replay`.
//
//   calibd_render_sequence --out DIR [--poses 8] [--seed 1] [--hold 8] [--move 12]
//       [--away-probability 0.25] [--scale 1.0] [--tremor 0] [--defocus 0] [--distinct 0]
//       [--charuco 0] [--noise 2] [--fps 30]
//
// Writes DIR/frame000000.png ... (8-bit grey, lossless) and DIR/sequence_truth.json:
//   {"camera": {...}, "image_size": {...}, "board": {...}, "fps",
//    "frames": [{"file", "index", "timestamp_s", "moving", "in_view", "hold", "motion_px",
//                "blur_sigma_px", "defocused", "rvec", "tvec_mm"}]}   (pose at exposure start)
// --scale renders the seed camera (Manta G-201) at a fraction of its resolution.
// --tremor PX: hand tremor during holds (RMS px); --defocus P: probability that a hold is out
// of focus; --distinct 1: poses no two of which are near-duplicates by the capture
// scheduler's default novelty rule (tools/render/capture_experiment.h).
// --charuco 1: the default ChArUco board (12x9 squares of 30 mm, 22 mm DICT_5X5_1000 markers;
// its inner corners are the default 11x8 chessboard's) held at the poses of the ChArUco test
// set (PartialCharucoPoses), the first --poses of them in the order: the image centre, its
// four corners (top-left, top-right, bottom-left, bottom-right), the middles of its edges, the
// rest; the board runs partly out of the image; "board" in the truth is
// then the ChArUco definition. --noise: the frames' Gaussian noise sigma, grey levels. --fps:
// the recording's frame rate (timestamps and the tremor's period in frames).
// Its PNGs are written at compression 9.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "tools/render/capture_experiment.h"
#include "tools/render/handheld_sequence.h"

namespace {

int Fail(const std::string& message) {
  std::fprintf(stderr, "calibd_render_sequence: %s\n", message.c_str());
  return 2;
}

bool ParseDouble(const std::string& text, double* out) {
  char* end = nullptr;
  *out = std::strtod(text.c_str(), &end);
  return !text.empty() && end == text.c_str() + text.size() && std::isfinite(*out);
}

}  // namespace

int main(int argc, char** argv) {
  using namespace calibd;
  std::map<std::string, std::string> args;
  for (int i = 1; i < argc; ++i) {
    const std::string key = argv[i];
    if (key == "--help" || key == "-h") {
      std::printf(
          "usage: calibd_render_sequence --out DIR [--poses 8] [--seed 1] [--hold 8] "
          "[--move 12]\n  [--away-probability 0.25] [--scale 1.0] [--tremor 0] [--defocus 0] "
          "[--distinct 0]\n  [--charuco 0] [--noise 2] [--fps 30]\n");
      return 0;
    }
    if (key.rfind("--", 0) != 0 || i + 1 >= argc) {
      return Fail("unexpected argument '" + key + "' (options take a value; see --help)");
    }
    args[key.substr(2)] = argv[++i];
  }
  for (const auto& [key, value] : args) {
    if (key != "out" && key != "poses" && key != "seed" && key != "hold" && key != "move" &&
        key != "away-probability" && key != "scale" && key != "tremor" && key != "defocus" &&
        key != "distinct" && key != "charuco" && key != "noise" && key != "fps") {
      return Fail("unknown option --" + key);
    }
  }
  if (!args.count("out")) return Fail("--out DIR is required");
  // Every option but --out is a number.
  std::map<std::string, double> values;
  for (const auto& [key, value] : args) {
    if (key == "out") continue;
    if (!ParseDouble(value, &values[key])) {
      return Fail("--" + key + " '" + value + "': not a number");
    }
  }
  auto number = [&](const char* key, double fallback) {
    const auto it = values.find(key);
    return it == values.end() ? fallback : it->second;
  };
  const double poses = number("poses", 8), seed = number("seed", 1), hold = number("hold", 8),
               move = number("move", 12), away = number("away-probability", 0.25),
               scale = number("scale", 1.0), tremor = number("tremor", 0.0),
               defocus = number("defocus", 0.0), distinct = number("distinct", 0.0),
               charuco = number("charuco", 0.0), noise = number("noise", 2.0),
               fps = number("fps", 30.0);
  if (!(fps >= 1.0 && fps <= 1000.0)) return Fail("--fps must be in [1, 1000]");
  if (!(noise >= 0.0 && noise <= 50.0)) return Fail("--noise must be in [0, 50]");
  if (!(scale > 0.1 && scale <= 1.0)) return Fail("--scale must be in (0.1, 1]");
  CameraIntrinsics camera = MantaG201Camera();
  ImageSize size = MantaG201ImageSize();
  camera.fx_px *= scale;
  camera.fy_px *= scale;
  camera.cx_px = (camera.cx_px + 0.5) * scale - 0.5;
  camera.cy_px = (camera.cy_px + 0.5) * scale - 0.5;
  size.width = static_cast<int>(std::lround(size.width * scale));
  size.height = static_cast<int>(std::lround(size.height * scale));
  const BoardSpec board;
  HandheldSequenceOptions o;
  o.num_poses = static_cast<int>(poses);
  o.seed = o.views.seed = o.render.seed = static_cast<std::uint64_t>(seed);
  o.hold_frames = static_cast<int>(hold);
  o.move_frames = static_cast<int>(move);
  o.out_of_view_probability = away;
  o.tremor_px = tremor;
  o.defocus_probability = defocus;
  o.render.noise_sigma = noise;
  o.fps = fps;
  if (charuco != 0.0) {
    o.charuco = CharucoBoardSpec();
    const std::vector<Pose> set = PartialCharucoPoses(camera, size, *o.charuco);
    if (!(o.num_poses >= 1 && o.num_poses <= static_cast<int>(set.size()))) {
      return Fail("--poses with --charuco must be in [1, " + std::to_string(set.size()) + "]");
    }
    // The centre, the four image corners, the middles of the four edges, the rest.
    std::vector<int> order = {0, 5, 6, 7, 8, 1, 2, 3, 4};
    for (int k = 9; k < static_cast<int>(set.size()); ++k) order.push_back(k);
    o.poses.clear();
    for (int k = 0; k < o.num_poses; ++k) o.poses.push_back(set[order[k]]);
  } else if (distinct != 0.0) {
    std::string error;
    o.poses = DistinctPoses(camera, size, board, o.views, o.num_poses, CaptureSchedulerOptions(),
                            1.3, o.render.margin_squares, &error);
    if (o.poses.empty()) return Fail(error);
  }
  HandheldSequence seq(camera, size, board, o);
  if (!seq.error().empty()) return Fail(seq.error());
  const std::filesystem::path dir(args["out"]);
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return Fail("cannot create '" + dir.string() + "': " + ec.message());
  nlohmann::json frames = nlohmann::json::array();
  for (int i = 0; i < seq.NumFrames(); ++i) {
    char name[32];
    std::snprintf(name, sizeof(name), "frame%06d.png", i);
    // ChArUco: the smallest PNG (the chessboard sequences keep OpenCV's default, so their
    // bundled bytes regenerate identically).
    const std::vector<int> png =
        o.charuco ? std::vector<int>{cv::IMWRITE_PNG_COMPRESSION, 9} : std::vector<int>{};
    if (!cv::imwrite((dir / name).string(), seq.Render(i), png)) {
      return Fail("cannot write '" + (dir / name).string() + "'");
    }
    const auto& f = seq.frames()[i];
    frames.push_back(
        {{"file", name},
         {"index", f.index},
         {"timestamp_s", f.timestamp_s},
         {"moving", f.moving},
         {"in_view", f.in_view},
         {"hold", f.hold},
         {"motion_px", f.motion_px},
         {"blur_sigma_px", f.blur_sigma_px},
         {"defocused", f.defocused},
         {"rvec", {f.pose_start.rvec.x(), f.pose_start.rvec.y(), f.pose_start.rvec.z()}},
         {"tvec_mm",
          {f.pose_start.tvec_mm.x(), f.pose_start.tvec_mm.y(), f.pose_start.tvec_mm.z()}}});
  }
  const auto c = camera;
  nlohmann::json doc = {{"camera",
                         {{"fx", c.fx_px},
                          {"fy", c.fy_px},
                          {"skew", c.skew_px},
                          {"cx", c.cx_px},
                          {"cy", c.cy_px},
                          {"k1", c.k1},
                          {"k2", c.k2},
                          {"p1", c.p1},
                          {"p2", c.p2},
                          {"k3", c.k3}}},
                        {"image_size", size},
                        {"board", o.charuco ? nlohmann::json(*o.charuco) : nlohmann::json(board)},
                        {"fps", o.fps},
                        {"frames", frames}};
  std::ofstream out(dir / "sequence_truth.json");
  out << doc.dump(1) << "\n";
  if (!out) return Fail("cannot write sequence_truth.json");
  std::printf("wrote %d frames to %s\n", seq.NumFrames(), dir.string().c_str());
  return 0;
}
