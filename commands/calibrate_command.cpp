// `calibd calibrate`: the offline batch entry point.
//
//   calibd calibrate --images DIR --board 11x8 --square-mm 30 --out result.json
//                    [--method hybrid|qpso|paper|lm] [--particles 50] [--iterations 600]
//                    [--model auto|opencv5|rational|thin_prism|fisheye] [--seed N] [--threads N]
//                    [--quiet]
//
//   calibd calibrate --replay DIR --board 11x8 --square-mm 30 --out result.json [--fps 30] ...
//
//   calibd calibrate --images DIR --target charuco --squares 12x9 --square-mm 30 --marker-mm 22
//                    --dictionary DICT_5X5_1000 --out result.json ...
//
// With --target charuco every image is searched for the ChArUco board (core/charuco_detector.h):
// a view may hold any of its corners (partly out of the image, partly covered), each with its
// id, and the result's views carry "corner_ids" beside "corners_px" and its "board" the whole
// target definition. With --replay the capture scheduler takes those partial views too (a
// ChArUco scheduler: corners with ids, the board pushed partly out of the image).
//
// Reads every PNG/JPEG/PGM/TIFF in DIR in name order, detects the board, calibrates, prints a
// Table-1-style progress table, and writes result.json and result.yaml (OpenCV FileStorage)
// atomically, then the held-out error, the outliers rejected, the parameters fixed and the
// quality gate's verdict with its reasons. Exit status (commands/commands.h): 0 written and
// the verdict is "pass", 12 (kExitVerdictFail) written but the verdict is "fail" (a failing
// calibration is still written, as a candidate an operator can `report` on, so a script on
// the line tells it from a good one by the status alone), 1 runtime failure (nothing
// written), 2 usage error.
//
// --replay treats DIR as a recorded stream (frame i at i / fps seconds) and runs the capture
// scheduler over it the way the daemon does live (core/capture_scheduler.h: motion prefilter,
// detection, stillness window, sharpness gate, novelty): only the kept frames are calibrated
// and listed in "views" (each with the reason it was kept), and the document gains
// "capture": {frames_seen, kept, rejected: {moving, blurred, duplicate, no_board, border,
// detection_failed}, coverage, border_coverage, ready, missing: [...], next_pose}. It prints
// the guidance's next pose before the first frame and after every kept view ("guidance: ..."),
// as the daemon's status would show it to the operator.
#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "commands/arguments.h"
#include "commands/commands.h"
#include "commands/image_folder.h"
#include "core/board_detector.h"
#include "core/calibration.h"
#include "core/calibration_document.h"
#include "core/capture_scheduler.h"
#include "core/charuco_detector.h"
#include "core/export.h"
#include "runtime/atomic_file.h"
#include "runtime/thread_pool.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

constexpr const char* kUsage =
    "usage: calibd calibrate --images DIR --board COLSxROWS --square-mm MM --out FILE.json\n"
    "       calibd calibrate --replay DIR --board COLSxROWS --square-mm MM --out FILE.json\n"
    "                        [--fps 30]\n"
    "       calibd calibrate --images DIR --target charuco --squares XxY --square-mm MM\n"
    "                        --marker-mm MM --dictionary NAME --out FILE.json\n"
    "       calibd calibrate --replay DIR --target charuco ... --out FILE.json [--fps 30]\n"
    "                        [--method hybrid|qpso|paper|lm] [--particles N] [--iterations N]\n"
    "                        [--model auto|opencv5|rational|thin_prism|fisheye]\n"
    "                        [--seed N] [--threads N] [--paper-view N] [--quiet]\n"
    "  --model M        the lens model fitted (default opencv5: k1 k2 p1 p2 k3; rational adds\n"
    "                   k4 k5 k6, thin_prism also s1..s4, fisheye is cv::fisheye's k1..k4);\n"
    "                   the paper method fits opencv5 only; auto fits opencv5, fisheye,\n"
    "                   rational and thin_prism and keeps the simplest whose held-out error is\n"
    "                   not significantly worse than the best's (the table is printed)\n"
    "  --paper-view N   paper method: run QPSO on the N-th usable view only (0-based), as\n"
    "                   the seed paper did; the start still uses every view\n"
    "  --replay DIR     DIR is a recorded stream (frame i at i / fps s): the capture scheduler\n"
    "                   keeps the sharp, still, novel views, and only those are calibrated\n"
    "  --fps N          frame rate of the --replay recording, in [0.01, 10000] (default 30)\n"
    "  --target T       chessboard (default: --board, inner corners) or charuco (--squares,\n"
    "                   --marker-mm, --dictionary: OpenCV 4.6's layout and names; views may\n"
    "                   show any part of the board, with --images and --replay)\n"
    "exit status: 0 written, verdict pass; 12 written, verdict fail (the quality gate's\n"
    "reasons are printed); 1 runtime failure, nothing written; 2 usage error\n";

