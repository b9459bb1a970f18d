#include "core/board_detector.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <limits>
#include <numbers>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "core/internal/option_checks.h"

namespace calibd {
namespace {

using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

using internal::FormatG;

std::string TypeName(int type) {
  static const char* kDepths[] = {"8U", "8S", "16U", "16S", "32S", "32F", "64F", "16F"};
  return "CV_" + std::string(kDepths[CV_MAT_DEPTH(type)]) + "C" + std::to_string(CV_MAT_CN(type));
}

bool TouchesBorder(const std::vector<Eigen::Vector2d>& corners, const cv::Size& size,
                   double margin) {
  for (const Eigen::Vector2d& c : corners) {
    if (!(c.x() >= margin && c.y() >= margin && c.x() <= size.width - 1 - margin &&
          c.y() <= size.height - 1 - margin)) {
      return true;
    }
  }
  return false;
}

// Smallest distance between grid neighbours, px.
double MinSpacing(const std::vector<Eigen::Vector2d>& g, int cols, int rows) {
  double best = std::numeric_limits<double>::infinity();
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      if (c + 1 < cols) best = std::min(best, (g[r * cols + c + 1] - g[r * cols + c]).norm());
      if (r + 1 < rows) best = std::min(best, (g[(r + 1) * cols + c] - g[r * cols + c]).norm());
    }
  }
  return best;
}

double BoxMean(const cv::Mat& image, const Eigen::Vector2d& centre, int radius) {
  const int u = static_cast<int>(std::lround(centre.x()));
  const int v = static_cast<int>(std::lround(centre.y()));
  const cv::Rect box = cv::Rect(u - radius, v - radius, 2 * radius + 1, 2 * radius + 1) &
                       cv::Rect(0, 0, image.cols, image.rows);
  if (box.area() == 0) return 0.0;
  return cv::mean(image(box))[0];
}

// Maps canonical (col, row) to OpenCV's grid (col, row).
using GridMap = std::function<std::pair<int, int>(int, int)>;

// Returns, for each canonical corner index, the index into the OpenCV grid `g` (rows of
// `cols` points), following the rules of board_detector.h step 4.
std::vector<int> CanonicalOrder(const cv::Mat& image, const std::vector<Eigen::Vector2d>& g,
                                int cols, int rows, OrientationRule* rule) {
  // Which parity of grid square (gc + gr) % 2 is dark.
  const double spacing = MinSpacing(g, cols, rows);
  const int radius = std::clamp(static_cast<int>(0.15 * spacing), 1, 8);
  double sum[2] = {0.0, 0.0};
  int count[2] = {0, 0};
  for (int r = 0; r + 1 < rows; ++r) {
    for (int c = 0; c + 1 < cols; ++c) {
      const Eigen::Vector2d centre = 0.25 * (g[r * cols + c] + g[r * cols + c + 1] +
                                             g[(r + 1) * cols + c] + g[(r + 1) * cols + c + 1]);
      sum[(r + c) % 2] += BoxMean(image, centre, radius);
      ++count[(r + c) % 2];
    }
  }
  const double mean0 = sum[0] / std::max(count[0], 1), mean1 = sum[1] / std::max(count[1], 1);
  const int dark_parity = mean0 < mean1 ? 0 : 1;
  const bool colour_usable = std::abs(mean0 - mean1) >= 5.0;

  std::vector<GridMap> maps = {
      [](int c, int r) { return std::make_pair(c, r); },
      [cols](int c, int r) { return std::make_pair(cols - 1 - c, r); },
      [rows](int c, int r) { return std::make_pair(c, rows - 1 - r); },
      [cols, rows](int c, int r) { return std::make_pair(cols - 1 - c, rows - 1 - r); },
  };
  if (cols == rows) {
    // A square grid may also come transposed.
    maps.push_back([](int c, int r) { return std::make_pair(r, c); });
    maps.push_back([cols](int c, int r) { return std::make_pair(cols - 1 - r, c); });
    maps.push_back([rows](int c, int r) { return std::make_pair(r, rows - 1 - c); });
    maps.push_back(
        [cols, rows](int c, int r) { return std::make_pair(cols - 1 - r, rows - 1 - c); });
  }
  auto corner = [&](const GridMap& m, int c, int r) -> const Eigen::Vector2d& {
    const auto [gc, gr] = m(c, r);
    return g[gr * cols + gc];
  };
  std::vector<const GridMap*> handed, coloured;
  for (const GridMap& m : maps) {
    const Eigen::Vector2d x_axis = corner(m, cols - 1, 0) - corner(m, 0, 0);
    const Eigen::Vector2d y_axis = corner(m, 0, rows - 1) - corner(m, 0, 0);
    if (x_axis.x() * y_axis.y() - x_axis.y() * y_axis.x() <= 0.0) continue;
    handed.push_back(&m);
    // The grid square holding canonical square (0, 0): its lowest grid indices.
    int min_gc = cols, min_gr = rows;
    for (int dr = 0; dr < 2; ++dr) {
      for (int dc = 0; dc < 2; ++dc) {
        const auto [gc, gr] = m(dc, dr);
        min_gc = std::min(min_gc, gc);
        min_gr = std::min(min_gr, gr);
      }
    }
    if (!colour_usable || (min_gc + min_gr) % 2 == dark_parity) coloured.push_back(&m);
  }
  const std::vector<const GridMap*>& left = coloured.empty() ? handed : coloured;
  const GridMap* chosen = left.empty() ? &maps[0] : left[0];
  if (left.size() == 1 && colour_usable) {
    *rule = OrientationRule::kSquareColour;
  } else {
    *rule = OrientationRule::kImageRule;
    double best = -2.0;
    for (const GridMap* m : left) {
      const Eigen::Vector2d x_axis = (corner(*m, cols - 1, 0) - corner(*m, 0, 0)).normalized();
      if (x_axis.x() > best) {
        best = x_axis.x();
        chosen = m;
      }
    }
  }
  std::vector<int> order(cols * rows);
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      const auto [gc, gr] = (*chosen)(c, r);
      order[r * cols + c] = gr * cols + gc;
    }
  }
  return order;
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + mid, v.end());
  return v[mid];
}

}  // namespace

