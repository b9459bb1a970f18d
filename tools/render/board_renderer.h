// Synthetic chessboard images with exact ground truth, for tests, benchmarks and replay data.
//
// What is drawn (board coordinates in mm, see core/board.h): a chessboard of
// (cols + 1) x (rows + 1) squares of side square_mm whose inner corners are the board's
// cols x rows corners, so the squares span x in [-square_mm, cols * square_mm] and
// y in [-square_mm, rows * square_mm]. Square colours: the square whose lowest-coordinate
// corner is inner corner 0, i.e. x in [0, s], y in [0, s] (the first square *between* the inner
// corners, diagonally next to corner 0), is BLACK, and colours alternate from there; this is
// the rule core/board_detector.h uses to put corner 0 in the right place. Around the squares
// runs a white margin of RenderOptions::margin_squares squares; beyond it the board ends and
// a darker, smoothly textured background is seen.
//
// Image formation, per pixel (u, v) covering [u - 0.5, u + 0.5) x [v - 0.5, v + 0.5) (pixel
// centres at integers, as in ARCHITECTURE.md):
//  1. the pixel's area is integrated (box filter = the sensor's pixel area): points inside the
//     pixel are mapped to rays by inverting the camera model exactly (core/camera_model.h
//     Unproject, at the pixel centre, linearized across the pixel, error < 1e-6 px) and
//     intersected with the board plane z = 0 under cam_from_board. A probe grid of
//     (supersample + 1)^2 points spanning the pixel, borders included, decides whether the
//     pixel sees one colour only; if not, the mean over edge_samples points of a rank-1
//     Fibonacci lattice is taken (distinct positions along both axes, so no edge direction is
//     quantized: with a regular 4x4 grid the rendered corners are off by ~0.02 px RMS);
//  2. optional motion blur: with pose_end given, the exposure integrates num_time_samples
//     poses interpolated (slerp on rotation, linear on translation) from cam_from_board to
//     pose_end, at the centres of equal time intervals;
//  3. Gaussian optical blur with sigma blur_sigma_px (px; 0 = none), applied on the pixel
//     grid after step 1 (cv::GaussianBlur), so sigmas below about 0.5 px act weaker than a
//     continuous blur of that sigma would;
//  4. additive Gaussian noise with sigma noise_sigma (8-bit grey levels), seeded by `seed`;
//  5. rounding and saturation to CV_8UC1.
// Rendering is deterministic: the same inputs (including seed) give the same bytes, whatever
// the number of threads (cv::parallel_for_ is used for the per-pixel work only).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/board.h"
#include "core/camera_model.h"
#include "core/charuco_board.h"

namespace calibd {

struct RenderOptions {
  // Probe grid intervals per pixel axis ((supersample + 1)^2 probe points), 1..16: features
  // smaller than 1/supersample px between probe points can be missed.
  int supersample = 4;
  // Lattice points integrated over pixels that see more than one colour, 16..4096
  // (a Fibonacci number, e.g. 233, 377, 610, gives the best lattice).
  int edge_samples = 233;
  // Gaussian optical blur sigma, px, >= 0 (0 = none). 0.8 px resembles a well focused
  // industrial lens at f/4 on 4.4 um pixels.
  double blur_sigma_px = 0.8;
  // Additive Gaussian noise sigma, 8-bit grey levels, >= 0.
  double noise_sigma = 2.0;
  // Grey levels (0..255) of the black squares, the white squares and margin, and the mean
  // background; black_level < white_level.
  double black_level = 30.0;
  double white_level = 220.0;
  double background_level = 70.0;
  // Amplitude (grey levels, >= 0) of the smooth background texture around background_level.
  double background_texture = 25.0;
  // White margin around the squares, in squares, >= 0.
  double margin_squares = 1.0;
  // Time samples over the exposure when a pose_end is given (motion blur), 1..64.
  int num_time_samples = 8;
  // Seeds the noise and the background texture.
  std::uint64_t seed = 1;