struct Args {
  std::string images;
  bool replay = false;
  double fps = 30.0;
  std::string out;
  TargetArgs target;
  CalibrationOptions calibration;
  bool select_model = false;  // --model auto
  int threads = 0;
  bool quiet = false;
};

const CommandLineSpec kSpec = {
    "calibrate",
    kUsage,
    {"--images", "--target", "--board", "--square-mm", "--squares", "--marker-mm", "--dictionary",
     "--out", "--method", "--particles", "--iterations", "--seed", "--threads", "--paper-view",
     "--replay", "--fps", "--model"},
    {"--quiet"},
    {},  // checked below, once --replay is resolved
    /*last_wins=*/true};

int UsageError(const std::string& message) { return calibd::UsageError(kSpec, message); }
int Failure(const std::string& message) { return calibd::Failure(kSpec, message); }

template <typename T>
bool ParseNumber(const std::string& text, T* out) {
  const char* end = text.data() + text.size();
  const auto [ptr, ec] = std::from_chars(text.data(), end, *out);
  return ec == std::errc() && ptr == end;
}

// Returns an error message, or nothing when the arguments parsed.
std::optional<std::string> ReadArgs(CommandLine values, Args* args) {
  args->quiet = values.Flag("--quiet");
  if (values.Has("--images") && values.Has("--replay")) {
    return std::string("--images and --replay exclude each other");
  }
  if (values.Has("--replay")) {
    args->replay = true;
    values.Set("--images", values.Value("--replay"));
  }
  for (const char* required : {"--images", "--out"}) {
    if (!values.Has(required)) return std::string("missing ") + required;
  }
  if (auto e = ReadTargetArgs(values, /*require_all=*/true, &args->target)) return e;
  args->images = values.Value("--images");
  if (values.Has("--fps")) {
    if (!args->replay) return std::string("--fps goes with --replay");
    double fps = 0;
    // The bound of the config's camera.fps: frame i is at i / fps s, which must stay finite.
    if (!ParseNumber(values.Value("--fps"), &fps) || !(fps >= 0.01 && fps <= 10000)) {
      return "--fps '" + values.Value("--fps") + "': must be a number in [0.01, 10000]";
    }
    args->fps = fps;
  }
  args->out = values.Value("--out");
  if (values.Has("--method") &&
      !ParseCalibrationMethod(values.Value("--method"), &args->calibration.method)) {
    return "--method '" + values.Value("--method") + "': must be one of hybrid, qpso, paper, lm";
  }
  if (values.Has("--model")) {
    const auto model = ParseLensModel(values.Value("--model"));
    if (values.Value("--model") == "auto") {
      args->select_model = true;
    } else if (!model) {
      return "--model '" + values.Value("--model") + "': must be one of auto, " +
             internal::NameList(kLensModelNames);
    } else {
      args->calibration.model = *model;
    }
  }
  if (args->calibration.method == CalibrationMethod::kPaper &&
      (args->select_model || args->calibration.model != LensModel::kOpenCv5)) {
    return std::string("--model ") +
           (args->select_model ? "auto" : LensModelName(args->calibration.model)) +
           ": the paper method fits opencv5 only";
  }
  auto int_option = [&](const char* name, auto* out, long long lo,
                        long long hi) -> std::optional<std::string> {
    if (!values.Has(name)) return std::nullopt;
    long long v = 0;
    if (!ParseNumber(values.Value(name), &v) || v < lo || v > hi) {
      return std::string(name) + " '" + values.Value(name) + "': must be an integer in [" +
             std::to_string(lo) + ", " + std::to_string(hi) + "]";
    }
    *out = static_cast<std::remove_pointer_t<decltype(out)>>(v);
    return std::nullopt;
  };
  if (auto e = int_option("--particles", &args->calibration.qpso.num_particles, 1, 100000))
    return e;
  if (auto e = int_option("--iterations", &args->calibration.qpso.max_iterations, 1, 100000))
    return e;
  if (auto e = int_option("--seed", &args->calibration.qpso.seed, 0, (1LL << 62))) return e;
  if (auto e = int_option("--threads", &args->threads, 0, 256)) return e;
  if (values.Has("--paper-view")) {
    int view = 0;
    if (auto e = int_option("--paper-view", &view, 0, 1000000)) return e;
    if (args->calibration.method != CalibrationMethod::kPaper) {
      return "--paper-view goes with --method paper";
    }
    args->calibration.paper_views = {view};
  }
  return std::nullopt;
}

