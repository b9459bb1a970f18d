#include "core/validation.h"

#include <cmath>
#include <random>

#include <Eigen/Cholesky>

#include "core/model_comparison.h"
#include "core/uncertainty.h"

namespace calibd {
void to_json(nlohmann::json& j, const ValidationResult& v) {
  nlohmann::json views = nlohmann::json::array();
  for (const auto& h : v.views) {
    views.push_back(
        {{"image", h.name}, {"num_corners", h.num_points}, {"held_out_rms_px", h.rms_px}});
  }
  j = nlohmann::json{{"ok", v.ok},
                     {"training_rms_px", v.training_rms_px},
                     {"held_out_rms_px", v.held_out_rms_px},
                     {"held_out_over_training",
                      v.training_rms_px > 0 ? v.held_out_rms_px / v.training_rms_px : 0.0},
                     {"leave_one_view_out", views}};
  if (v.split_half_run) {
    j["split_half"] = {{"difference_px", v.split_half_difference_px},
                       {"predicted_px", v.split_half_predicted_px},
                       {"ratio", v.split_half_ratio}};
  }
  if (!v.error.empty()) j["error"] = v.error;
}

ValidationResult ValidateCalibration(const CalibrationData& data, const IntrinsicsMask& mask,
                                     const CameraIntrinsics& intrinsics,
                                     const std::vector<Pose>& poses,
                                     const ValidationOptions& options) {
  ValidationResult result;
  const int n = static_cast<int>(data.views.size());
  if (n < 2) {
    result.error = "held-out validation needs at least 2 views, got " + std::to_string(n);
    return result;
  }
  if (poses.size() != data.views.size()) {
    result.error =
        "poses: " + std::to_string(poses.size()) + " given for " + std::to_string(n) + " views";
    return result;
  }
  result.training_rms_px =
      std::sqrt(TotalSse(data, intrinsics, poses) / std::max(1, data.NumPoints()));

  double held_sse = 0.0;
  int held_points = 0;
  for (int v = 0; v < n; ++v) {
    std::vector<int> keep;
    for (int i = 0; i < n; ++i) {
      if (i != v) keep.push_back(i);
    }
    const CalibrationData train = data.Subset(keep);
    CameraIntrinsics refit = intrinsics;
    std::vector<Pose> train_poses = CalibrationData::SelectViews(poses, keep);
    const LmSummary s = RefineLm(train, mask, options.lm, &refit, &train_poses);
    if (!s.usable) {
      result.error = "refit without view '" + data.views[v].name + "' failed: " + s.BriefReport();
      return result;
    }
    const CalibrationData held = data.Subset({v});
    std::vector<Pose> held_pose = {poses[v]};
    const LmSummary ps = RefinePoses(held, refit, options.lm, &held_pose);
    if (!ps.usable) {
      result.error =
          "pose of held-out view '" + data.views[v].name + "' failed: " + ps.BriefReport();
      return result;
    }
    const int np = data.views[v].NumPoints();
    result.views.push_back({data.views[v].name, np, std::sqrt(ps.final_sse_px2 / std::max(1, np))});
    held_sse += ps.final_sse_px2;
    held_points += np;
  }
  result.held_out_rms_px = std::sqrt(held_sse / std::max(1, held_points));

  if (options.split_half && n >= 4) {
    std::vector<int> even, odd;
    for (int i = 0; i < n; ++i) (i % 2 == 0 ? even : odd).push_back(i);
    CameraIntrinsics model[2] = {intrinsics, intrinsics};
    CalibrationUncertainty unc[2];
    const std::vector<int>* halves[2] = {&even, &odd};
    for (int h = 0; h < 2; ++h) {
      const CalibrationData half = data.Subset(*halves[h]);
      std::vector<Pose> half_poses = CalibrationData::SelectViews(poses, *halves[h]);
      if (!RefineLm(half, mask, options.lm, &model[h], &half_poses).usable) {
        result.error = "split-half refit failed";
        return result;
      }
      unc[h] = EstimateUncertainty(half, mask, model[h], half_poses);
      if (!unc[h].ok) {
        result.error = "split-half uncertainty: " + unc[h].error;
        return result;
      }
    }
    // The predicted difference, measured the same way as the actual one (rotation absorbed):
    // draw models from each half's covariance and compare them with that half's estimate.
    const ProjectionUncertaintyOptions grid;
    const ProjectionDifference d =
        CompareProjections(model[0], model[1], data.image_size, grid.grid_cols, grid.grid_rows);
    std::mt19937_64 rng(options.seed);
    std::normal_distribution<double> normal(0.0, 1.0);
    const std::vector<int> free = mask.FreeIndices();
    double predicted2 = 0.0;
    for (int h = 0; h < 2; ++h) {
      const Eigen::MatrixXd l = unc[h].covariance.llt().matrixL();
      double sum2 = 0.0;
      for (int k = 0; k < options.num_samples; ++k) {
        Eigen::VectorXd z(free.size());
        for (int i = 0; i < z.size(); ++i) z[i] = normal(rng);
        const Eigen::VectorXd delta = l * z;
        auto p = model[h].ToArray();
        for (size_t f = 0; f < free.size(); ++f) p[free[f]] += delta[f];
        const ProjectionDifference dk =
            CompareProjections(CameraIntrinsics::FromArray(model[h].model, p.data()), model[h],
                               data.image_size, grid.grid_cols, grid.grid_rows);
        sum2 += dk.rms_px * dk.rms_px;
      }
      predicted2 += sum2 / options.num_samples;
    }
    result.split_half_difference_px = d.rms_px;
    result.split_half_predicted_px = std::sqrt(predicted2);
    result.split_half_run = true;
    result.split_half_ratio = result.split_half_difference_px / result.split_half_predicted_px;
  }
  result.ok = true;
  return result;
}

}  // namespace calibd
