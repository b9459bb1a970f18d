#include "core/camera_model.h"

#include <Eigen/Geometry>

namespace calibd {

std::array<double, CameraIntrinsics::kNumParams> CameraIntrinsics::ToArray() const {
  return {fx_px, fy_px, skew_px, cx_px, cy_px, k1, k2, p1, p2, k3};
}

CameraIntrinsics CameraIntrinsics::FromArray(const double* p) {
  CameraIntrinsics c;
  c.fx_px = p[kFx];
  c.fy_px = p[kFy];
  c.skew_px = p[kSkew];
  c.cx_px = p[kCx];
  c.cy_px = p[kCy];
  c.k1 = p[kK1];
  c.k2 = p[kK2];
  c.p1 = p[kP1];
  c.p2 = p[kP2];
  c.k3 = p[kK3];
  return c;
}

cv::Matx33d CameraIntrinsics::CameraMatrix() const {
  return cv::Matx33d(fx_px, skew_px, cx_px, 0.0, fy_px, cy_px, 0.0, 0.0, 1.0);
}

std::array<double, 5> CameraIntrinsics::Distortion() const { return {k1, k2, p1, p2, k3}; }

CameraIntrinsics CameraIntrinsics::FromOpenCv(const cv::Matx33d& k, const std::vector<double>& d) {
  CameraIntrinsics c;
  c.fx_px = k(0, 0);
  c.skew_px = k(0, 1);
  c.cx_px = k(0, 2);
  c.fy_px = k(1, 1);
  c.cy_px = k(1, 2);
  auto at = [&](size_t i) { return i < d.size() ? d[i] : 0.0; };
  c.k1 = at(0);
  c.k2 = at(1);
  c.p1 = at(2);
  c.p2 = at(3);
  c.k3 = at(4);
  return c;
}

Eigen::Vector2d Project(const CameraIntrinsics& intrinsics, const Eigen::Vector3d& p_in_cam) {
  const auto params = intrinsics.ToArray();
  double uv[2];
  DistortAndApplyCameraMatrix(params.data(), p_in_cam.x() / p_in_cam.z(),
                              p_in_cam.y() / p_in_cam.z(), uv);
  return {uv[0], uv[1]};
}

Eigen::Vector2d ProjectBoardPoint(const CameraIntrinsics& intrinsics, const Pose& cam_from_board,
                                  const Eigen::Vector3d& p_in_board) {
  const auto params = intrinsics.ToArray();
  double uv[2];
  ProjectBoardPoint(params.data(), cam_from_board.rvec.data(), cam_from_board.tvec_mm.data(),
                    p_in_board.data(), uv);
  return {uv[0], uv[1]};
}

bool Unproject(const CameraIntrinsics& c, const Eigen::Vector2d& uv_px, Eigen::Vector2d* xy) {
  const auto params = c.ToArray();
  // Undistorted guess from the camera matrix alone.
  const double yd0 = (uv_px.y() - c.cy_px) / c.fy_px;
  const double xd0 = (uv_px.x() - c.cx_px - c.skew_px * yd0) / c.fx_px;
  Eigen::Vector2d x(xd0, yd0);
  constexpr double kStep = 1e-7;
  for (int it = 0; it < 50; ++it) {
    double uv[2];
    DistortAndApplyCameraMatrix(params.data(), x.x(), x.y(), uv);
    const Eigen::Vector2d r(uv[0] - uv_px.x(), uv[1] - uv_px.y());
    if (r.norm() < 1e-9) {
      *xy = x;
      return true;
    }
    // Numerical 2x2 Jacobian: cheap, and this is not on any hot path.
    Eigen::Matrix2d jac;
    for (int k = 0; k < 2; ++k) {
      Eigen::Vector2d xp = x;
      xp[k] += kStep;
      double uvp[2];
      DistortAndApplyCameraMatrix(params.data(), xp.x(), xp.y(), uvp);
      jac(0, k) = (uvp[0] - uv[0]) / kStep;
      jac(1, k) = (uvp[1] - uv[1]) / kStep;
    }
    x -= jac.lu().solve(r);
    if (!x.allFinite()) return false;
  }
  double uv[2];
  DistortAndApplyCameraMatrix(params.data(), x.x(), x.y(), uv);
  *xy = x;
  return std::hypot(uv[0] - uv_px.x(), uv[1] - uv_px.y()) < 1e-6;
}

Eigen::Matrix3d RotationFromAngleAxis(const Eigen::Vector3d& rvec) {
  const double theta = rvec.norm();
  if (theta < 1e-15) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(theta, rvec / theta).toRotationMatrix();
}

Eigen::Vector3d AngleAxisFromRotation(const Eigen::Matrix3d& rotation) {
  const Eigen::AngleAxisd aa(rotation);
  return aa.angle() * aa.axis();
}

void to_json(nlohmann::json& j, const CameraIntrinsics& c) {
  j = nlohmann::json{{"fx", c.fx_px}, {"fy", c.fy_px}, {"skew", c.skew_px}, {"cx", c.cx_px},
                     {"cy", c.cy_px}, {"k1", c.k1},    {"k2", c.k2},        {"p1", c.p1},
                     {"p2", c.p2},    {"k3", c.k3}};
}

void from_json(const nlohmann::json& j, CameraIntrinsics& c) {
  c.fx_px = j.at("fx").get<double>();
  c.fy_px = j.at("fy").get<double>();
  c.skew_px = j.value("skew", 0.0);
  c.cx_px = j.at("cx").get<double>();
  c.cy_px = j.at("cy").get<double>();
  c.k1 = j.value("k1", 0.0);
  c.k2 = j.value("k2", 0.0);
  c.p1 = j.value("p1", 0.0);
  c.p2 = j.value("p2", 0.0);
  c.k3 = j.value("k3", 0.0);
}

}  // namespace calibd
