// What the capture scheduler's choice of views is worth: rendered hand-held sequences with a
// known camera (tools/render/handheld_sequence.h: holds with hand tremor, some out of focus,
// motion-blurred moves, some moves out of view) go through the capture path as the daemon
// runs it (tools/render/capture_experiment.h), and four view sets of the same sequence are
// calibrated side by side:
//  - kept:      the views the scheduler kept (corners averaged over the still window);
//  - stillest:  hand-picked, the least-smeared frame of every in-focus hold (ground truth);
//  - middle:    hand-picked, the middle frame of every in-focus hold;
//  - every:     every frame in which the board was detected.
// Each is fitted by plain LM without outlier rejection (what the set itself is worth), and
// `every` and `kept` also by LM with the default outlier rejection. The figure is the
// projection difference against the true camera over the whole image (rms px,
// core/model_comparison.h, rotation absorbed), one row per sequence, then the medians and the
// per-sequence ratios.
//
//   build/bench/capture_accuracy_bench [--seeds 1-8] [--poses 10] [--tremor 0.15]
//       [--defocus 0.15] [--scale 0.5] [--hold 7] [--move 10] [--distinct] [--verbose]
// --distinct: poses no two of which are near-duplicates by the scheduler's novelty rule
// (tools/render/capture_experiment.h DistinctPoses), as an operator following the guidance
// would show; without it, the generator's poses, some of which are near-duplicates.
// --fine: render with the renderer's default (finer) pixel integration instead of the tests'
// cheaper settings.
// --verbose: per hold, what became of each frame (and its true smear, px).
// Not a Google Benchmark: it measures accuracy, not time.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "core/calibration.h"
#include "core/model_comparison.h"
#include "tools/render/capture_experiment.h"

namespace calibd {
namespace {

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n == 0 ? NAN : (n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]));
}

double ErrorPx(const CalibrationData& data, bool outliers, const CameraIntrinsics& truth) {
  CalibrationOptions o;
  o.method = CalibrationMethod::kLm;
  o.outliers.enabled = outliers;
  const CalibrationResult r = Calibrate(data, o);
  if (!r.usable) return NAN;
  return CompareProjections(r.intrinsics, truth, data.image_size).rms_px;
}

int Usage(const char* message) {
  std::fprintf(stderr,
               "capture_accuracy_bench: %s\nusage: capture_accuracy_bench [--seeds A-B] "
               "[--poses N] [--tremor PX] [--defocus P] [--scale S] [--hold N] [--move N]\n",
               message);
  return 2;
}

}  // namespace
}  // namespace calibd

