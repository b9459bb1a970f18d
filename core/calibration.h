// Camera calibration from board views: Zhang's start, then one of four refinement methods,
// all minimising the same objective (sum of squared reprojection residuals, px^2, over all
// corners; the seed paper's eq. 17).
// A view may hold any subset of the board's corners (CalibrationView::corner_ids: a ChArUco
// view running out of the image or partly covered); every step below works on each view's own
// points, and the result's views keep them with their ids.
//
// Methods:
//  - kPaper: the seed paper's procedure verbatim (Wang & Hu 2018, section 4). The 9
//    parameters x = (alpha, beta, gamma, u0, v0, k1, k2, p1, p2) = (fx fy skew cx cy k1 k2 p1
//    p2) are searched by QPSO; every view's extrinsics (R, T) stay fixed at the start's;
//    distortion starts at 0; the particles start uniformly in a box around the start
//    (PaperBox); 50 particles x 600 iterations by default; Table-1 snapshots every
//    `history_every` iterations. Known weakness, kept on purpose: fixed extrinsics bias the
//    intrinsics, and the raw axes are badly conditioned (focal trades against distance).
//  - kQpso: QPSO alone, made to reach the least-squares optimum. The search runs over the
//    free intrinsics only, with each view's pose eliminated (ReprojectionEvaluator's
//    linearized variable projection, re-linearized at the incumbent every
//    `relinearize_every` iterations with the poses re-solved exactly), in coordinates
//    whitened by the profile's Gauss-Newton Hessian at the start, so the search box is
//    isotropic: axis-aligned sampling no longer fights the focal/distance and principal
//    point/rotation trade-offs. No gradient step touches the intrinsics.
//  - kLm: Zhang's start, then joint Levenberg-Marquardt over intrinsics and all poses (what
//    OpenCV's calibrateCamera does).
//  - kHybrid (default): the kQpso global search, then the joint LM polish. Equals the LM
//    optimum where LM converges; reaches it from starts where LM alone does not.
//
// After kLm, kQpso and kHybrid, in this order (none for kPaper, which stays the seed's):
//  1. outlier rejection (core/outlier_rejection.h): corners and whole views that do not fit are
//     rejected and everything refitted with joint LM; the result is the fit without them;
//  2. parameters the data cannot determine (FixingOptions: skew, k3, p1, p2 whose standard
//     deviation is large against their estimate, or that make the normal equations singular)
//     are fixed at 0 one at a time, refitting after each, and recorded in `fixed_parameters`;
//  3. uncertainty and held-out validation of the final fit;
//  4. the quality gate (core/quality_gate.h): "verdict" pass or fail, with the reasons. Every
//     method gets a verdict; kPaper's fails for want of held-out error and uncertainty.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <optional>
#include <stop_token>
#include <string>
#include <type_traits>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/calibration_data.h"
#include "core/camera_model.h"
#include "core/executor.h"
#include "core/internal/enum_names.h"
#include "core/internal/fields.h"
#include "core/levenberg_marquardt.h"
#include "core/model_selection.h"
#include "core/outlier_rejection.h"
#include "core/qpso.h"
#include "core/quality_gate.h"
#include "core/uncertainty.h"
#include "core/validation.h"