std::vector<std::string> DetectorOptions::Validate() const {
  internal::OptionChecks c("detector.");
  c.RequireInt(first_level >= 0 && first_level <= 4, "first_level", first_level,
               "must be in [0, 4]");
  c.RequireInt(last_level >= 0 && last_level <= 4, "last_level", last_level, "must be in [0, 4]");
  c.RequireInt(first_level <= last_level, "first_level", first_level,
               "must be <= detector.last_level = " + std::to_string(last_level));
  c.Require(border_margin_px >= 0.0 && std::isfinite(border_margin_px), "border_margin_px",
            border_margin_px, "must be >= 0");
  c.RequireInt(min_search_width_px >= 0, "min_search_width_px", min_search_width_px,
               "must be >= 0");
  c.RequireInt(subpix_half_window_px >= 2 && subpix_half_window_px <= 20, "subpix_half_window_px",
               subpix_half_window_px, "must be in [2, 20]");
  c.InRange("min_model_fraction", min_model_fraction, 0.0, 1.0, "must be in [0, 1]");
  c.Nest("detector.", refiner.Validate());
  return c.Take();
}

std::string BoardDetection::BriefReport() const {
  char buf[256];
  if (found && located_only) {
    std::snprintf(buf, sizeof(buf),
                  "located at level %d, %zu corners (cornerSubPix, not fitted), %.1f + %.1f ms",
                  pyramid_level, corners_px.size(), search_ms, refine_ms);
    return buf;
  }
  if (found) {
    std::snprintf(buf, sizeof(buf),
                  "found at level %d, %zu corners (%d fitted, %d cornerSubPix), sharpness "
                  "%.3f/px (edge sigma %.2f px), contrast %.0f, %.1f + %.1f ms",
                  pyramid_level, corners_px.size(), num_model_fitted, num_subpix_fallback,
                  sharpness_per_px, edge_sigma_px, contrast, search_ms, refine_ms);
    return buf;
  }
  return std::string(internal::NameOf(kDetectionFailureNames, failure)) + ": " + message;
}

void to_json(nlohmann::json& j, const BoardDetection& d) {
  nlohmann::json corners = nlohmann::json::array();
  for (const Eigen::Vector2d& c : d.corners_px) corners.push_back({c.x(), c.y()});
  j = nlohmann::json{{"found", d.found},
                     {"failure", d.failure},
                     {"message", d.message},
                     {"corners_px", corners},
                     {"corner_ids", d.corner_ids},
                     {"sharpness_per_px", d.sharpness_per_px},
                     {"edge_sigma_px", d.edge_sigma_px},
                     {"contrast", d.contrast},
                     {"pyramid_level", d.pyramid_level},
                     {"num_model_fitted", d.num_model_fitted},
                     {"num_subpix_fallback", d.num_subpix_fallback},
                     {"orientation", d.orientation},
                     {"search_ms", d.search_ms},
                     {"refine_ms", d.refine_ms},
                     {"located_only", d.located_only}};
}