  // Every violated rule, one line each ("render.supersample = 0: must be in [1, 16]").
  std::vector<std::string> Validate() const;
};
// JSON: every field by name; fields missing from the input keep their defaults.
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE_WITH_DEFAULT(RenderOptions, supersample, edge_samples,
                                                blur_sigma_px, noise_sigma, black_level,
                                                white_level, background_level, background_texture,
                                                margin_squares, num_time_samples, seed)

// Renders one view. Aborts (programmer error) on invalid options, board or image size; check
// Validate() first when they come from a user. pose_end, when given, turns on motion blur
// from cam_from_board to *pose_end over the exposure.
cv::Mat RenderBoardView(const CameraIntrinsics& camera, const ImageSize& image_size,
                        const BoardSpec& board, const Pose& cam_from_board,
                        const RenderOptions& options,
                        const std::optional<Pose>& pose_end = std::nullopt);

// Something between the camera and the board ("a hand over a third of the board"): a convex
// polygon in image coordinates (px, ARCHITECTURE.md's convention) of uniform grey `level`.
// Each pixel takes the polygon's level over the exact fraction of its area the polygon covers
// (the pixel square clipped by the polygon), before the optical blur; it does not move with
// motion blur.
struct Occluder {
  std::vector<Eigen::Vector2d> polygon_px;  // >= 3 vertices, convex, either winding
  double level = 45.0;                      // grey level, [0, 255]
};
// Every violated rule, one line each ("occluders[0].polygon_px: must be convex").
std::vector<std::string> ValidateOccluders(const std::vector<Occluder>& occluders);

// Renders one view of a ChArUco board (core/charuco_board.h), with the chessboard's image
// formation (the header comment): the squares, and each marker's (bits + 2)^2 cells, are
// integrated over each pixel's area the same way, so every edge is rendered to the same
// accuracy. The white margin (margin_squares) runs around the squares. The board may run
// partly or wholly out of the image. Aborts (programmer error) on invalid options, board or
// occluders.
cv::Mat RenderCharucoView(const CameraIntrinsics& camera, const ImageSize& image_size,
                          const CharucoBoardSpec& board, const Pose& cam_from_board,
                          const RenderOptions& options, const std::vector<Occluder>& occluders = {},
                          const std::optional<Pose>& pose_end = std::nullopt);

// The true pixel positions of every inner corner, index = corner id, whether in the image or
// not (ProjectBoardPoint of CharucoBoardSpec::CornersInBoard()).
std::vector<Eigen::Vector2d> TrueCharucoCorners(const CameraIntrinsics& camera,
                                                const CharucoBoardSpec& board,
                                                const Pose& cam_from_board);

// The pose with rotation cam_from_board_rotation that puts `point_in_board` (mm) at distance
// distance_mm from the camera centre on the ray through target_px: for views aimed anywhere,
// the image's corners and edges and beyond them included (partial views).
Pose PoseAimedAt(const CameraIntrinsics& camera, const Eigen::Vector3d& point_in_board,
                 const Eigen::Vector2d& target_px, double distance_mm,
                 const Eigen::Matrix3d& cam_from_board_rotation);

// A board rotation: tilted by tilt_deg about the in-plane axis at tilt_dir_deg from the board's
// x axis, after a roll of roll_deg about the board normal (cam_from_board's rotation).
Eigen::Matrix3d TiltRotation(double tilt_deg, double tilt_dir_deg, double roll_deg);
// The centre of a ChArUco board's squares, board coordinates, mm.
Eigen::Vector3d CharucoBoardCentre(const CharucoBoardSpec& board);

// The ChArUco test set of `board` with `camera` (tests and benches use the same poses): 20
// views, the board centre aimed at the image centre, the middles of its edges, its corners and
// beyond them, so that most views run partly out of the image; 450..900 mm, tilts 10..40 deg,
// rolls within +/- 20 deg. With the Manta G-201 and the default 12x9 board 19 of the 20 run
// partly outside the image.
std::vector<Pose> PartialCharucoPoses(const CameraIntrinsics& camera, const ImageSize& image_size,
                                      const CharucoBoardSpec& board);
// The same number of views with the same rotations, each with the whole board (its squares and
// `margin_px`) inside the image: a view's aim point is pulled towards the image centre, and
// then its distance raised by 5% at a time, until the board fits. Pose k has view k's
// rotation; the set shows what a whole-board capture of the same camera can reach.
std::vector<Pose> WholeCharucoPoses(const CameraIntrinsics& camera, const ImageSize& image_size,
                                    const CharucoBoardSpec& board, double margin_px = 10.0);

// The seed paper's final camera (Wang & Hu 2018, Table 1: AVT Manta G-201 with its lens):
// fx 1891.62, fy 1890.81, skew 0, cx 813.761, cy 638.526, k1 -0.094804, k2 0.162750,
// p1 -18.89e-5, p2 -5.641e-5, k3 0; and its image size, 1624 x 1234.
CameraIntrinsics MantaG201Camera();
ImageSize MantaG201ImageSize();

// Lens presets with the Manta's image (MantaG201ImageSize, 1624 x 1234), for issue 17's
// models:
//  - WideAngleCamera: rational (k1 k2 p1 p2 k3 k4 k5 k6), fx 1000 px (a 4.4 mm lens on the
//    ICX274's 4.4 um pixels), about -25% radial distortion at the image corners (about 54
//    degrees off the axis there), monotone well past them;
//  - FisheyeCamera: cv::fisheye (Kannala-Brandt k1..k4), fx 690 px, about 80 degrees off
//    the axis at the image corners.
CameraIntrinsics WideAngleCamera();
CameraIntrinsics FisheyeCamera();

// The ChArUco test set's views (PartialCharucoPoses' aims, distances and rotations) for a
// camera of any model: distances scaled by distance_scale (> 0; about fx / 1890 keeps the
// board's size in the image as for the seed's camera), each board turned towards the camera
// by face_fraction (in [0, 1]) of its ray's angle off the axis, so that a view aimed at a
// wide lens's corner is not seen edge-on.
std::vector<Pose> LensCharucoPoses(const CameraIntrinsics& camera, const ImageSize& image_size,
                                   const CharucoBoardSpec& board, double distance_scale,
                                   double face_fraction);

// The RenderOptions::seed used for view `index` of a set rendered with base seed `seed`
// (seed * 1000 + index + 1), so views of one set get independent noise.
std::uint64_t ViewRenderSeed(std::uint64_t seed, int index);

// The true pixel positions of the board's inner corners in canonical order (ProjectBoardPoint
// of BoardSpec::CornersInBoard()).
std::vector<Eigen::Vector2d> TrueCorners(const CameraIntrinsics& camera, const BoardSpec& board,
                                         const Pose& cam_from_board);

struct ViewGeneratorOptions {
  // Number of views, >= 1.
  int num_views = 15;
  // Distance range of the board centre from the camera centre, mm. Both 0 (default) = automatic:
  // the distances at which the board's squares span about 70% and 32% of the image width
  // (about 600..1300 mm for the Manta G-201 with the 11x8, 30 mm board).
  double distance_min_mm = 0.0;
  double distance_max_mm = 0.0;
  // Largest tilt of the board plane away from fronto-parallel, deg, in [0, 70]. Tilts are
  // drawn in [0.25, 1] x max_tilt_deg about a random in-plane axis.
  double max_tilt_deg = 45.0;
  // Largest in-plane rotation (about the board normal), deg, in [0, 180].
  double max_roll_deg = 20.0;
  // Every point of the board's outline, white margin included, stays at least this far
  // inside the image, px, >= 0.
  double image_margin_px = 20.0;
  std::uint64_t seed = 1;