int main(int argc, char** argv) {
  using namespace calibd;
  int seed_first = 1, seed_last = 8, poses = 10, hold = 7, move = 10;
  double tremor = 0.15, defocus = 0.15, scale = 0.5;
  bool verbose = false, distinct = false, fine = false;
  for (int i = 1; i < argc; ++i) {
    const std::string key = argv[i];
    if (key == "--verbose" || key == "--distinct" || key == "--fine") {
      (key == "--verbose" ? verbose : key == "--fine" ? fine : distinct) = true;
      continue;
    }
    if (i + 1 >= argc) return Usage(("option " + key + " needs a value").c_str());
    const std::string value = argv[++i];
    char* end = nullptr;
    if (key == "--seeds") {
      seed_first = static_cast<int>(std::strtol(value.c_str(), &end, 10));
      seed_last = *end == '-' ? static_cast<int>(std::strtol(end + 1, &end, 10)) : seed_first;
    } else if (key == "--poses") {
      poses = static_cast<int>(std::strtol(value.c_str(), &end, 10));
    } else if (key == "--hold") {
      hold = static_cast<int>(std::strtol(value.c_str(), &end, 10));
    } else if (key == "--move") {
      move = static_cast<int>(std::strtol(value.c_str(), &end, 10));
    } else if (key == "--tremor") {
      tremor = std::strtod(value.c_str(), &end);
    } else if (key == "--defocus") {
      defocus = std::strtod(value.c_str(), &end);
    } else if (key == "--scale") {
      scale = std::strtod(value.c_str(), &end);
    } else {
      return Usage(("unknown option " + key).c_str());
    }
    if (end == value.c_str() || *end != '\0') {
      return Usage(("bad value '" + value + "' for " + key).c_str());
    }
  }
  if (seed_last < seed_first || poses < 1 || !(scale > 0.0 && scale <= 1.0)) {
    return Usage("need seeds A <= B, poses >= 1, scale in (0, 1]");
  }

  CameraIntrinsics camera = MantaG201Camera();
  const ImageSize full = MantaG201ImageSize();
  const ImageSize size{static_cast<int>(std::lround(full.width * scale)),
                       static_cast<int>(std::lround(full.height * scale))};
  camera.fx_px *= scale;
  camera.fy_px *= scale;
  camera.cx_px = (camera.cx_px + 0.5) * scale - 0.5;
  camera.cy_px = (camera.cy_px + 0.5) * scale - 0.5;
  std::printf("%dx%d, %d poses, hold %d, move %d frames, tremor %.2f px, defocus p %.2f\n",
              size.width, size.height, poses, hold, move, tremor, defocus);
  std::printf(
      "projection difference vs truth, rms px (LM; +rej = with outlier rejection)\n"
      "seed holds kept  |   kept  stillest   middle    every | kept+rej every+rej | stillest of "
      "kept holds | every: views moving defocused smeared\n");
  std::map<std::string, std::vector<double>> col;
  std::vector<double> kept_over_stillest, kept_over_same, every_over_kept, everyrej_over_keptrej;
  int violations = 0;
  for (int seed = seed_first; seed <= seed_last; ++seed) {
    HandheldSequenceOptions o;
    o.num_poses = poses;
    o.views.seed = o.seed = o.render.seed = static_cast<std::uint64_t>(seed);
    o.hold_frames = hold;
    o.move_frames = move;
    o.out_of_view_probability = 0.25;
    o.out_of_view_frames = 3;
    o.tremor_px = tremor;
    o.defocus_probability = defocus;
    if (!fine) {  // the tests' cheaper pixels; --fine: the renderer's defaults
      o.render.supersample = 2;
      o.render.edge_samples = 55;
      o.render.num_time_samples = 4;
    }
    if (distinct) {
      std::string error;
      o.poses = DistinctPoses(camera, size, BoardSpec(), o.views, poses, CaptureSchedulerOptions(),
                              1.3, o.render.margin_squares, &error);
      if (o.poses.empty()) {
        std::printf("%4d skipped: %s\n", seed, error.c_str());
        continue;
      }
    }
    HandheldSequence seq(camera, size, BoardSpec(), o);
    if (!seq.error().empty()) {  // the generator could not place a pose: no sequence
      std::printf("%4d skipped: %s\n", seed, seq.error().c_str());
      continue;
    }
    const CaptureExperiment e = RunCaptureExperiment(seq);
    // Ground-truth checks the tests make, counted here too.
    for (const auto& v : e.scheduler->kept()) {
      const HandheldFrameTruth& f = seq.frames()[v.frame_id];
      if (f.moving || f.defocused || !f.in_view || f.motion_px > 0.25) {
        ++violations;
        std::printf("  kept frame %llu: moving %d, defocused %d, in view %d, smear %.3f px\n",
                    static_cast<unsigned long long>(v.frame_id), f.moving, f.defocused, f.in_view,
                    f.motion_px);
      }
    }
    if (verbose) {
      // Per hold: its truth and what became of its frames.
      std::map<int, std::string> lines;
      for (const auto& f : seq.frames()) {
        if (f.hold < 0) continue;
        std::string& line = lines[f.hold];
        if (line.empty()) {
          char head[96];
          std::snprintf(head, sizeof(head), "  hold %2d%s:", f.hold,
                        f.defocused ? " defocused" : "");
          line = head;
        }
        char cell[64];
        std::snprintf(cell, sizeof(cell), " %s(%.2f)",
                      e.frame_kept[f.index] ? "KEPT" : RejectReasonName(e.frame_reason[f.index]),
                      f.motion_px);
        line += cell;
      }
      for (const auto& [h, line] : lines) {
        const ViewDescriptor d =
            e.scheduler->Describe(TrueCorners(camera, seq.board(), seq.poses()[h]));
        std::printf("%s\n      at (%.2f, %.2f) size %.2f tilt %+.0f %+.0f\n", line.c_str(),
                    d.center_u, d.center_v, d.size, d.tilt_x_deg, d.tilt_y_deg);
      }
      for (const auto& v : e.scheduler->kept()) {
        std::printf("  kept frame %llu: %s\n", static_cast<unsigned long long>(v.frame_id),
                    v.reason.c_str());
      }
    }
    const CalibrationData kept = e.scheduler->ToCalibrationData();
    const double k = ErrorPx(kept, false, camera), s = ErrorPx(e.hand_stillest, false, camera),
                 m = ErrorPx(e.hand_middle, false, camera), a = ErrorPx(e.every, false, camera),
                 kr = ErrorPx(kept, true, camera), ar = ErrorPx(e.every, true, camera),
                 ss = ErrorPx(e.hand_stillest_same_holds, false, camera);
    std::printf(
        "%4d %5d %4zu  | %7.4f  %7.4f  %7.4f  %7.4f | %7.4f  %7.4f  | %7.4f %13s | %5zu %6d %9d "
        "%7d\n",
        seed, e.num_in_focus_holds, kept.views.size(), k, s, m, a, kr, ar, ss, "",
        e.every.views.size(), e.num_every_moving, e.num_every_defocused, e.num_every_smeared);
    std::fflush(stdout);
    col["kept"].push_back(k);
    col["stillest"].push_back(s);
    col["middle"].push_back(m);
    col["every"].push_back(a);
    col["kept+rej"].push_back(kr);
    col["every+rej"].push_back(ar);
    col["stillest_same"].push_back(ss);
    col["corner_kept"].push_back(e.kept_corner_rms_px);
    col["corner_stillest"].push_back(e.stillest_corner_rms_px);
    col["corner_middle"].push_back(e.middle_corner_rms_px);
    std::printf(
        "     corners vs truth, rms px: kept %.4f (%.1f frames averaged), stillest %.4f, "
        "middle %.4f\n",
        e.kept_corner_rms_px,
        [&] {
          double n = 0;
          for (const auto& v : e.scheduler->kept()) n += v.num_frames_averaged;
          return e.scheduler->kept().empty() ? 0.0 : n / e.scheduler->kept().size();
        }(),
        e.stillest_corner_rms_px, e.middle_corner_rms_px);
    kept_over_stillest.push_back(k / s);
    kept_over_same.push_back(k / ss);
    every_over_kept.push_back(a / k);
    everyrej_over_keptrej.push_back(ar / kr);
  }
  if (col["kept"].empty()) {
    std::printf("no sequence could be rendered\n");
    return 1;
  }
  std::printf("median           | %7.4f  %7.4f  %7.4f  %7.4f | %7.4f  %7.4f\n", Median(col["kept"]),
              Median(col["stillest"]), Median(col["middle"]), Median(col["every"]),
              Median(col["kept+rej"]), Median(col["every+rej"]));
  auto range = [](const std::vector<double>& v) {
    return std::pair{*std::min_element(v.begin(), v.end()), *std::max_element(v.begin(), v.end())};
  };
  const auto [ks_lo, ks_hi] = range(kept_over_stillest);
  const auto [ek_lo, ek_hi] = range(every_over_kept);
  const auto [er_lo, er_hi] = range(everyrej_over_keptrej);
  const auto [kss_lo, kss_hi] = range(kept_over_same);
  std::printf("corners vs truth, median rms px: kept %.4f, stillest %.4f, middle %.4f\n",
              Median(col["corner_kept"]), Median(col["corner_stillest"]),
              Median(col["corner_middle"]));
  std::printf("kept / stillest:        median %.2f, range %.2f-%.2f\n", Median(kept_over_stillest),
              ks_lo, ks_hi);
  std::printf("kept / stillest of the kept holds: median %.2f, range %.2f-%.2f (median %.4f px)\n",
              Median(kept_over_same), kss_lo, kss_hi, Median(col["stillest_same"]));
  std::printf("every / kept:           median %.1f, range %.2f-%.1f\n", Median(every_over_kept),
              ek_lo, ek_hi);
  std::printf("every+rej / kept+rej:   median %.2f, range %.2f-%.2f\n",
              Median(everyrej_over_keptrej), er_lo, er_hi);
  std::printf("kept frames that were moving, smeared > 0.25 px, defocused or out of view: %d\n",
              violations);
  return 0;
}
