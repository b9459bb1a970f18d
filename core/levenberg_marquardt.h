// Joint Levenberg-Marquardt refinement of intrinsics and view poses: the least-squares
// baseline every OpenCV user knows (calibrateCamera), and the polish step of `hybrid`.
//
// Minimises the sum of squared reprojection residuals (px^2) over every corner of every view
// (for the rational family plus a light regularization: LmOptions::rational_regularization_px).
// The normal equations are solved with the poses eliminated (Schur complement), so the cost
// of an iteration is linear in the number of views.
#pragma once

#include <array>
#include <functional>
#include <stop_token>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/calibration_data.h"
#include "core/camera_model.h"
#include "core/internal/enum_names.h"
#include "core/internal/fields.h"

namespace calibd {

// Which intrinsic parameters an optimizer may change; the others keep the values given.
struct IntrinsicsMask {
  std::array<bool, CameraIntrinsics::kNumParams> free{};

  // fx fy cx cy k1 k2 p1 p2: OpenCV's calibrateCamera with CALIB_FIX_K3 (skew and k3 fixed).
  static IntrinsicsMask Standard8();
  // The seed paper's 9: fx fy skew cx cy k1 k2 p1 p2.
  static IntrinsicsMask Paper9();
  // Only the pinhole part: fx fy cx cy (and skew when `with_skew`); distortion fixed.
  static IntrinsicsMask Pinhole(bool with_skew);
  static IntrinsicsMask None();
  // What a calibration with `model` estimates: fx fy cx cy (and skew when `with_skew`) plus
  // the model's distortion: opencv5 k1 k2 p1 p2 (and k3 when `with_k3`: exactly Standard8
  // with those two flags); rational k1 k2 p1 p2 k3 k4 k5 k6 and thin_prism also s1 s2 s3 s4
  // (OpenCV's CALIB_RATIONAL_MODEL, CALIB_THIN_PRISM_MODEL: k3 always); fisheye k1 k2 k3 k4
  // (cv::fisheye::calibrate's). `with_k3` applies to opencv5 only.
  static IntrinsicsMask ForModel(LensModel model, bool with_skew, bool with_k3);

  int NumFree() const;
  std::vector<int> FreeIndices() const;
  std::vector<std::string> FreeNames() const;
};

struct LmOptions {
  // Iteration budget, > 0.
  int max_iterations = 200;
  // Converged when an accepted step lowers the SSE by less than this fraction, in (0, 1).
  double function_tolerance = 1e-14;
  // Converged when the step is smaller than this fraction of the parameters' norm, >= 0.
  double parameter_tolerance = 1e-14;
  // Initial damping (Marquardt, relative to the diagonal), > 0.
  double initial_lambda = 1e-4;
  // Light regularization of the rational family's radial coefficients (k1..k6 of rational and
  // thin_prism; no other model has them): each free one adds the residual
  // rational_regularization_px * coefficient (px) to the cost, >= 0, 0 turns it off. The ratio
  // (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6) has a valley along which
  // numerator and denominator grow together and the SSE hardly changes; without this term LM
  // walks along it until its budget runs out or the denominator nears zero inside the image
  // (the fold guard then fails the result). 0.01 px per unit of coefficient costs a coefficient
  // of 1 a ten-thousandth of a px^2: it only decides where the data cannot (mrcal regularizes
  // its distortions in the same spirit). Reported SSEs never include it.
  double rational_regularization_px = 0.01;
  // Whether the view poses are optimised; false keeps them fixed.
  bool optimize_poses = true;

  std::vector<std::string> Validate() const;
};
// The tuning fields, as the configuration's calibration.lm writes them (optimize_poses is the
// caller's choice, never configured).
CALIBD_FIELDS(LmOptions, max_iterations, function_tolerance, parameter_tolerance, initial_lambda,
              rational_regularization_px)

enum class LmTermination {
  kNotRun,
  kConverged,         // function or parameter tolerance reached
  kMaxIterations,     // budget used up; the result is the best found and usable
  kCancelled,         // stop requested; the result is the best so far
  kInvalidInput,      // see `error`
  kNumericalFailure,  // the damped system could not be solved, or the cost is not finite
};
inline constexpr internal::EnumName<LmTermination> kLmTerminationNames[] = {
    {LmTermination::kNotRun, "not_run"},
    {LmTermination::kConverged, "converged"},
    {LmTermination::kMaxIterations, "max_iterations"},
    {LmTermination::kCancelled, "cancelled"},
    {LmTermination::kInvalidInput, "invalid_input"},
    {LmTermination::kNumericalFailure, "numerical_failure"}};
CALIBD_ENUM_JSON(LmTermination, kLmTerminationNames)

struct LmSummary {
  LmTermination termination = LmTermination::kNotRun;
  bool usable = false;
  int iterations = 0;
  int num_evaluations = 0;  // cost evaluations (each a pass over all corners)
  int num_points = 0;
  double initial_sse_px2 = 0.0;
  double final_sse_px2 = 0.0;
  double wall_s = 0.0;
  std::string error;

  double FinalRmsPx() const;
  std::string BriefReport() const;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(LmSummary, termination, usable, iterations, num_evaluations,
                                   num_points, initial_sse_px2, final_sse_px2, wall_s, error)

// Called after every accepted iteration.
using LmCallback = std::function<void(int iteration, double sse_px2)>;

// Refines *intrinsics (the free ones) and, when options.optimize_poses, *poses (one per view).
LmSummary RefineLm(const CalibrationData& data, const IntrinsicsMask& mask,
                   const LmOptions& options, CameraIntrinsics* intrinsics, std::vector<Pose>* poses,
                   std::stop_token stop = {}, const LmCallback& callback = {});

// Sum of squared residuals (px^2) of one view / of all views.
double ViewSse(const CalibrationView& view, const CameraIntrinsics& intrinsics, const Pose& pose);
double TotalSse(const CalibrationData& data, const CameraIntrinsics& intrinsics,
                const std::vector<Pose>& poses);

// Solves every view's pose for fixed intrinsics, starting from *poses (refined in place).
// Equivalent to RefineLm with IntrinsicsMask::None().
LmSummary RefinePoses(const CalibrationData& data, const CameraIntrinsics& intrinsics,
                      const LmOptions& options, std::vector<Pose>* poses);

// The free intrinsics' Gauss-Newton normal equations with every view's pose eliminated
// (Schur complement): h = J_t^T J_t - sum_v W_v V_v^-1 W_v^T, g = J_t^T r - sum_v W_v V_v^-1 g_v,
// i.e. the Gauss-Newton Hessian (halved) and gradient (halved) of the profile
// min_poses SSE(intrinsics), of the corners alone (no regularization). Returns false on a
// non-finite cost or a singular pose block.
bool ReducedNormalEquations(const CalibrationData& data, const IntrinsicsMask& mask,
                            const CameraIntrinsics& intrinsics, const std::vector<Pose>& poses,
                            Eigen::MatrixXd* h, Eigen::VectorXd* g, double* sse_px2);

// A pose for every view from scratch (cv::solvePnP on the undistorted corners), for a start
// whose poses are unknown. Returns false if a view has no finite pose.
bool InitialPoses(const CalibrationData& data, const CameraIntrinsics& intrinsics,
                  std::vector<Pose>* poses);

}  // namespace calibd
