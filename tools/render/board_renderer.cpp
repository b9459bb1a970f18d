#include "tools/render/board_renderer.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <memory>
#include <mutex>
#include <numbers>

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <opencv2/imgproc.hpp>
#include <unsupported/Eigen/AutoDiff>

namespace calibd {
namespace {

std::string Num(double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%g", v);
  return buf;
}

// Platform-independent random numbers (std distributions differ between standard libraries).
class SplitMix64 {
 public:
  explicit SplitMix64(std::uint64_t seed) : state_(seed) {}
  std::uint64_t Next() {
    std::uint64_t z = (state_ += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  // Uniform in [0, 1).
  double Uniform() { return static_cast<double>(Next() >> 11) * 0x1.0p-53; }
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }

 private:
  std::uint64_t state_;
};

// The lattice generator g for a Fibonacci number n (n = F_k, g = F_(k-1)); for other n the
// nearest lower ratio n / phi, which is still a good rank-1 lattice.
int FibonacciPartner(int n) {
  int a = 1, b = 1;
  while (b < n) {
    const int c = a + b;
    a = b;
    b = c;
  }
  return b == n ? a : std::max(1, static_cast<int>(n / 1.6180339887498949));
}

void AbortIfInvalid(const std::vector<std::string>& errors, const char* what) {
  if (errors.empty()) return;
  std::fprintf(stderr, "%s:%d: invalid %s: %s\n", __FILE__, __LINE__, what, errors[0].c_str());
  std::abort();
}

// Board-plane homography inverse: maps a normalized ray (x, y, 1) to q with
// (X, Y, 1) = q / q.z; q.z > 0 iff the plane point lies in front of the camera.
Eigen::Matrix3d BoardFromRay(const Pose& pose) {
  const Eigen::Matrix3d r = RotationFromAngleAxis(pose.rvec);
  Eigen::Matrix3d h;
  h.col(0) = r.col(0);
  h.col(1) = r.col(1);
  h.col(2) = pose.tvec_mm;
  return h.inverse();
}

Pose Interpolate(const Pose& a, const Pose& b, double t) {
  const double na = a.rvec.norm(), nb = b.rvec.norm();
  const Eigen::Quaterniond qa(na > 0 ? Eigen::AngleAxisd(na, a.rvec / na)
                                     : Eigen::AngleAxisd(0, Eigen::Vector3d::UnitX()));
  const Eigen::Quaterniond qb(nb > 0 ? Eigen::AngleAxisd(nb, b.rvec / nb)
                                     : Eigen::AngleAxisd(0, Eigen::Vector3d::UnitX()));
  Pose p;
  p.rvec = AngleAxisFromRotation(qa.slerp(t, qb).toRotationMatrix());
  p.tvec_mm = (1.0 - t) * a.tvec_mm + t * b.tvec_mm;
  return p;
}

// Distorted pixel of normalized (x, y) and its 2x2 Jacobian d(u, v)/d(x, y): opencv5 by hand
// (as always, so its renders stay bit for bit), the other models by automatic differentiation
// of core's projection template.
void ProjectWithJacobian(const CameraIntrinsics& c, double x, double y, double uv[2],
                         Eigen::Matrix2d* jac) {
  if (c.model != LensModel::kOpenCv5) {
    using Jet = Eigen::AutoDiffScalar<Eigen::Vector2d>;
    const auto packed = c.ToArray();
    Jet params[CameraIntrinsics::kNumParams];
    for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
      params[i] = Jet(packed[i]);
      params[i].derivatives().setZero();
    }
    const Jet jx(x, 2, 0), jy(y, 2, 1);
    Jet out[2];
    DistortAndApplyCameraMatrix(c.model, params, jx, jy, out);
    uv[0] = out[0].value();
    uv[1] = out[1].value();
    jac->row(0) = out[0].derivatives().transpose();
    jac->row(1) = out[1].derivatives().transpose();
    return;
  }
  const double r2 = x * x + y * y;
  const double radial = 1.0 + r2 * (c.k1 + r2 * (c.k2 + r2 * c.k3));
  const double dradial_dr2 = c.k1 + r2 * (2.0 * c.k2 + 3.0 * r2 * c.k3);
  const double xd = x * radial + 2.0 * c.p1 * x * y + c.p2 * (r2 + 2.0 * x * x);
  const double yd = y * radial + c.p1 * (r2 + 2.0 * y * y) + 2.0 * c.p2 * x * y;
  const double dxd_dx = radial + x * dradial_dr2 * 2.0 * x + 2.0 * c.p1 * y + c.p2 * 6.0 * x;
  const double dxd_dy = x * dradial_dr2 * 2.0 * y + 2.0 * c.p1 * x + c.p2 * 2.0 * y;
  const double dyd_dx = y * dradial_dr2 * 2.0 * x + c.p1 * 2.0 * x + 2.0 * c.p2 * y;
  const double dyd_dy = radial + y * dradial_dr2 * 2.0 * y + c.p1 * 6.0 * y + 2.0 * c.p2 * x;
  uv[0] = c.fx_px * xd + c.skew_px * yd + c.cx_px;
  uv[1] = c.fy_px * yd + c.cy_px;
  (*jac)(0, 0) = c.fx_px * dxd_dx + c.skew_px * dyd_dx;
  (*jac)(0, 1) = c.fx_px * dxd_dy + c.skew_px * dyd_dy;
  (*jac)(1, 0) = c.fy_px * dyd_dx;
  (*jac)(1, 1) = c.fy_px * dyd_dy;
}

// Smooth background texture, a sum of a few random plane waves in image coordinates.
struct Texture {
  static constexpr int kNumWaves = 4;
  double kx[kNumWaves], ky[kNumWaves], phase[kNumWaves];
  double amplitude = 0.0, level = 0.0;
  Texture(const RenderOptions& o) {
    SplitMix64 rng(o.seed ^ 0x5DEECE66Dull);
    for (int i = 0; i < kNumWaves; ++i) {
      const double wavelength = rng.Uniform(120.0, 500.0);
      const double dir = rng.Uniform(0.0, 2.0 * std::numbers::pi);
      kx[i] = 2.0 * std::numbers::pi / wavelength * std::cos(dir);
      ky[i] = 2.0 * std::numbers::pi / wavelength * std::sin(dir);
      phase[i] = rng.Uniform(0.0, 2.0 * std::numbers::pi);
    }
    amplitude = o.background_texture / kNumWaves;
    level = o.background_level;
  }
  double At(double u, double v) const {
    double s = 0.0;
    for (int i = 0; i < kNumWaves; ++i) s += std::sin(kx[i] * u + ky[i] * v + phase[i]);
    return level + amplitude * s;
  }
};

// The pixel rays of one camera: at each pixel centre, the exact inverse of the camera model
// (by Newton's method, warm-started from the previous pixel of the row) and the inverse of the
// projection's Jacobian there. They depend only on the camera and the image size, so a
// sequence of frames (or views) of one camera computes them once: the most recent camera's
// rays are kept, and a frame rendered from them is bit-identical to one that solved them anew.
struct PixelRays {
  std::array<double, CameraIntrinsics::kNumParams> camera;
  LensModel model = LensModel::kOpenCv5;
  ImageSize size;
  std::vector<unsigned char> converged;  // row-major, width * height
  std::vector<Eigen::Vector2d> xy;       // normalized, distorted-free ray coordinates
  std::vector<Eigen::Matrix2d> jinv;     // d(x, y)/d(u, v)
};

std::shared_ptr<const PixelRays> SolvePixelRays(const CameraIntrinsics& camera,
                                                const ImageSize& size) {
  auto rays = std::make_shared<PixelRays>();
  rays->camera = camera.ToArray();
  rays->model = camera.model;
  rays->size = size;
  const int width = size.width, height = size.height;
  const size_t n = static_cast<size_t>(width) * height;
  rays->converged.assign(n, 0);
  rays->xy.resize(n);
  rays->jinv.resize(n);
  cv::parallel_for_(cv::Range(0, height), [&](const cv::Range& range) {
    for (int v = range.start; v < range.end; ++v) {
      Eigen::Vector2d xy;
      if (!Unproject(camera, Eigen::Vector2d(0.0, v), &xy)) {
        xy =
            Eigen::Vector2d((0.0 - camera.cx_px) / camera.fx_px, (v - camera.cy_px) / camera.fy_px);
      }
      for (int u = 0; u < width; ++u) {
        const size_t at = static_cast<size_t>(v) * width + u;
        double uv[2];
        Eigen::Matrix2d jac;
        bool converged = false;
        for (int it = 0; it < 20; ++it) {
          ProjectWithJacobian(camera, xy.x(), xy.y(), uv, &jac);
          const Eigen::Vector2d r(uv[0] - u, uv[1] - v);
          if (r.squaredNorm() < 1e-18) {
            converged = true;
            break;
          }
          xy -= jac.inverse() * r;
        }
        if (!converged || !xy.allFinite()) {
          // Outside the model's valid region: nothing of the board can be seen there.
          xy = Eigen::Vector2d((u + 1.0 - camera.cx_px) / camera.fx_px,
                               (v - camera.cy_px) / camera.fy_px);
          continue;
        }
        rays->converged[at] = 1;
        rays->xy[at] = xy;
        rays->jinv[at] = jac.inverse();
      }
    }
  });
  return rays;
}

// The background texture at every pixel centre, for one texture and image size (kept like the
// rays: the frames of a sequence share their texture).
struct TextureImage {
  std::array<double, 3 * Texture::kNumWaves + 2> key;
  ImageSize size;
  std::vector<double> value;  // row-major
};

std::array<double, 3 * Texture::kNumWaves + 2> TextureKey(const Texture& t) {
  std::array<double, 3 * Texture::kNumWaves + 2> key;
  for (int i = 0; i < Texture::kNumWaves; ++i) {
    key[3 * i] = t.kx[i];
    key[3 * i + 1] = t.ky[i];
    key[3 * i + 2] = t.phase[i];
  }
  key[3 * Texture::kNumWaves] = t.amplitude;
  key[3 * Texture::kNumWaves + 1] = t.level;
  return key;
}

std::shared_ptr<const TextureImage> DrawTexture(const Texture& texture, const ImageSize& size) {
  auto image = std::make_shared<TextureImage>();
  image->key = TextureKey(texture);
  image->size = size;
  image->value.resize(static_cast<size_t>(size.width) * size.height);
  cv::parallel_for_(cv::Range(0, size.height), [&](const cv::Range& range) {
    for (int v = range.start; v < range.end; ++v) {
      for (int u = 0; u < size.width; ++u) {
        image->value[static_cast<size_t>(v) * size.width + u] = texture.At(u, v);
      }
    }
  });
  return image;
}

// The most recent rays and texture, shared by every thread that renders.
std::mutex g_cache_mu;
std::shared_ptr<const PixelRays> g_rays;
std::shared_ptr<const TextureImage> g_texture;

std::shared_ptr<const PixelRays> RaysFor(const CameraIntrinsics& camera, const ImageSize& size) {
  {
    std::lock_guard<std::mutex> lock(g_cache_mu);
    if (g_rays && g_rays->camera == camera.ToArray() && g_rays->model == camera.model &&
        g_rays->size == size) {
      return g_rays;
    }
  }
  auto rays = SolvePixelRays(camera, size);
  std::lock_guard<std::mutex> lock(g_cache_mu);
  g_rays = rays;
  return rays;
}

std::shared_ptr<const TextureImage> TextureFor(const Texture& texture, const ImageSize& size) {
  {
    std::lock_guard<std::mutex> lock(g_cache_mu);
    if (g_texture && g_texture->key == TextureKey(texture) && g_texture->size == size) {
      return g_texture;
    }
  }
  auto image = DrawTexture(texture, size);
  std::lock_guard<std::mutex> lock(g_cache_mu);
  g_texture = image;
  return image;
}

}  // namespace

std::vector<std::string> RenderOptions::Validate() const {
  std::vector<std::string> e;
  if (supersample < 1 || supersample > 16) {
    e.push_back("render.supersample = " + std::to_string(supersample) + ": must be in [1, 16]");
  }
  if (edge_samples < 16 || edge_samples > 4096) {
    e.push_back("render.edge_samples = " + std::to_string(edge_samples) +
                ": must be in [16, 4096]");
  }
  if (!(blur_sigma_px >= 0.0) || !std::isfinite(blur_sigma_px)) {
    e.push_back("render.blur_sigma_px = " + Num(blur_sigma_px) + ": must be >= 0");
  }
  if (!(noise_sigma >= 0.0) || !std::isfinite(noise_sigma)) {
    e.push_back("render.noise_sigma = " + Num(noise_sigma) + ": must be >= 0");
  }
  auto level = [&](const char* name, double v) {
    if (!(v >= 0.0 && v <= 255.0)) {
      e.push_back(std::string("render.") + name + " = " + Num(v) + ": must be in [0, 255]");
    }
  };
  level("black_level", black_level);
  level("white_level", white_level);
  level("background_level", background_level);
  if (!(black_level < white_level)) {
    e.push_back("render.black_level = " + Num(black_level) +
                ": must be < render.white_level = " + Num(white_level));
  }
  if (!(background_texture >= 0.0) || !std::isfinite(background_texture)) {
    e.push_back("render.background_texture = " + Num(background_texture) + ": must be >= 0");
  }
  if (!(margin_squares >= 0.0) || !std::isfinite(margin_squares)) {
    e.push_back("render.margin_squares = " + Num(margin_squares) + ": must be >= 0");
  }
  if (num_time_samples < 1 || num_time_samples > 64) {
    e.push_back("render.num_time_samples = " + std::to_string(num_time_samples) +
                ": must be in [1, 64]");
  }
  return e;
}

namespace {

// The chessboard's squares: (cols + 1) x (rows + 1) of them, square (ix, iy) =
// floor(board / s) black when ix + iy is even; colour changes only on the square lines.
struct ChessPattern {
  double s;
  int cols, rows;
  int Square(double bx, double by, double inv_s) const {
    const long ix = static_cast<long>(std::floor(bx * inv_s));
    const long iy = static_cast<long>(std::floor(by * inv_s));
    return ((ix + iy) & 1) == 0 ? 0 : 1;
  }
  bool ClearOfMarkers(double, double, double, double) const { return true; }
};

// The ChArUco board (core/charuco_board.h): the chessboard of squares_x x squares_y squares
// (the same square colours as ChessPattern), and in each white square a marker of
// (bits + 2)^2 square cells; the cells' edges are colour boundaries too, so the same exact
// area integration applies.
struct CharucoPattern {
  double s;
  int cols, rows;  // inner corners, as ChessPattern
  double inset, marker, cell;
  int cells_per_side;
  const CharucoBoardSpec* board;
  std::vector<std::vector<unsigned char>> cells;  // by marker id