// The seed's Table 1: parameters as rows, snapshots as columns.
void PrintTable1(const CalibrationResult& r) {
  static const char* kRows[] = {"alpha", "beta", "gamma", "u0", "v0", "k1", "k2", "p1", "p2"};
  static const int kIndex[] = {
      CameraIntrinsics::kFx, CameraIntrinsics::kFy, CameraIntrinsics::kSkew,
      CameraIntrinsics::kCx, CameraIntrinsics::kCy, CameraIntrinsics::kK1,
      CameraIntrinsics::kK2, CameraIntrinsics::kP1, CameraIntrinsics::kP2};
  std::vector<const HistoryEntry*> cols;
  for (const auto& h : r.history) {
    if (h.phase == "qpso") cols.push_back(&h);
  }
  if (cols.empty()) return;
  std::printf("\nTable 1 (%s): parameters every %s iterations\n%-10s",
              CalibrationMethodName(r.method), "100", "iteration");
  for (const auto* c : cols) std::printf(" %13d", c->iteration);
  std::printf("\n");
  for (int row = 0; row < 9; ++row) {
    std::printf("%-10s", kRows[row]);
    for (const auto* c : cols) std::printf(" %13.6g", c->params[kIndex[row]]);
    std::printf("\n");
  }
  std::printf("%-10s", "f [px^2]");
  for (const auto* c : cols) std::printf(" %13.6g", c->fitness_px2);
  int training_points = 0;
  for (int v : r.training_views) training_points += r.views[v].num_points;
  std::printf(
      "\n(f: sum of squared reprojection errors over the %zu training view(s), %d corners)\n",
      r.training_views.size(), training_points);
}

// What a line needs to act on: held-out error, outliers, fixed parameters, the verdict.
void PrintAssessment(const CalibrationResult& r) {
  if (r.validation.ok) {
    std::printf("held-out RMS %.4f px (leave-one-view-out) vs training %.4f px (x%.3f)\n",
                r.validation.held_out_rms_px, r.validation.training_rms_px,
                r.validation.training_rms_px > 0
                    ? r.validation.held_out_rms_px / r.validation.training_rms_px
                    : 0.0);
  }
  const OutlierResult& o = r.outliers;
  if (o.run && o.ok) {
    std::printf(
        "outliers: %zu of %d corners (%.2f%%) and %zu of %zu views rejected; noise sigma "
        "%.4f px, corner threshold %.4f px; RMS %.4f px before, %.4f px after\n",
        o.corners.size(), o.num_corners_considered, 100.0 * o.CornerFraction(), o.views.size(),
        o.view_used.size(), o.sigma_px, o.threshold_px, o.rms_before_px, o.rms_after_px);
    for (const auto& v : o.views) {
      std::printf("  view %s rejected: %s\n", v.image.c_str(), v.reason.c_str());
    }
    constexpr size_t kListed = 10;
    for (size_t i = 0; i < o.corners.size() && i < kListed; ++i) {
      const auto& c = o.corners[i];
      std::printf("  corner %d of %s rejected: residual %.3f px\n", c.corner_id, c.image.c_str(),
                  c.residual_px);
    }
    if (o.corners.size() > kListed) {
      std::printf("  ... and %zu more (all listed in the JSON's \"outliers\")\n",
                  o.corners.size() - kListed);
    }
    for (const auto& w : o.warnings) std::printf("  warning: %s\n", w.c_str());
  } else if (!o.error.empty()) {
    std::printf("outliers: %s\n", o.error.c_str());
  }
  for (const auto& f : r.fixed_parameters) {
    std::printf("fixed %s = %g: %s\n", f.name.c_str(), f.value, f.reason.c_str());
  }
  const auto reasons = r.verdict.Reasons();
  std::printf("verdict: %s\n", r.verdict.Name());
  for (const auto& c : reasons) std::printf("  %s\n", c.message.c_str());
}

}  // namespace