namespace calibd {

enum class CalibrationMethod { kPaper, kQpso, kLm, kHybrid };
inline constexpr internal::EnumName<CalibrationMethod> kCalibrationMethodNames[] = {
    {CalibrationMethod::kPaper, "paper"},
    {CalibrationMethod::kQpso, "qpso"},
    {CalibrationMethod::kLm, "lm"},
    {CalibrationMethod::kHybrid, "hybrid"}};
CALIBD_ENUM_JSON(CalibrationMethod, kCalibrationMethodNames)
const char* CalibrationMethodName(CalibrationMethod method);
// "paper" | "qpso" | "lm" | "hybrid"; false for anything else.
bool ParseCalibrationMethod(const std::string& text, CalibrationMethod* method);

// kPaper's initial box around the start: half-widths per parameter.
struct PaperBox {
  double focal_fraction = 0.05;  // fx, fy: +/- this fraction of the start, in (0, 1)
  double skew_px = 5.0;          // skew: +/- px, >= 0
  double principal_px = 50.0;    // cx, cy: +/- px, >= 0
  double radial = 1.0;           // k1, k2: +/- (dimensionless), >= 0
  double tangential = 0.01;      // p1, p2: +/- (dimensionless), >= 0
};
CALIBD_FIELDS(PaperBox, focal_fraction, skew_px, principal_px, radial, tangential)

// Parameters the data cannot determine, fixed at 0 instead of estimated (after outlier
// rejection, on kLm, kQpso, kHybrid). A candidate is fixed when the normal equations are
// singular with it (first free candidate in list order), or when its standard deviation
// exceeds max_relative_std times the magnitude of its estimate, i.e. the data cannot tell it
// from 0 at 1 / max_relative_std sigma (the default 0.5: 2 sigma). One at a time, the worst
// (largest std / |estimate|) first, since fixing one changes the others' uncertainty.
struct FixingOptions {
  bool enabled = true;
  // Names among "skew", "k3", "p1", "p2", "k4", "k5", "k6", "s1", "s2", "s3", "s4"; only
  // those being estimated are considered. The default keeps every model what it was asked to
  // be: a rational fit may lose k3 or p1 p2 (recorded in fixed_parameters like any other),
  // never its denominator unless k4..k6 are named here; a fisheye's "k3" is its theta^6 term.
  std::vector<std::string> candidates = {"k3", "skew", "p1", "p2"};
  double max_relative_std = 0.5;  // > 0
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(FixingOptions, enabled, candidates, max_relative_std)

struct CalibrationOptions {
  CalibrationMethod method = CalibrationMethod::kHybrid;
  // The lens model fitted (core/camera_model.h); every method but kPaper, which stays the
  // seed's opencv5. Configured as "model": "opencv5" | "rational" | "thin_prism" | "fisheye".
  // The start is staged: Zhang's (for fisheye FisheyeInitialEstimate, core/zhang.h), and for
  // rational and thin_prism then a joint LM of opencv5's fx fy [skew] cx cy k1 k2 p1 p2 from
  // it, whose optimum (the new terms at 0) is where every method starts; a wide lens's
  // distortion-free start is too far from the optimum for the search box of kQpso.
  LensModel model = LensModel::kOpenCv5;
  // The QPSO search (kPaper, kQpso, kHybrid), core/qpso.h, with its defaults: the seed
  // paper's 50 particles x 600 iterations, alpha 1.0 -> 0.5, `seed` 1 (runs reproducible bit
  // for bit). A calibration bounds the budget tighter than MinimizeQpso does:
  // qpso.num_particles and qpso.max_iterations each in [1, 100000] (every evaluation is a
  // pass over all corners). The configuration file writes these five at the top of its
  // `calibration` object, as "particles", "iterations", "seed", "alpha_start" and
  // "alpha_end", and Validate() names them so.
  QpsoOptions qpso;
  // Parameters estimated by kQpso, kLm, kHybrid: fx fy cx cy k1 k2 p1 p2 always, plus skew
  // and k3 on request (kPaper always estimates its 9, never k3); the other models add their
  // own (IntrinsicsMask::ForModel; estimate_k3 is opencv5's only).
  bool estimate_skew = false;
  bool estimate_k3 = false;
  // Record an optimizer history entry every this many iterations (Table 1 uses 100), >= 1.
  int history_every = 100;
  // kQpso/kHybrid: re-solve the poses at the incumbent and re-linearize every this many
  // iterations, >= 1.
  int relinearize_every = 20;
  // kQpso/kHybrid: half-width of the whitened search box, in multiples of the Gauss-Newton
  // step's length predicted at the start (plus `box_floor_sigma` standard deviations), > 0.
  double box_gn_multiple = 2.0;
  double box_floor_sigma = 10.0;
  PaperBox paper_box;
  // kPaper: optimise on these views only (indices into CalibrationData::views; empty = all),
  // as the seed did on one of its 13 images. Zhang's start still uses every view, and the
  // result reports the RMS over all views next to the training views' RMS.
  std::vector<int> paper_views;
  // Start from these intrinsics instead of Zhang's estimate (poses are then solved by PnP).
  std::optional<CameraIntrinsics> initial_intrinsics;
  // kLm and the polish of kHybrid.
  LmOptions lm;
  // After kLm, kQpso, kHybrid: parameter and projection uncertainty (core/uncertainty.h) and
  // held-out validation (core/validation.h, about one LM refit per view). Not for kPaper,
  // whose fixed extrinsics are not a least-squares optimum those assume.
  bool estimate_uncertainty = true;
  bool validate = true;
  // After kLm, kQpso, kHybrid: outlier rejection (`outliers.enabled`) and fixing of
  // undetermined parameters; see the file comment.
  OutlierOptions outliers;
  FixingOptions fixing;
  // The quality gate every result is judged by.
  QualityGateOptions gate;

