#include "core/model_comparison.h"

#include <cmath>
#include <vector>

#include <Eigen/LU>
#include <Eigen/SVD>

namespace calibd {

namespace {

// The grid's pixels both models unproject, their rays, and the fitted rotation.
struct GridRays {
  std::vector<Eigen::Vector2d> pixels;
  std::vector<Eigen::Vector3d> rays_a, rays_b;
  Eigen::Matrix3d b_from_a = Eigen::Matrix3d::Identity();
};

GridRays Rays(const CameraIntrinsics& a, const CameraIntrinsics& b, ImageSize size, int grid_cols,
              int grid_rows, bool fit_rotation) {
  GridRays g;
  for (int r = 0; r < grid_rows; ++r) {
    for (int c = 0; c < grid_cols; ++c) {
      const Eigen::Vector2d q(c * (size.width - 1.0) / std::max(1, grid_cols - 1),
                              r * (size.height - 1.0) / std::max(1, grid_rows - 1));
      Eigen::Vector2d xa, xb;
      if (!Unproject(a, q, &xa) || !Unproject(b, q, &xb)) continue;
      g.pixels.push_back(q);
      g.rays_a.push_back(Eigen::Vector3d(xa.x(), xa.y(), 1.0).normalized());
      g.rays_b.push_back(Eigen::Vector3d(xb.x(), xb.y(), 1.0).normalized());
    }
  }
  if (fit_rotation && !g.pixels.empty()) {
    // Kabsch: the rotation taking A's rays onto B's rays of the same pixels, least squares.
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (size_t i = 0; i < g.pixels.size(); ++i) cov += g.rays_b[i] * g.rays_a[i].transpose();
    Eigen::JacobiSVD<Eigen::Matrix3d> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Eigen::Matrix3d fix = Eigen::Matrix3d::Identity();
    fix(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0;
    g.b_from_a = svd.matrixU() * fix * svd.matrixV().transpose();
  }
  return g;
}

// The difference over the grid pixels `in` accepts.
template <typename Predicate>
ProjectionDifference Difference(const CameraIntrinsics& b, const GridRays& g, Predicate in) {
  ProjectionDifference d;
  d.b_from_a = g.b_from_a;
  double sum2 = 0.0;
  for (size_t i = 0; i < g.pixels.size(); ++i) {
    if (!in(g.pixels[i])) continue;
    const Eigen::Vector2d back = Project(b, g.b_from_a * g.rays_a[i]);
    const double e = (back - g.pixels[i]).norm();
    sum2 += e * e;
    d.max_px = std::max(d.max_px, e);
    ++d.num_points;
  }
  if (d.num_points > 0) d.rms_px = std::sqrt(sum2 / d.num_points);
  return d;
}

}  // namespace

ProjectionDifference CompareProjections(const CameraIntrinsics& a, const CameraIntrinsics& b,
                                        ImageSize size, int grid_cols, int grid_rows,
                                        bool fit_rotation) {
  const GridRays g = Rays(a, b, size, grid_cols, grid_rows, fit_rotation);
  return Difference(b, g, [](const Eigen::Vector2d&) { return true; });
}

ProjectionDifferenceByRegion CompareProjectionsByRegion(const CameraIntrinsics& a,
                                                        const CameraIntrinsics& b, ImageSize size,
                                                        double ring_fraction, int grid_cols,
                                                        int grid_rows, bool fit_rotation) {
  const GridRays g = Rays(a, b, size, grid_cols, grid_rows, fit_rotation);
  const double ru = ring_fraction * size.width, rv = ring_fraction * size.height;
  const double w1 = size.width - 1.0, h1 = size.height - 1.0;
  ProjectionDifferenceByRegion out;
  out.whole = Difference(b, g, [](const Eigen::Vector2d&) { return true; });
  out.outer_ring = Difference(b, g, [&](const Eigen::Vector2d& q) {
    return q.x() < ru || q.x() > w1 - ru || q.y() < rv || q.y() > h1 - rv;
  });
  return out;
}

}  // namespace calibd