int RunCalibrateCommand(const std::vector<std::string>& argv) {
  CommandLine line;
  if (const auto status = ParseCommandLine(kSpec, argv, &line)) return *status;
  Args args;
  if (auto error = ReadArgs(line, &args)) return UsageError(*error);

  const std::string dir_option = args.replay ? "--replay" : "--images";
  std::error_code ec;
  if (!fs::is_directory(args.images, ec)) {
    return Failure(dir_option + " '" + args.images + "': no such directory");
  }
  std::vector<fs::path> files;
  for (const auto& entry : fs::directory_iterator(args.images, ec)) {
    if (entry.is_regular_file() && IsImageFile(entry.path())) files.push_back(entry.path());
  }
  if (ec) return Failure(dir_option + " '" + args.images + "': " + ec.message());
  std::sort(files.begin(), files.end());
  if (files.empty()) {
    return Failure("no images (PNG, JPEG, PGM, TIFF) in '" + args.images + "'");
  }
  const fs::path out_json(args.out);
  if (out_json.extension() != ".json") {
    return UsageError("--out '" + args.out + "': must name a .json file");
  }
  const fs::path out_dir = out_json.parent_path().empty() ? fs::path(".") : out_json.parent_path();
  if (!fs::is_directory(out_dir, ec)) {
    return Failure("--out '" + args.out + "': directory '" + out_dir.string() + "' does not exist");
  }

  // Detection, in name order. Unreadable images are listed, never fatal.
  CalibrationData data;
  data.board = args.target.board;
  data.charuco = args.target.charuco;
  struct Entry {
    std::string name;
    bool used = false;
    std::string reason;
  };
  std::vector<Entry> entries;
  std::string first_sized;
  // --replay: the capture scheduler decides which frames are used.
  std::optional<CaptureScheduler> scheduler;
  MotionPrefilter prefilter;
  int frame_index = -1;
  // Unreadable frames before the first readable one (the scheduler needs the image size).
  std::vector<CaptureFrame> unreadable_before;
  BoardDetection unreadable;
  unreadable.failure = DetectionFailure::kInvalidInput;
  for (const auto& file : files) {
    ++frame_index;
    Entry e{file.filename().string(), false, ""};
    const cv::Mat image = ReadGray(file.string());
    const CaptureFrame frame{static_cast<uint64_t>(frame_index), frame_index / args.fps, e.name};
    if (image.empty()) {
      e.reason = "unreadable image";
      if (scheduler) {
        scheduler->Feed(frame, unreadable);
      } else if (args.replay) {
        unreadable_before.push_back(frame);
      }
    } else {
      const ImageSize size{image.cols, image.rows};
      if (first_sized.empty()) {
        data.image_size = size;
        first_sized = e.name;
      } else if (!(size == data.image_size)) {
        return Failure("images of different sizes: '" + first_sized + "' is " +
                       std::to_string(data.image_size.width) + "x" +
                       std::to_string(data.image_size.height) + ", '" + e.name + "' is " +
                       std::to_string(size.width) + "x" + std::to_string(size.height));
      }
      if (args.replay) {
        if (!scheduler) {
          if (args.target.charuco) {
            scheduler.emplace(*args.target.charuco, data.image_size);
          } else {
            scheduler.emplace(args.target.board, data.image_size);
          }
          if (!args.quiet) {
            std::printf("guidance: %s\n", scheduler->Guidance().next_pose.text.c_str());
          }
          for (const auto& f : unreadable_before) scheduler->Feed(f, unreadable);
        }
        FrameDecision decision;
        if (prefilter.Changed(image)) {
          decision = scheduler->FeedMoving(frame);
        } else {
          // As the daemon does: the X-junction fit only where the scheduler can use it.
          decision = scheduler->Feed(frame, scheduler->DetectFor(frame, image));
        }
        if (decision.kept) {
          e.reason = "kept " + decision.kept->image + ": " + decision.kept->reason;
          if (!decision.kept->corner_ids.empty()) {
            e.reason += " (" + std::to_string(decision.kept->corner_ids.size()) + " of " +
                        std::to_string(args.target.board.NumCorners()) + " corners)";
          }
        } else if (!decision.pending) {
          e.reason = std::string("rejected: ") + RejectReasonName(decision.rejected);
        } else {
          e.reason = "still, pending";
        }
        if (!args.quiet) std::printf("%-28s %s\n", e.name.c_str(), e.reason.c_str());
        if (!args.quiet && decision.kept) {
          std::printf("guidance: %s\n", scheduler->Guidance().next_pose.text.c_str());
        }
        entries.push_back(e);
        continue;
      }
      if (args.target.charuco) {
        CalibrationView view;
        if (CharucoView(args.target.board, e.name, DetectCharuco(image, *args.target.charuco),
                        &view, &e.reason)) {
          e.used = true;
          data.views.push_back(std::move(view));
        }
      } else {
        const BoardDetection d = DetectBoard(image, args.target.board, DetectorOptions{});
        if (d.found) {
          e.used = true;
          data.views.push_back(
              CalibrationData::FullBoardView(args.target.board, e.name, d.corners_px));
        } else {
          e.reason = DetectionReason(d);
        }
      }
    }
    if (!args.quiet) {
      std::string found = "board found";
      if (e.used && args.target.charuco) {
        found += " (" + std::to_string(data.views.back().NumPoints()) + " of " +
                 std::to_string(args.target.board.NumCorners()) + " corners)";
      }
      std::printf("%-28s %s\n", e.name.c_str(), e.used ? found.c_str() : e.reason.c_str());
    }
    entries.push_back(e);
  }
  if (args.replay) {
    if (!scheduler) return Failure("no readable image in '" + args.images + "'");
    scheduler->Flush();
    data = scheduler->ToCalibrationData();
    if (data.views.empty()) {
      return Failure("the capture scheduler kept no view of " + std::to_string(files.size()) +
                     " frames (" + nlohmann::json(scheduler->Guidance().rejected).dump() + ")");
    }
  }
  if (data.views.empty()) {
    return Failure("no board found in any of " + std::to_string(files.size()) + " images");
  }

  ThreadPool pool(args.threads);
  if (!args.quiet) {
    std::printf(
        "\ncalibrating from %zu views (%d corners), method %s%s%s\n", data.views.size(),
        data.NumPoints(), CalibrationMethodName(args.calibration.method),
        args.select_model || args.calibration.model != LensModel::kOpenCv5 ? ", model " : "",
        args.select_model                               ? "auto"
        : args.calibration.model == LensModel::kOpenCv5 ? ""
                                                        : LensModelName(args.calibration.model));
    std::printf("%-6s %9s %10s %10s %9s %9s %9s %10s %10s %10s %10s %13s\n", "phase", "iter",
                "alpha", "beta", "gamma", "u0", "v0", "k1", "k2", "p1", "p2", "f [px^2]");
  }
  // With --model auto the phases come as "<model>: <phase>", one candidate after the other.
  std::string shown_model;
  const CalibrationCallback progress = [&](const CalibrationProgress& p) {
    if (args.quiet) return;
    std::string phase = p.phase;
    if (const size_t colon = phase.find(": "); colon != std::string::npos) {
      const std::string model = phase.substr(0, colon);
      phase = phase.substr(colon + 2);
      if (model != shown_model) {
        std::printf("-- model %s\n", model.c_str());
        shown_model = model;
      }
    }
    const bool row = phase == "zhang" || phase == "lm" ||
                     (phase == "qpso" && (p.iteration % args.calibration.history_every == 0 ||
                                          p.iteration == p.iterations));
    if (!row) return;
    const auto& x = p.params;
    std::printf("%-6s %9d %10.4f %10.4f %9.5f %9.4f %9.4f %10.6f %10.6f %10.3e %10.3e %13.6f\n",
                phase.c_str(), p.iteration, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8],
                p.best_sse_px2);
    std::fflush(stdout);
  };
  const CalibrationResult result =
      args.select_model ? CalibrateSelectingModel(data, args.calibration, {}, &pool, progress)
                        : Calibrate(data, args.calibration, &pool, progress);
  if (!result.usable) return Failure("calibration failed: " + result.error);

  // The document: the core result plus every image, used or not, in name order.
  CalibrationDocument doc = DocumentFromResult(result);
  std::vector<CalibrationDocumentView> views;
  size_t next_used = 0;
  if (scheduler) {
    // Replay: only the kept frames, each with the reason it was kept.
    const auto& kept = scheduler->kept();
    for (size_t i = 0; i < kept.size() && i < doc.views.size(); ++i) {
      CalibrationDocumentView v = doc.views[i];
      v.reason = kept[i].reason;
      v.capture =
          CalibrationDocumentViewCapture{kept[i].frame_id, kept[i].timestamp_s,
                                         kept[i].sharpness_per_px, kept[i].num_frames_averaged};
      views.push_back(std::move(v));
    }
    const CaptureGuidance g = scheduler->Guidance();
    CalibrationDocumentCapture& c = doc.capture.emplace();
    c.frames_seen = g.frames_seen;
    c.kept = g.num_kept;
    c.rejected = g.rejected;
    c.coverage = g.coverage;
    c.border_coverage = g.border_coverage;
    c.ready = g.ready;
    c.missing = g.missing;
    c.next_pose = {g.next_pose.valid, g.next_pose.center_u_px, g.next_pose.center_v_px,
                   g.next_pose.size,  g.next_pose.tilt_x_deg,  g.next_pose.tilt_y_deg,
                   g.next_pose.text};
    c.fps = args.fps;
  }
  for (const auto& e : entries) {
    if (scheduler) break;
    if (e.used) {
      views.push_back(doc.views[next_used++]);
    } else {
      CalibrationDocumentView v;
      v.name = e.name;
      v.used = false;
      v.reason = e.reason;
      v.fitted = false;
      views.push_back(std::move(v));
    }
  }
  doc.views = std::move(views);

  const fs::path out_yaml = fs::path(out_json).replace_extension(".yaml");
  std::string error;
  const bool yaml_ok = WriteFileAtomically(
      out_yaml.string(), ToOpenCvYaml(ExportCalibrationFromDocument(doc)), &error);
  if (!yaml_ok) return Failure(error);
  if (!WriteFileAtomically(out_json.string(), nlohmann::json(doc).dump(2) + "\n", &error)) {
    fs::remove(out_yaml, ec);  // never leave half the output behind
    return Failure(error);
  }

  if (!args.quiet) PrintTable1(result);
  const auto& k = result.intrinsics;
  std::printf("\n%s\n", result.BriefReport().c_str());
  std::fputs(k.Text().c_str(), stdout);
  if (k.model != LensModel::kOpenCv5 && result.valid_region.computed) {
    std::printf("valid region: %.0f%% of the image (model valid out to %.0f px of %.0f px)\n",
                100.0 * result.valid_region.valid_fraction, result.valid_region.monotone_radius_px,
                result.valid_region.image_radius_px);
  }
  PrintAssessment(result);
  if (result.model_selection) {
    std::printf(
        "\nmodel selection (held-out: leave-one-view-out; halves: split-half difference)\n%s",
        ModelSelectionTable(*result.model_selection).c_str());
  }
  std::printf("wrote %s and %s\n", out_json.string().c_str(), out_yaml.string().c_str());
  return result.verdict.pass ? kExitOk : kExitVerdictFail;
}

}  // namespace calibd