LocatedBoard LocateBoard(const cv::Mat& image, const BoardSpec& board,
                         const DetectorOptions& options) {
  const Clock::time_point start = Clock::now();
  LocatedBoard located;
  BoardDetection& d = located.detection;
  std::vector<std::string> errors = options.Validate();
  for (const std::string& e : board.Validate()) errors.push_back(e);
  if (image.empty()) {
    errors.push_back("image is empty");
  } else if (image.type() != CV_8UC1 && image.type() != CV_16UC1) {
    errors.push_back("image type " + TypeName(image.type()) +
                     ": expected CV_8UC1 or CV_16UC1 (single-channel grey)");
  }
  if (!errors.empty()) {
    d.failure = DetectionFailure::kInvalidInput;
    d.message = errors[0];
    for (size_t i = 1; i < errors.size(); ++i) d.message += "; " + errors[i];
    return located;
  }

  cv::Mat& gray = located.gray;
  if (image.type() == CV_8UC1) {
    gray = image;
  } else {
    double max_value = 0.0;
    cv::minMaxLoc(image, nullptr, &max_value);
    image.convertTo(gray, CV_8U, max_value > 0.0 ? 255.0 / max_value : 0.0);
  }
  const int cols = board.cols, rows = board.rows;
  const cv::Size pattern(cols, rows);

  // Coarse search, level by level.
  std::vector<cv::Point2f> coarse;
  cv::Mat level_image = gray;
  int level = 0;
  const int flags =
      cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_NORMALIZE_IMAGE | cv::CALIB_CB_FAST_CHECK;
  int start_level = options.first_level;
  while (start_level > 0 && (gray.cols >> start_level) < options.min_search_width_px) {
    --start_level;
  }
  for (; level <= std::max(options.last_level, start_level); ++level) {
    if (level > 0) {
      if (level > start_level && (level_image.cols / 2 < 160 || level_image.rows / 2 < 120)) {
        break;
      }
      // An odd last row or column is dropped first, so that every level halves exactly:
      // OpenCV's INTER_AREA then averages 2 x 2 blocks (its fast path, about 0.05 ms for 812 x
      // 616 against 1.7 ms for the general area weights of 812 x 617 -> 406 x 308), and a
      // reduced pixel covers the same full-resolution pixels at every level.
      const cv::Mat even =
          level_image(cv::Rect(0, 0, level_image.cols & ~1, level_image.rows & ~1));
      cv::Mat reduced;
      cv::resize(even, reduced, cv::Size(even.cols / 2, even.rows / 2), 0, 0, cv::INTER_AREA);
      level_image = reduced;
    }
    if (level < start_level) continue;
    if (cv::findChessboardCorners(level_image, pattern, coarse, flags)) break;
    coarse.clear();
  }
  d.search_ms = MsSince(start);
  if (coarse.empty()) {
    d.failure = DetectionFailure::kNoBoard;
    d.message = "no board at levels " + std::to_string(start_level) + ".." +
                std::to_string(std::min(level - 1, std::max(options.last_level, start_level)));
    return located;
  }
  const Clock::time_point refine_start = Clock::now();
  d.pyramid_level = level;
  // INTER_AREA maps a reduced pixel's centre x to (x + 0.5) * scale - 0.5 at full resolution,
  // scale = 2^level (each level halves exactly, see above).
  const double sx = static_cast<double>(1 << level), sy = sx;
  std::vector<Eigen::Vector2d> grid(coarse.size());
  for (size_t i = 0; i < coarse.size(); ++i) {
    grid[i] = Eigen::Vector2d((coarse[i].x + 0.5) * sx - 0.5, (coarse[i].y + 0.5) * sy - 0.5);
  }

  OrientationRule rule = OrientationRule::kNotRun;
  const std::vector<int> order = CanonicalOrder(gray, grid, cols, rows, &rule);
  d.orientation = rule;
  std::vector<Eigen::Vector2d> ordered(order.size());
  for (size_t i = 0; i < order.size(); ++i) ordered[i] = grid[order[i]];

  if (TouchesBorder(ordered, gray.size(), options.border_margin_px)) {
    d.failure = DetectionFailure::kTouchesBorder;
    d.message =
        "a corner lies within " + FormatG(options.border_margin_px) + " px of the image border";
    d.corners_px = ordered;
    d.refine_ms = MsSince(refine_start);
    return located;
  }

  // cornerSubPix at full resolution, window limited by the corner spacing.
  const double spacing = MinSpacing(ordered, cols, rows);
  const int half_window =
      std::clamp(static_cast<int>(0.3 * spacing), 2, options.subpix_half_window_px);
  std::vector<cv::Point2f> subpix(ordered.size());
  for (size_t i = 0; i < ordered.size(); ++i) {
    subpix[i] = cv::Point2f(static_cast<float>(ordered[i].x()), static_cast<float>(ordered[i].y()));
  }
  cv::cornerSubPix(gray, subpix, cv::Size(half_window, half_window), cv::Size(-1, -1),
                   cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 30, 0.01));
  // A corner that cornerSubPix moves by more than the coarse level's uncertainty was pulled
  // to something else: the model fit then starts from the coarse position, and the corner has
  // no fallback if that fit fails too.
  const double max_move = 1.5 * std::max(sx, sy) + 2.0;
  std::vector<bool> subpix_ok(ordered.size(), true);
  for (size_t i = 0; i < ordered.size(); ++i) {
    const Eigen::Vector2d refined(subpix[i].x, subpix[i].y);
    if (!refined.allFinite() || (refined - ordered[i]).norm() > max_move) {
      subpix_ok[i] = false;
    } else {
      ordered[i] = refined;
    }
  }

  d.corners_px = std::move(ordered);
  d.found = true;
  d.located_only = true;
  d.failure = DetectionFailure::kNone;
  d.message.clear();
  located.subpix_ok = std::move(subpix_ok);
  located.max_move_px = max_move;
  d.refine_ms = MsSince(refine_start);
  return located;
}