  IntrinsicsMask FreeParameters() const;
  // Every violated rule, one line each ("calibration.particles = 0: must be in [1, 100000]";
  // QpsoOptions' other rules as "calibration.qpso.<field> ...").
  std::vector<std::string> Validate() const;
};

// The configuration's `calibration` object (daemon/config.h): its keys, each once, mapped to
// the fields (the QPSO budget flat, as "particles", "iterations", ...). initial_intrinsics,
// estimate_uncertainty, validate and fixing are not configured.
template <typename Options, typename Visitor>
requires std::is_same_v<std::remove_const_t<Options>, CalibrationOptions>
void VisitFields(Options& o, Visitor&& visitor) {
  visitor("method", o.method);
  visitor("model", o.model);
  visitor("particles", o.qpso.num_particles);
  visitor("iterations", o.qpso.max_iterations);
  visitor("seed", o.qpso.seed);
  visitor("alpha_start", o.qpso.alpha_start);
  visitor("alpha_end", o.qpso.alpha_end);
  visitor("estimate_skew", o.estimate_skew);
  visitor("estimate_k3", o.estimate_k3);
  visitor("history_every", o.history_every);
  visitor("relinearize_every", o.relinearize_every);
  visitor("box_gn_multiple", o.box_gn_multiple);
  visitor("box_floor_sigma", o.box_floor_sigma);
  visitor("paper_box", o.paper_box);
  visitor("paper_views", o.paper_views);
  visitor("lm", o.lm);
  visitor("outliers", o.outliers);
  visitor("gate", o.gate);
}

// Reported while a calibration runs (from the calling thread).
struct CalibrationProgress {
  std::string phase;        // "zhang", "qpso", "lm"
  int iteration = 0;        // within the phase
  int iterations = 0;       // the phase's budget
  double best_sse_px2 = 0;  // objective as the phase sees it (see HistoryEntry)
  std::array<double, CameraIntrinsics::kNumParams> params{};  // current best, packed order
  int64_t num_evaluations = 0;
};
using CalibrationCallback = std::function<void(const CalibrationProgress&)>;

// One optimizer snapshot (the seed's Table 1 column). `fitness_px2` is the objective the
// optimizer minimises: for kPaper the SSE with the start's extrinsics; for kQpso's search the
// linearized pose-eliminated SSE (exact at the linearization point); for LM the joint SSE.
struct HistoryEntry {
  std::string phase;
  int iteration = 0;
  double fitness_px2 = 0.0;
  std::array<double, CameraIntrinsics::kNumParams> params{};  // packed order
  int64_t num_evaluations = 0;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(HistoryEntry, phase, iteration, fitness_px2, params,
                                   num_evaluations)

struct ViewResult {
  std::string name;
  // false: rejected as an outlier view (`reason` says why); its pose is then re-solved under
  // the final intrinsics and rms_px is over all its corners.
  bool used = true;
  std::string reason;
  int num_points = 0;            // corners used (all of a rejected view's)
  int num_corners_rejected = 0;  // rejected as outlier corners
  double rms_px = 0.0;
  Pose pose;  // cam_from_board
  // The observed corners (every point of the view, rejected corners included), in the
  // view's order: what a report needs to draw residuals without the images. corner_ids says
  // which board corner each is (CalibrationView::corner_ids); empty for a chessboard view in
  // canonical order, which then holds every corner of the board. Both empty when a view
  // without ids holds only some corners (which ones is unknown).
  std::vector<Eigen::Vector2d> corners_px;
  std::vector<int> corner_ids;
};

// Over which part of the image the fitted model holds (after mrcal's valid-intrinsics region,
// where the projection uncertainty is low enough): a point of the uncertainty's grid
// (cols x rows over the whole image, corners included; core/uncertainty.h) is valid when the
// model's mapping is valid there (CheckModelValidity: monotone, denominator > 0, within
// monotone_radius_px of the principal point) and its 1-sigma projection uncertainty
// (aligned) is at most max_projection_std_px (QualityGateOptions::
// max_corner_projection_std_px). Not computed without an uncertainty.
struct ValidRegion {
  bool computed = false;
  std::string error;  // why not, when not computed
  double image_radius_px = 0.0;
  double monotone_radius_px = 0.0;
  double max_projection_std_px = 0.0;
  int cols = 0, rows = 0;
  std::vector<int> cells;       // row-major grid points, 1 valid, 0 not
  double valid_fraction = 0.0;  // of the grid points
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(ValidRegion, computed, error, image_radius_px,
                                   monotone_radius_px, max_projection_std_px, cols, rows, cells,
                                   valid_fraction)

// A parameter the data could not determine, fixed instead of estimated.
struct FixedParameter {
  std::string name;       // "k3", "skew", "p1", "p2", ... (FixingOptions::candidates)
  double value = 0.0;     // it was fixed at
  double estimate = 0.0;  // before fixing (0 when the normal equations were singular)
  double std = 0.0;       // its standard deviation before fixing (0 when singular)
  std::string reason;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(FixedParameter, name, value, estimate, std, reason)

enum class CalibrationTermination {
  kNotRun,
  kConverged,      // the last phase met its tolerance
  kMaxIterations,  // the last phase used its budget (result usable)
  kCancelled,      // stop requested: best result so far, usable if any phase produced one
  kInvalidInput,   // see `error`
  kFailed,         // no usable estimate (e.g. Zhang's closed form failed), see `error`
};
inline constexpr internal::EnumName<CalibrationTermination> kCalibrationTerminationNames[] = {
    {CalibrationTermination::kNotRun, "not_run"},
    {CalibrationTermination::kConverged, "converged"},
    {CalibrationTermination::kMaxIterations, "max_iterations"},
    {CalibrationTermination::kCancelled, "cancelled"},
    {CalibrationTermination::kInvalidInput, "invalid_input"},
    {CalibrationTermination::kFailed, "failed"}};
CALIBD_ENUM_JSON(CalibrationTermination, kCalibrationTerminationNames)

struct CalibrationResult {
  CalibrationTermination termination = CalibrationTermination::kNotRun;
  bool usable = false;
  std::string error;