  explicit CharucoPattern(const CharucoBoardSpec& b)
      : s(b.square_mm),
        cols(b.squares_x - 1),
        rows(b.squares_y - 1),
        inset((b.square_mm - b.marker_mm) / 2.0),
        marker(b.marker_mm),
        cell(b.marker_mm / (b.MarkerBits() + 2)),
        cells_per_side(b.MarkerBits() + 2),
        board(&b) {
    for (int id = 0; id < b.NumMarkers(); ++id) cells.push_back(b.MarkerCells(id));
  }
  int Square(double bx, double by, double inv_s) const {
    const long ix = static_cast<long>(std::floor(bx * inv_s));
    const long iy = static_cast<long>(std::floor(by * inv_s));
    if (((ix + iy) & 1) == 0) return 0;
    // A white square: square (ix + 1, iy + 1) of the board, holding a marker.
    const int id = board->MarkerAt(static_cast<int>(ix) + 1, static_cast<int>(iy) + 1);
    if (id < 0) return 1;
    const double lx = bx - (ix * s + inset), ly = by - (iy * s + inset);
    if (!(lx >= 0.0 && lx < marker && ly >= 0.0 && ly < marker)) return 1;
    const int cx = std::min(static_cast<int>(lx / cell), cells_per_side - 1);
    const int cy = std::min(static_cast<int>(ly / cell), cells_per_side - 1);
    return cells[id][static_cast<size_t>(cy) * cells_per_side + cx] ? 0 : 1;
  }
  // True when a footprint of half-size (ex, ey) around (bx, by), inside one square, sees one
  // colour of the square's marker: it misses the marker along an axis, or it crosses no cell
  // line along either axis (every cell line of the marker, its outline included, counts).
  bool ClearOfMarkers(double bx, double by, double ex, double ey) const {
    const double fx = std::floor(bx / s), fy = std::floor(by / s);
    if (board->MarkerAt(static_cast<int>(fx) + 1, static_cast<int>(fy) + 1) < 0) return true;
    auto in_band = [&](double b, double f, double e) {
      const double lo = f * s + inset;
      return b + e >= lo && b - e <= lo + marker;
    };
    auto clear = [&](double b, double f, double e) {
      const double t = (b - (f * s + inset)) / cell;
      const double c = std::clamp(std::round(t), 0.0, static_cast<double>(cells_per_side));
      return std::abs(b - (f * s + inset + c * cell)) > e;
    };
    if (!in_band(bx, fx, ex) || !in_band(by, fy, ey)) return true;
    return clear(bx, fx, ex) && clear(by, fy, ey);
  }
};

// Fraction of pixel (u, v)'s area [u - 0.5, u + 0.5) x [v - 0.5, v + 0.5) inside a convex
// polygon: the pixel square clipped by each of the polygon's edges (Sutherland-Hodgman),
// then the clipped polygon's area. Exact.
double ConvexCoverage(const std::vector<Eigen::Vector2d>& polygon, double orientation, int u,
                      int v) {
  std::vector<Eigen::Vector2d> poly = {
      {u - 0.5, v - 0.5}, {u + 0.5, v - 0.5}, {u + 0.5, v + 0.5}, {u - 0.5, v + 0.5}};
  std::vector<Eigen::Vector2d> next;
  const size_t n = polygon.size();
  for (size_t k = 0; k < n && !poly.empty(); ++k) {
    const Eigen::Vector2d a = polygon[k], b = polygon[(k + 1) % n];
    auto side = [&](const Eigen::Vector2d& p) {
      return orientation * ((b.x() - a.x()) * (p.y() - a.y()) - (b.y() - a.y()) * (p.x() - a.x()));
    };
    next.clear();
    for (size_t i = 0; i < poly.size(); ++i) {
      const Eigen::Vector2d& p = poly[i];
      const Eigen::Vector2d& q = poly[(i + 1) % poly.size()];
      const double sp = side(p), sq = side(q);
      if (sp >= 0.0) next.push_back(p);
      if ((sp >= 0.0) != (sq >= 0.0)) next.push_back(p + (q - p) * (sp / (sp - sq)));
    }
    poly.swap(next);
  }
  double area = 0.0;
  for (size_t i = 0; i < poly.size(); ++i) {
    const Eigen::Vector2d& p = poly[i];
    const Eigen::Vector2d& q = poly[(i + 1) % poly.size()];
    area += p.x() * q.y() - q.x() * p.y();
  }
  return std::abs(area) / 2.0;
}

void DrawOccluders(const std::vector<Occluder>& occluders, cv::Mat* radiance) {
  for (const Occluder& o : occluders) {
    double signed_area = 0.0;
    double u0 = 1e300, u1 = -1e300, v0 = 1e300, v1 = -1e300;
    for (size_t i = 0; i < o.polygon_px.size(); ++i) {
      const Eigen::Vector2d& p = o.polygon_px[i];
      const Eigen::Vector2d& q = o.polygon_px[(i + 1) % o.polygon_px.size()];
      signed_area += p.x() * q.y() - q.x() * p.y();
      u0 = std::min(u0, p.x());
      u1 = std::max(u1, p.x());
      v0 = std::min(v0, p.y());
      v1 = std::max(v1, p.y());
    }
    const double orientation = signed_area >= 0.0 ? 1.0 : -1.0;
    const int first_u = std::max(0, static_cast<int>(std::floor(u0 + 0.5)));
    const int last_u = std::min(radiance->cols - 1, static_cast<int>(std::ceil(u1 + 0.5)));
    const int first_v = std::max(0, static_cast<int>(std::floor(v0 + 0.5)));
    const int last_v = std::min(radiance->rows - 1, static_cast<int>(std::ceil(v1 + 0.5)));
    for (int v = first_v; v <= last_v; ++v) {
      float* row = radiance->ptr<float>(v);
      for (int u = first_u; u <= last_u; ++u) {
        const double a = ConvexCoverage(o.polygon_px, orientation, u, v);
        if (a > 0.0) row[u] = static_cast<float>((1.0 - a) * row[u] + a * o.level);
      }
    }
  }
}

template <typename Pattern>
cv::Mat RenderPattern(const CameraIntrinsics& camera, const ImageSize& image_size,
                      const Pattern& pattern, const Pose& cam_from_board,
                      const RenderOptions& options, const std::optional<Pose>& pose_end,
                      const std::vector<Occluder>& occluders) {
  if (image_size.width < 1 || image_size.height < 1) {
    AbortIfInvalid({"image_size: must be at least 1 x 1"}, "ImageSize");
  }
  const int width = image_size.width, height = image_size.height;
  const int ss = options.supersample;
  const int num_t = pose_end ? options.num_time_samples : 1;
  std::vector<Eigen::Matrix3d> board_from_ray;
  for (int k = 0; k < num_t; ++k) {
    const Pose p =
        pose_end ? Interpolate(cam_from_board, *pose_end, (k + 0.5) / num_t) : cam_from_board;
    board_from_ray.push_back(BoardFromRay(p));
  }
  const double s = pattern.s;
  const double inv_s = 1.0 / s;
  const double sq_x0 = -s, sq_x1 = pattern.cols * s, sq_y0 = -s, sq_y1 = pattern.rows * s;
  const double m = options.margin_squares * s;
  const double b_x0 = sq_x0 - m, b_x1 = sq_x1 + m, b_y0 = sq_y0 - m, b_y1 = sq_y1 + m;
  const Texture texture(options);
  const double black = options.black_level, white = options.white_level;

  // Where the board can be seen: the bounding box, in normalized ray coordinates, of the board's
  // outline (margin included) over every time sample. When the outline is wholly in front of
  // the camera, the rays that meet the board lie inside its projected (convex) quadrilateral,
  // so a pixel whose footprint stays outside the box sees only background in every sample: it
  // gets exactly the sum the sample loop would add, without classifying a point.
  bool board_box_valid = true;
  double box_x0 = std::numeric_limits<double>::infinity(), box_x1 = -box_x0;
  double box_y0 = box_x0, box_y1 = -box_x0;
  for (const Eigen::Matrix3d& h : board_from_ray) {
    const Eigen::Matrix3d cam_from_plane = h.inverse();
    for (const auto& [bx, by] : {std::pair{b_x0, b_y0}, std::pair{b_x1, b_y0},
                                 std::pair{b_x1, b_y1}, std::pair{b_x0, b_y1}}) {
      const Eigen::Vector3d p = cam_from_plane * Eigen::Vector3d(bx, by, 1.0);
      if (!(p.z() > 1e-9) || !p.allFinite()) board_box_valid = false;
      box_x0 = std::min(box_x0, p.x() / p.z());
      box_x1 = std::max(box_x1, p.x() / p.z());
      box_y0 = std::min(box_y0, p.y() / p.z());
      box_y1 = std::max(box_y1, p.y() / p.z());
    }
  }

  // Uniformity probe: a (ss + 1)^2 grid spanning the pixel including its borders.
  std::vector<double> probe(ss + 1);
  for (int i = 0; i <= ss; ++i) probe[i] = -0.5 + static_cast<double>(i) / ss;
  // Pixels the probe finds not uniform are integrated over a rank-1 Fibonacci lattice, whose
  // points have distinct projections on both axes (so axis-aligned edges are not quantized to
  // 1/ss of a pixel as on a regular grid, which biases their position).
  const int num_lattice = options.edge_samples;
  const int lattice_step = FibonacciPartner(num_lattice);
  std::vector<double> lattice_x(num_lattice), lattice_y(num_lattice);
  for (int i = 0; i < num_lattice; ++i) {
    lattice_x[i] = (i + 0.5) / num_lattice - 0.5;
    lattice_y[i] =
        (static_cast<double>((static_cast<long>(i) * lattice_step) % num_lattice) + 0.5) /
            num_lattice -
        0.5;
  }
  // 0 = black, 1 = white, 2 = background.
  auto classify = [&](const Eigen::Matrix3d& h, double x, double y) {
    const double qz = h(2, 0) * x + h(2, 1) * y + h(2, 2);
    if (!(qz > 0.0)) return 2;
    const double bx = (h(0, 0) * x + h(0, 1) * y + h(0, 2)) / qz;
    const double by = (h(1, 0) * x + h(1, 1) * y + h(1, 2)) / qz;
    if (!(bx >= b_x0 && bx < b_x1 && by >= b_y0 && by < b_y1)) return 2;
    if (!(bx >= sq_x0 && bx < sq_x1 && by >= sq_y0 && by < sq_y1)) return 1;
    return pattern.Square(bx, by, inv_s);
  };

  const std::shared_ptr<const PixelRays> rays = RaysFor(camera, image_size);
  const std::shared_ptr<const TextureImage> background = TextureFor(texture, image_size);
  cv::Mat radiance(height, width, CV_32F);
  cv::parallel_for_(cv::Range(0, height), [&](const cv::Range& range) {
    for (int v = range.start; v < range.end; ++v) {
      float* out = radiance.ptr<float>(v);
      // The exact inverse of the camera model at each pixel centre (PixelRays); sub-samples use
      // the local linearization (error < 1e-6 px for any realistic distortion over half a pixel).
      for (int u = 0; u < width; ++u) {
        const size_t at = static_cast<size_t>(v) * width + u;
        const double bg = background->value[at];
        if (!rays->converged[at]) {
          // Outside the model's valid region: nothing of the board can be seen there.
          out[u] = static_cast<float>(bg);
          continue;
        }
        const Eigen::Vector2d& xy = rays->xy[at];
        const Eigen::Matrix2d& jinv = rays->jinv[at];
        if (board_box_valid) {
          // Twice the pixel's half-footprint (probes and lattice stay within +-0.5 px), and
          // some slack for rounding.
          const double fx = std::abs(jinv(0, 0)) + std::abs(jinv(0, 1)) + 1e-9;
          const double fy = std::abs(jinv(1, 0)) + std::abs(jinv(1, 1)) + 1e-9;
          if (xy.x() + fx < box_x0 || xy.x() - fx > box_x1 || xy.y() + fy < box_y0 ||
              xy.y() - fy > box_y1) {
            double sum = 0.0;
            for (int k = 0; k < num_t; ++k) sum += bg;
            out[u] = static_cast<float>(sum / num_t);
            continue;
          }
        }
        const double level[3] = {black, white, bg};
        auto value = [&](int cls) { return level[cls]; };
        double sum = 0.0;
        for (int k = 0; k < num_t; ++k) {
          const Eigen::Matrix3d& h = board_from_ray[k];
          auto at = [&](double du, double dv) {
            return classify(h, xy.x() + jinv(0, 0) * du + jinv(0, 1) * dv,
                            xy.y() + jinv(1, 0) * du + jinv(1, 1) * dv);
          };
          // Fast path: the pixel centre's board point and the pixel's footprint on the board
          // (linearized, with 25% slack for curvature). A pixel whose footprint stays clear of
          // every colour boundary sees one colour.
          const double qx = h(0, 0) * xy.x() + h(0, 1) * xy.y() + h(0, 2);
          const double qy = h(1, 0) * xy.x() + h(1, 1) * xy.y() + h(1, 2);
          const double qz = h(2, 0) * xy.x() + h(2, 1) * xy.y() + h(2, 2);
          if (qz > 0.0) {
            const double bx = qx / qz, by = qy / qz;
            // d(bx, by)/d(x, y), then through jinv to d/d(u, v).
            const double dbx_dx = (h(0, 0) - bx * h(2, 0)) / qz;
            const double dbx_dy = (h(0, 1) - bx * h(2, 1)) / qz;
            const double dby_dx = (h(1, 0) - by * h(2, 0)) / qz;
            const double dby_dy = (h(1, 1) - by * h(2, 1)) / qz;
            const double j00 = dbx_dx * jinv(0, 0) + dbx_dy * jinv(1, 0);
            const double j01 = dbx_dx * jinv(0, 1) + dbx_dy * jinv(1, 1);
            const double j10 = dby_dx * jinv(0, 0) + dby_dy * jinv(1, 0);
            const double j11 = dby_dx * jinv(0, 1) + dby_dy * jinv(1, 1);
            const double ex = 0.625 * (std::abs(j00) + std::abs(j01));
            const double ey = 0.625 * (std::abs(j10) + std::abs(j11));
            if (ex < 0.25 * s && ey < 0.25 * s) {
              // Distance to the nearest boundary along each axis: square lines (multiples of s,
              // which include the squares' outer edges) inside the squares and the margin, and
              // the board's outline.
              auto clear = [&](double b, double lo, double hi, double sq_lo, double sq_hi,
                               double e) {
                if (std::abs(b - lo) <= e || std::abs(b - hi) <= e) return false;
                if (b > sq_lo - e && b < sq_hi + e) {
                  const double line = std::round(b * inv_s) * s;
                  return std::abs(b - line) > e;
                }
                return true;
              };
              if (clear(bx, b_x0, b_x1, sq_x0, sq_x1, ex) &&
                  clear(by, b_y0, b_y1, sq_y0, sq_y1, ey) &&
                  pattern.ClearOfMarkers(bx, by, ex, ey)) {
                sum += value(classify(h, xy.x(), xy.y()));
                continue;
              }
            }
          }
          const int first = at(probe[0], probe[0]);
          bool uniform = true;
          for (int j = 0; j <= ss && uniform; ++j) {
            for (int i = 0; i <= ss && uniform; ++i) uniform = at(probe[i], probe[j]) == first;
          }
          if (uniform) {
            sum += value(first);
            continue;
          }
          double part = 0.0;
          for (int i = 0; i < num_lattice; ++i) part += value(at(lattice_x[i], lattice_y[i]));
          sum += part / num_lattice;
        }
        out[u] = static_cast<float>(sum / num_t);
      }
    }
  });

  DrawOccluders(occluders, &radiance);
  if (options.blur_sigma_px > 0.0) {
    cv::GaussianBlur(radiance, radiance, cv::Size(0, 0), options.blur_sigma_px,
                     options.blur_sigma_px, cv::BORDER_REFLECT);
  }
  if (options.noise_sigma > 0.0) {
    cv::Mat noise(height, width, CV_32F);
    cv::RNG rng(options.seed * 0x9E3779B97F4A7C15ull + 1);
    rng.fill(noise, cv::RNG::NORMAL, 0.0, options.noise_sigma);
    radiance += noise;
  }
  cv::Mat image;
  radiance.convertTo(image, CV_8U);  // rounds to nearest and saturates
  return image;
}

}  // namespace

cv::Mat RenderBoardView(const CameraIntrinsics& camera, const ImageSize& image_size,
                        const BoardSpec& board, const Pose& cam_from_board,
                        const RenderOptions& options, const std::optional<Pose>& pose_end) {
  AbortIfInvalid(options.Validate(), "RenderOptions");
  AbortIfInvalid(board.Validate(), "BoardSpec");
  const ChessPattern pattern{board.square_mm, board.cols, board.rows};
  return RenderPattern(camera, image_size, pattern, cam_from_board, options, pose_end, {});
}

std::vector<std::string> ValidateOccluders(const std::vector<Occluder>& occluders) {
  std::vector<std::string> e;
  for (size_t k = 0; k < occluders.size(); ++k) {
    const Occluder& o = occluders[k];
    const std::string name = "occluders[" + std::to_string(k) + "]";
    if (o.polygon_px.size() < 3) {
      e.push_back(name + ".polygon_px has " + std::to_string(o.polygon_px.size()) +
                  " vertices: must have >= 3");
      continue;
    }
    // Convex: every turn the same way (collinear vertices allowed).
    int positive = 0, negative = 0;
    const size_t n = o.polygon_px.size();
    for (size_t i = 0; i < n; ++i) {
      const Eigen::Vector2d a = o.polygon_px[i], b = o.polygon_px[(i + 1) % n],
                            c = o.polygon_px[(i + 2) % n];
      if (!a.allFinite()) e.push_back(name + ".polygon_px: vertices must be finite");
      const double cross = (b - a).x() * (c - b).y() - (b - a).y() * (c - b).x();
      if (cross > 0) ++positive;
      if (cross < 0) ++negative;
    }
    if (positive > 0 && negative > 0) e.push_back(name + ".polygon_px: must be convex");
    if (!(o.level >= 0.0 && o.level <= 255.0)) {
      e.push_back(name + ".level = " + Num(o.level) + ": must be in [0, 255]");
    }
  }
  return e;
}

cv::Mat RenderCharucoView(const CameraIntrinsics& camera, const ImageSize& image_size,
                          const CharucoBoardSpec& board, const Pose& cam_from_board,
                          const RenderOptions& options, const std::vector<Occluder>& occluders,
                          const std::optional<Pose>& pose_end) {
  AbortIfInvalid(options.Validate(), "RenderOptions");
  AbortIfInvalid(board.Validate(), "CharucoBoardSpec");
  AbortIfInvalid(ValidateOccluders(occluders), "Occluder");
  const CharucoPattern pattern(board);
  return RenderPattern(camera, image_size, pattern, cam_from_board, options, pose_end, occluders);
}

std::vector<Eigen::Vector2d> TrueCharucoCorners(const CameraIntrinsics& camera,
                                                const CharucoBoardSpec& board,
                                                const Pose& cam_from_board) {
  return TrueCorners(camera, board.ChessboardEquivalent(), cam_from_board);
}

Pose PoseAimedAt(const CameraIntrinsics& camera, const Eigen::Vector3d& point_in_board,
                 const Eigen::Vector2d& target_px, double distance_mm,
                 const Eigen::Matrix3d& cam_from_board_rotation) {
  Eigen::Vector2d xy;
  if (!Unproject(camera, target_px, &xy)) {
    xy = Eigen::Vector2d((target_px.x() - camera.cx_px) / camera.fx_px,
                         (target_px.y() - camera.cy_px) / camera.fy_px);
  }
  const Eigen::Vector3d ray = Eigen::Vector3d(xy.x(), xy.y(), 1.0).normalized();
  Pose pose;
  pose.rvec = AngleAxisFromRotation(cam_from_board_rotation);
  pose.tvec_mm = distance_mm * ray - cam_from_board_rotation * point_in_board;
  return pose;
}

Eigen::Matrix3d TiltRotation(double tilt_deg, double tilt_dir_deg, double roll_deg) {
  constexpr double kDeg = std::numbers::pi / 180.0;
  const double d = tilt_dir_deg * kDeg;
  return (Eigen::AngleAxisd(tilt_deg * kDeg, Eigen::Vector3d(std::cos(d), std::sin(d), 0.0)) *
          Eigen::AngleAxisd(roll_deg * kDeg, Eigen::Vector3d::UnitZ()))
      .toRotationMatrix();
}

Eigen::Vector3d CharucoBoardCentre(const CharucoBoardSpec& b) {
  return Eigen::Vector3d((b.squares_x - 2) * b.square_mm / 2.0,
                         (b.squares_y - 2) * b.square_mm / 2.0, 0.0);
}

namespace {

constexpr int kCharucoSetViews = 20;

// View k of the ChArUco test set: its aim point (in units of the half image size from the
// centre; |a| > 1 is outside), distance and rotation (cam_from_board's).
struct CharucoSetView {
  Eigen::Vector2d aim;
  double distance_mm = 0.0;
  Eigen::Matrix3d rotation;
};

CharucoSetView CharucoSetViewAt(int k) {
  static constexpr double kAims[kCharucoSetViews][2] = {
      {0.0, 0.0},   {-1.0, 0.0}, {1.0, 0.0},  {0.0, -1.0}, {0.0, 1.0},   {-1.0, -1.0}, {1.0, -1.0},
      {-1.0, 1.0},  {1.0, 1.0},  {-1.3, 0.2}, {1.3, -0.3}, {0.3, -1.3},  {-0.2, 1.3},  {-1.0, -0.9},
      {1.05, 0.95}, {0.6, 0.5},  {-0.7, 0.6}, {0.9, -0.8}, {-0.5, -0.4}, {0.1, 0.9}};
  CharucoSetView v;
  v.aim = Eigen::Vector2d(kAims[k][0], kAims[k][1]);
  v.distance_mm = 450.0 + 450.0 * std::fmod(0.5 + k * 0.618034, 1.0);
  v.rotation = TiltRotation(10.0 + 30.0 * std::fmod(k * 0.382, 1.0), 37.0 * k,
                            -20.0 + 40.0 * std::fmod(k * 0.27, 1.0));
  return v;
}

Eigen::Vector2d AimPixel(const ImageSize& size, const Eigen::Vector2d& aim) {
  return Eigen::Vector2d(size.width / 2.0 * (1.0 + aim.x()), size.height / 2.0 * (1.0 + aim.y()));
}

}  // namespace

std::vector<Pose> PartialCharucoPoses(const CameraIntrinsics& camera, const ImageSize& image_size,
                                      const CharucoBoardSpec& board) {
  std::vector<Pose> poses;
  for (int k = 0; k < kCharucoSetViews; ++k) {
    const CharucoSetView v = CharucoSetViewAt(k);
    poses.push_back(PoseAimedAt(camera, CharucoBoardCentre(board), AimPixel(image_size, v.aim),
                                v.distance_mm, v.rotation));
  }
  return poses;
}

std::vector<Pose> LensCharucoPoses(const CameraIntrinsics& camera, const ImageSize& image_size,
                                   const CharucoBoardSpec& board, double distance_scale,
                                   double face_fraction) {
  std::vector<Pose> poses;
  for (int k = 0; k < kCharucoSetViews; ++k) {
    const CharucoSetView v = CharucoSetViewAt(k);
    const Eigen::Vector2d aim_px = AimPixel(image_size, v.aim);
    Eigen::Vector2d xy;
    if (!Unproject(camera, aim_px, &xy)) {
      // Beyond the model's reach (a fisheye's 90 degrees): aim along the image centre's ray.
      xy.setZero();
    }
    // Turn the board towards the camera by face_fraction of its ray's angle off the axis.
    const Eigen::Vector3d ray = Eigen::Vector3d(xy.x(), xy.y(), 1.0).normalized();
    const Eigen::Vector3d axis = Eigen::Vector3d::UnitZ().cross(ray);
    const double angle = std::atan2(axis.norm(), ray.z());
    Eigen::Matrix3d facing = Eigen::Matrix3d::Identity();
    if (axis.norm() > 1e-12) {
      facing = Eigen::AngleAxisd(face_fraction * angle, axis.normalized()).toRotationMatrix();
    }
    poses.push_back(PoseAimedAt(camera, CharucoBoardCentre(board), aim_px,
                                distance_scale * v.distance_mm, facing * v.rotation));
  }
  return poses;
}

std::vector<Pose> WholeCharucoPoses(const CameraIntrinsics& camera, const ImageSize& image_size,
                                    const CharucoBoardSpec& board, double margin_px) {
  // The outer squares are the chessboard equivalent's one square of margin.
  const BoardSpec corners = board.ChessboardEquivalent();
  std::vector<Pose> poses;
  for (int k = 0; k < kCharucoSetViews; ++k) {
    const CharucoSetView v = CharucoSetViewAt(k);
    Pose pose;
    for (int step = 0;; ++step) {
      // Ten steps towards the centre, then farther away from it.
      const double pull = std::max(0.0, 1.0 - 0.1 * step);
      const double d = v.distance_mm * std::pow(1.05, std::max(0, step - 10));
      pose = PoseAimedAt(camera, CharucoBoardCentre(board), AimPixel(image_size, pull * v.aim), d,
                         v.rotation);
      if (BoardInsideImage(camera, image_size, corners, pose, 1.0, margin_px)) break;
      if (step > 200) {
        std::fprintf(stderr, "%s:%d: WholeCharucoPoses: view %d does not fit the image\n", __FILE__,
                     __LINE__, k);
        std::abort();
      }
    }
    poses.push_back(pose);
  }
  return poses;
}

CameraIntrinsics MantaG201Camera() {
  CameraIntrinsics c;
  c.fx_px = 1891.62;
  c.fy_px = 1890.81;
  c.skew_px = 0.0;
  c.cx_px = 813.761;
  c.cy_px = 638.526;
  c.k1 = -0.094804;
  c.k2 = 0.162750;
  c.p1 = -18.89e-5;
  c.p2 = -5.641e-5;
  c.k3 = 0.0;
  return c;
}

ImageSize MantaG201ImageSize() { return {1624, 1234}; }

CameraIntrinsics WideAngleCamera() {
  CameraIntrinsics c;
  c.model = LensModel::kRational;
  c.fx_px = 1000.0;
  c.fy_px = 1000.5;
  c.cx_px = 818.3;
  c.cy_px = 611.7;
  c.k1 = -0.13;
  c.k2 = 0.02;
  c.k3 = 0.0;
  c.k4 = 0.05;
  c.k5 = 0.0;
  c.k6 = 0.0;
  c.p1 = 2.0e-4;
  c.p2 = -1.5e-4;
  return c;
}

CameraIntrinsics FisheyeCamera() {
  CameraIntrinsics c;
  c.model = LensModel::kFisheye;
  c.fx_px = 690.0;
  c.fy_px = 690.4;
  c.cx_px = 809.6;
  c.cy_px = 620.9;
  c.k1 = 0.04;
  c.k2 = -0.008;
  c.k3 = 0.002;
  c.k4 = -0.0005;
  return c;
}

std::uint64_t ViewRenderSeed(std::uint64_t seed, int index) {
  return seed * 1000 + static_cast<std::uint64_t>(index) + 1;
}

std::vector<Eigen::Vector2d> TrueCorners(const CameraIntrinsics& camera, const BoardSpec& board,
                                         const Pose& cam_from_board) {
  std::vector<Eigen::Vector2d> corners;
  for (const Eigen::Vector3d& p : board.CornersInBoard()) {
    corners.push_back(ProjectBoardPoint(camera, cam_from_board, p));
  }
  return corners;
}

std::vector<std::string> ViewGeneratorOptions::Validate() const {
  std::vector<std::string> e;
  if (num_views < 1) {
    e.push_back("views.num_views = " + std::to_string(num_views) + ": must be >= 1");
  }
  const bool auto_range = distance_min_mm == 0.0 && distance_max_mm == 0.0;
  if (!auto_range && !(distance_min_mm > 0.0 && distance_min_mm <= distance_max_mm &&
                       std::isfinite(distance_max_mm))) {
    e.push_back("views.distance_min_mm = " + Num(distance_min_mm) + ", distance_max_mm = " +
                Num(distance_max_mm) + ": must be 0 < min <= max, or both 0 (automatic)");
  }
  if (!(max_tilt_deg >= 0.0 && max_tilt_deg <= 70.0)) {
    e.push_back("views.max_tilt_deg = " + Num(max_tilt_deg) + ": must be in [0, 70]");
  }
  if (!(max_roll_deg >= 0.0 && max_roll_deg <= 180.0)) {
    e.push_back("views.max_roll_deg = " + Num(max_roll_deg) + ": must be in [0, 180]");
  }
  if (!(image_margin_px >= 0.0) || !std::isfinite(image_margin_px)) {
    e.push_back("views.image_margin_px = " + Num(image_margin_px) + ": must be >= 0");
  }
  return e;
}

bool BoardInsideImage(const CameraIntrinsics& camera, const ImageSize& image_size,
                      const BoardSpec& board, const Pose& cam_from_board, double margin_squares,
                      double margin_px) {
  const double s = board.square_mm, m = margin_squares * s;
  const double x0 = -s - m, x1 = board.cols * s + m, y0 = -s - m, y1 = board.rows * s + m;
  const Eigen::Matrix3d r = RotationFromAngleAxis(cam_from_board.rvec);
  constexpr int kSamplesPerEdge = 24;
  for (int edge = 0; edge < 4; ++edge) {
    for (int i = 0; i <= kSamplesPerEdge; ++i) {
      const double t = static_cast<double>(i) / kSamplesPerEdge;
      Eigen::Vector3d p;
      switch (edge) {
        case 0:
          p = {x0 + t * (x1 - x0), y0, 0.0};
          break;
        case 1:
          p = {x0 + t * (x1 - x0), y1, 0.0};
          break;
        case 2:
          p = {x0, y0 + t * (y1 - y0), 0.0};
          break;
        default:
          p = {x1, y0 + t * (y1 - y0), 0.0};
          break;
      }
      const Eigen::Vector3d p_in_cam = r * p + cam_from_board.tvec_mm;
      if (!(p_in_cam.z() > 1e-3)) return false;
      // Points far off-axis are where a polynomial distortion model folds over.
      const double xn = p_in_cam.x() / p_in_cam.z(), yn = p_in_cam.y() / p_in_cam.z();
      if (xn * xn + yn * yn > 1.0) return false;
      const Eigen::Vector2d uv = Project(camera, p_in_cam);
      if (!(uv.x() >= margin_px && uv.x() <= image_size.width - 1 - margin_px &&
            uv.y() >= margin_px && uv.y() <= image_size.height - 1 - margin_px)) {
        return false;
      }
    }
  }
  return true;
}

std::vector<Pose> GenerateViews(const CameraIntrinsics& camera, const ImageSize& image_size,
                                const BoardSpec& board, const ViewGeneratorOptions& options,
                                double margin_squares, std::string* error) {
  std::vector<std::string> errors = options.Validate();
  for (const std::string& e : board.Validate()) errors.push_back(e);
  if (image_size.width < 16 || image_size.height < 16) {
    errors.push_back("image_size = " + std::to_string(image_size.width) + "x" +
                     std::to_string(image_size.height) + ": must be at least 16x16");
  }
  if (!(camera.fx_px > 0.0 && camera.fy_px > 0.0)) {
    errors.push_back("camera.fx/fy: must be > 0");
  }
  if (!errors.empty()) {
    *error = errors[0];
    return {};
  }
  const double s = board.square_mm;
  double d_min = options.distance_min_mm, d_max = options.distance_max_mm;
  if (d_min == 0.0 && d_max == 0.0) {
    const double squares_mm = (board.cols + 1) * s;
    d_min = camera.fx_px * squares_mm / (0.70 * image_size.width);
    d_max = camera.fx_px * squares_mm / (0.32 * image_size.width);
  }
  const double deg = std::numbers::pi / 180.0;
  const Eigen::Vector3d centre_in_board((board.cols - 1) * s / 2.0, (board.rows - 1) * s / 2.0,
                                        0.0);
  // Aim points in units of the half image size: centre, edge middles, corners.
  static constexpr double kAnchors[9][2] = {{0, 0},   {-1, 0}, {1, 0},  {0, -1}, {0, 1},
                                            {-1, -1}, {1, -1}, {-1, 1}, {1, 1}};
  SplitMix64 rng(options.seed);
  std::vector<Pose> views;
  const int n = options.num_views;
  for (int k = 0; k < n; ++k) {
    const double ax = kAnchors[k % 9][0] + rng.Uniform(-0.15, 0.15);
    const double ay = kAnchors[k % 9][1] + rng.Uniform(-0.15, 0.15);
    // Distances spread evenly over the range in a scrambled order (golden-ratio sequence).
    const double frac = std::fmod(0.5 + k * 0.6180339887498949 + rng.Uniform(-0.05, 0.05), 1.0);
    double distance = d_min + (d_max - d_min) * std::clamp(frac, 0.0, 1.0);
    const double tilt_dir =
        2.0 * std::numbers::pi * std::fmod(k * 0.3819660112501051 + rng.Uniform(0.0, 0.2), 1.0);
    const double tilt = options.max_tilt_deg * deg * rng.Uniform(0.25, 1.0);
    const double roll = options.max_roll_deg * deg * rng.Uniform(-1.0, 1.0);
    const Eigen::Matrix3d rotation =
        Eigen::AngleAxisd(tilt, Eigen::Vector3d(std::cos(tilt_dir), std::sin(tilt_dir), 0.0))
            .toRotationMatrix() *
        Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    bool placed = false;
    for (int attempt = 0; attempt < 60 && !placed; ++attempt) {
      // Pull the aim point towards the centre, and every 20 attempts move further away.
      const double pull = std::pow(0.9, attempt % 20);
      if (attempt > 0 && attempt % 20 == 0) distance *= 1.15;
      const Eigen::Vector2d target(image_size.width / 2.0 * (1.0 + 0.9 * ax * pull),
                                   image_size.height / 2.0 * (1.0 + 0.9 * ay * pull));
      Eigen::Vector2d xy;
      if (!Unproject(camera, target, &xy)) continue;
      const Eigen::Vector3d ray = Eigen::Vector3d(xy.x(), xy.y(), 1.0).normalized();
      Pose pose;
      pose.rvec = AngleAxisFromRotation(rotation);
      pose.tvec_mm = distance * ray - rotation * centre_in_board;
      if (BoardInsideImage(camera, image_size, board, pose, margin_squares,
                           options.image_margin_px)) {
        views.push_back(pose);
        placed = true;
      }
    }
    if (!placed) {
      *error = "view " + std::to_string(k) + ": the board does not fit in the " +
               std::to_string(image_size.width) + "x" + std::to_string(image_size.height) +
               " image at " + Num(distance) + " mm with margin " + Num(options.image_margin_px) +
               " px";
      return {};
    }
  }
  return views;
}

nlohmann::json GroundTruthToJson(const GroundTruth& truth) {
  nlohmann::json j;
  j["schema"] = "calibd.ground_truth/1";
  j["camera"] = truth.camera;
  j["image_size"] = truth.image_size;
  j["board"] = truth.board;
  j["render"] = truth.render;
  j["corner_order"] =
      "row-major, index = row * cols + col; corner i at board (col, row) * square_mm";
  nlohmann::json views = nlohmann::json::array();
  for (const GroundTruthView& v : truth.views) {
    nlohmann::json corners = nlohmann::json::array();
    for (const Eigen::Vector2d& c : v.corners_px) corners.push_back({c.x(), c.y()});
    const Pose& p = v.cam_from_board;
    views.push_back({{"image", v.image},
                     {"rvec", {p.rvec.x(), p.rvec.y(), p.rvec.z()}},
                     {"tvec_mm", {p.tvec_mm.x(), p.tvec_mm.y(), p.tvec_mm.z()}},
                     {"corners_px", corners},
                     {"render_seed", v.render_seed}});
  }
  j["views"] = views;
  return j;
}

bool GroundTruthFromJson(const nlohmann::json& j, GroundTruth* truth, std::string* error) {
  std::string field = "schema";
  try {
    if (j.at("schema").get<std::string>() != "calibd.ground_truth/1") {
      *error = "schema = " + j.at("schema").dump() + ": expected \"calibd.ground_truth/1\"";
      return false;
    }
    GroundTruth t;
    field = "camera";
    t.camera = j.at("camera").get<CameraIntrinsics>();
    field = "image_size";
    t.image_size = j.at("image_size").get<ImageSize>();
    field = "board";
    t.board = j.at("board").get<BoardSpec>();
    field = "render";
    if (j.contains("render")) t.render = j.at("render").get<RenderOptions>();
    const auto& views = j.at("views");
    for (size_t i = 0; i < views.size(); ++i) {
      field = "views[" + std::to_string(i) + "]";
      const auto& v = views[i];
      GroundTruthView view;
      view.image = v.at("image").get<std::string>();
      view.render_seed = v.value("render_seed", std::uint64_t{0});
      const auto rvec = v.at("rvec").get<std::vector<double>>();
      const auto tvec = v.at("tvec_mm").get<std::vector<double>>();
      if (rvec.size() != 3 || tvec.size() != 3) {
        *error = field + ": rvec and tvec_mm must have 3 elements";
        return false;
      }
      view.cam_from_board.rvec = Eigen::Vector3d(rvec[0], rvec[1], rvec[2]);
      view.cam_from_board.tvec_mm = Eigen::Vector3d(tvec[0], tvec[1], tvec[2]);
      for (const auto& c : v.at("corners_px")) {
        const auto uv = c.get<std::vector<double>>();
        if (uv.size() != 2) {
          *error = field + ".corners_px: every corner must be [u, v]";
          return false;
        }
        view.corners_px.emplace_back(uv[0], uv[1]);
      }
      if (static_cast<int>(view.corners_px.size()) != t.board.NumCorners()) {
        *error = field + ".corners_px has " + std::to_string(view.corners_px.size()) +
                 " corners: the board has " + std::to_string(t.board.NumCorners());
        return false;
      }
      t.views.push_back(std::move(view));
    }
    *truth = std::move(t);
    return true;
  } catch (const nlohmann::json::exception& e) {
    *error = "ground truth field '" + field + "': " + e.what();
    return false;
  }
}

bool WriteGroundTruthFile(const std::string& path, const GroundTruth& truth, std::string* error) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp);
    if (!out) {
      *error = "cannot write " + tmp;
      return false;
    }
    out << GroundTruthToJson(truth).dump(1) << "\n";
    if (!out) {
      *error = "write failed: " + tmp;
      return false;
    }
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    *error = "cannot rename " + tmp + " to " + path;
    return false;
  }
  return true;
}

bool ReadGroundTruthFile(const std::string& path, GroundTruth* truth, std::string* error) {
  std::ifstream in(path);
  if (!in) {
    *error = "cannot read " + path;
    return false;
  }
  nlohmann::json j;
  try {
    in >> j;
  } catch (const nlohmann::json::exception& e) {
    *error = path + ": not valid JSON: " + e.what();
    return false;
  }
  if (!GroundTruthFromJson(j, truth, error)) {
    *error = path + ": " + *error;
    return false;
  }
  return true;
}

}  // namespace calibd