BoardDetection RefineLocatedBoard(LocatedBoard located, const BoardSpec& board,
                                  const DetectorOptions& options) {
  BoardDetection d = std::move(located.detection);
  if (!d.found || !d.located_only) return d;
  d.located_only = false;
  const Clock::time_point refine_start = Clock::now();
  const double located_ms = d.refine_ms;
  const cv::Mat& gray = located.gray;
  const int cols = board.cols, rows = board.rows;
  const std::vector<bool>& subpix_ok = located.subpix_ok;
  const double max_move = located.max_move_px;
  std::vector<Eigen::Vector2d> ordered = std::move(d.corners_px);
  d.corners_px.clear();
  d.found = false;
  const std::vector<CornerFit> fits =
      RefineBoardCorners(gray, ordered, cols, rows, options.refiner);
  std::vector<double> sigmas, contrasts;
  for (size_t i = 0; i < fits.size(); ++i) {
    if (fits[i].ok()) {
      ordered[i] = fits[i].corner_px;
      sigmas.push_back(fits[i].sigma_px);
      contrasts.push_back(fits[i].contrast);
    } else if (!subpix_ok[i]) {
      d.failure = DetectionFailure::kRefinementFailed;
      d.message = "corner " + std::to_string(i) + ": cornerSubPix moved it by more than " +
                  FormatG(max_move) + " px and the model fit failed";
      d.refine_ms = located_ms + MsSince(refine_start);
      return d;
    }
  }
  d.num_model_fitted = static_cast<int>(sigmas.size());
  d.num_subpix_fallback = static_cast<int>(fits.size()) - d.num_model_fitted;
  d.refine_ms = located_ms + MsSince(refine_start);
  if (d.num_model_fitted < options.min_model_fraction * board.NumCorners() ||
      d.num_model_fitted == 0) {
    d.failure = DetectionFailure::kRefinementFailed;
    d.message = "only " + std::to_string(d.num_model_fitted) + " of " +
                std::to_string(board.NumCorners()) + " corners passed the model fit";
    return d;
  }
  if (TouchesBorder(ordered, gray.size(), options.border_margin_px)) {
    d.failure = DetectionFailure::kTouchesBorder;
    d.message = "a refined corner lies within " + FormatG(options.border_margin_px) +
                " px of the image border";
    d.corners_px = ordered;
    return d;
  }
  d.edge_sigma_px = Median(sigmas);
  d.contrast = Median(contrasts);
  d.sharpness_per_px = 1.0 / (std::sqrt(2.0 * std::numbers::pi) * d.edge_sigma_px);
  d.corners_px = std::move(ordered);
  d.found = true;
  d.failure = DetectionFailure::kNone;
  d.message.clear();
  return d;
}

BoardDetection DetectBoard(const cv::Mat& image, const BoardSpec& board,
                           const DetectorOptions& options) {
  return RefineLocatedBoard(LocateBoard(image, board, options), board, options);
}

}  // namespace calibd