  CalibrationMethod method = CalibrationMethod::kHybrid;
  ImageSize image_size;
  BoardSpec board;
  std::optional<CharucoBoardSpec> charuco;  // CalibrationData::charuco
  // Estimated parameters, names in packed order: the requested ones minus fixed_parameters.
  std::vector<std::string> free_parameters;
  std::vector<std::string> requested_parameters;
  std::vector<FixedParameter> fixed_parameters;
  CameraIntrinsics intrinsics;
  double sse_px2 = 0.0;  // objective at the result (kPaper: with its fixed extrinsics)
  int num_points = 0;    // corners used: every corner of the views used, minus outlier corners
  double rms_px = 0.0;   // sqrt(sse_px2 / num_points)
  // RMS over the views the optimizer was fitted to (kPaper with paper_views: those; otherwise
  // the used views, rms_px) and their indices.
  double training_rms_px = 0.0;
  std::vector<int> training_views;
  std::vector<ViewResult> views;

  // Zhang's start.
  CameraIntrinsics initial_intrinsics;
  double initial_sse_px2 = 0.0;
  double initial_rms_px = 0.0;

  // Optimizer bookkeeping.
  int particles = 0;
  int iterations = 0;
  uint64_t seed = 0;
  int64_t num_evaluations = 0;  // objective evaluations, all phases
  int num_threads = 1;
  std::vector<HistoryEntry> history;
  std::string qpso_report;  // QpsoSummary::BriefReport() of the search phase, if any
  std::string lm_report;    // LmSummary::BriefReport() of the LM phase, if any
  double zhang_wall_s = 0.0, qpso_wall_s = 0.0, lm_wall_s = 0.0, total_wall_s = 0.0;

  // When requested and applicable (see CalibrationOptions); `ok` false with `error` saying
  // why not otherwise.
  CalibrationUncertainty uncertainty;
  ValidationResult validation;
  double validation_wall_s = 0.0;

  // Outlier rejection (`run` false for kPaper or when disabled), the image coverage of the
  // used corners (QualityGateOptions' grid) and the quality gate's verdict.
  OutlierResult outliers;
  double outliers_wall_s = 0.0;
  double coverage = 0.0;
  QualityVerdict verdict;
  // Where the model holds (written for every model but opencv5, whose documents are as before).
  ValidRegion valid_region;
  // CalibrateSelectingModel only: every candidate model and why this one was chosen.
  std::optional<ModelSelection> model_selection;

  // e.g. "hybrid: converged, RMS 0.0512 px over 1320 corners (start 1.43 px), 0.61 s;
  // verdict pass".
  std::string BriefReport() const;
};

// Full document in the "calibd.calibration/1" schema: to_json of DocumentFromResult(result)
// (core/calibration_document.h, which holds the one writer and reader of the schema).
void to_json(nlohmann::json& j, const CalibrationResult& result);

// Calibrates from `data` (see the file comment for the steps). Never throws or aborts on bad input:
// invalid options or data give kInvalidInput with every reason in `error`. QPSO evaluations run on
// `executor` (nullptr: inline); the result is bit-identical for any executor.
CalibrationResult Calibrate(const CalibrationData& data, const CalibrationOptions& options,
                            Executor* executor = nullptr, const CalibrationCallback& callback = {},
                            std::stop_token stop = {});

// `--model auto` (core/model_selection.h): Calibrate with options.model set to each of
// selection.candidates in turn (validation and uncertainty on, `initial_intrinsics` ignored),
// then the chosen candidate's result with `model_selection` filled. kPaper is refused
// (kInvalidInput), as are invalid selection options; a cancelled fit ends the selection with
// that fit's result. Costs one calibration per candidate.
CalibrationResult CalibrateSelectingModel(const CalibrationData& data,
                                          const CalibrationOptions& options,
                                          const ModelSelectionOptions& selection = {},
                                          Executor* executor = nullptr,
                                          const CalibrationCallback& callback = {},
                                          std::stop_token stop = {});

}  // namespace calibd