  std::vector<std::string> Validate() const;
};

// Generates options.num_views diverse, well-posed views (cam_from_board poses),
// deterministically from options.seed: the board centre is aimed in turn at the image centre,
// the middles of its four edges and its four corners (with jitter, pulled towards the centre
// until the board fits), distances spread over the range, tilts in varied directions. Every
// view keeps the whole board (squares and white margin) inside the image by image_margin_px.
// `margin_squares` must match the RenderOptions used to draw them. Returns an empty vector and
// sets *error when the board cannot be placed (e.g. an image too small for the distance range).
std::vector<Pose> GenerateViews(const CameraIntrinsics& camera, const ImageSize& image_size,
                                const BoardSpec& board, const ViewGeneratorOptions& options,
                                double margin_squares, std::string* error);

// True when every point of the board's outline (squares plus margin_squares of white margin,
// sampled along its edges) projects in front of the camera and at least margin_px inside the
// image.
bool BoardInsideImage(const CameraIntrinsics& camera, const ImageSize& image_size,
                      const BoardSpec& board, const Pose& cam_from_board, double margin_squares,
                      double margin_px);

// Ground truth of a rendered set, as written to ground_truth.json.
struct GroundTruthView {
  std::string image;  // file name relative to the JSON file, e.g. "view00.png"
  Pose cam_from_board;
  std::vector<Eigen::Vector2d> corners_px;  // canonical order
  std::uint64_t render_seed = 0;            // RenderOptions::seed this view was drawn with
};
struct GroundTruth {
  CameraIntrinsics camera;
  ImageSize image_size;
  BoardSpec board;
  RenderOptions render;  // as used for every view, except `seed` (see GroundTruthView)
  std::vector<GroundTruthView> views;
};

// JSON layout ("schema": "calibd.ground_truth/1"):
//   {"schema", "camera": {fx, fy, skew, cx, cy, k1, k2, p1, p2, k3}, "image_size": {width,
//    height}, "board": {cols, rows, square_mm}, "render": {RenderOptions},
//    "views": [{"image", "rvec": [3], "tvec_mm": [3], "corners_px": [[u, v], ...],
//               "render_seed"}]}
nlohmann::json GroundTruthToJson(const GroundTruth& truth);
// Returns false and sets *error (naming the field) on a malformed document.
bool GroundTruthFromJson(const nlohmann::json& j, GroundTruth* truth, std::string* error);
bool WriteGroundTruthFile(const std::string& path, const GroundTruth& truth, std::string* error);
bool ReadGroundTruthFile(const std::string& path, GroundTruth* truth, std::string* error);

}  // namespace calibd
