#include "core/charuco_detector.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <numbers>

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <opencv2/aruco.hpp>
#include <opencv2/imgproc.hpp>

#include "core/internal/option_checks.h"

namespace calibd {
namespace {

using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + mid, v.end());
  return v[mid];
}

std::string TypeName(int type) {
  static const char* kDepths[] = {"8U", "8S", "16U", "16S", "32S", "32F", "64F", "16F"};
  return "CV_" + std::string(kDepths[CV_MAT_DEPTH(type)]) + "C" + std::to_string(CV_MAT_CN(type));
}

// The homography board (mm, z = 0) -> image (px) through four point pairs (exact, DLT with
// h33 = 1). Returns false when the points are degenerate.
bool HomographyFrom4(const std::array<Eigen::Vector2d, 4>& board,
                     const std::array<Eigen::Vector2d, 4>& image, Eigen::Matrix3d* h) {
  Eigen::Matrix<double, 8, 8> a;
  Eigen::Matrix<double, 8, 1> b;
  for (int k = 0; k < 4; ++k) {
    const double x = board[k].x(), y = board[k].y(), u = image[k].x(), v = image[k].y();
    a.row(2 * k) << x, y, 1, 0, 0, 0, -u * x, -u * y;
    a.row(2 * k + 1) << 0, 0, 0, x, y, 1, -v * x, -v * y;
    b(2 * k) = u;
    b(2 * k + 1) = v;
  }
  Eigen::FullPivLU<Eigen::Matrix<double, 8, 8>> lu(a);
  if (!lu.isInvertible()) return false;
  const Eigen::Matrix<double, 8, 1> p = lu.solve(b);
  *h << p(0), p(1), p(2), p(3), p(4), p(5), p(6), p(7), 1.0;
  return h->allFinite();
}

// Least-squares homography board -> image through n >= 4 point pairs (DLT with h33 = 1 on
// coordinates centred and scaled for conditioning). Returns false when degenerate.
bool FitHomography(const std::vector<Eigen::Vector2d>& board,
                   const std::vector<Eigen::Vector2d>& image, Eigen::Matrix3d* h) {
  const size_t n = board.size();
  Eigen::Vector2d mb = Eigen::Vector2d::Zero(), mi = Eigen::Vector2d::Zero();
  for (size_t k = 0; k < n; ++k) {
    mb += board[k];
    mi += image[k];
  }
  mb /= n;
  mi /= n;
  double sb = 0.0, si = 0.0;
  for (size_t k = 0; k < n; ++k) {
    sb += (board[k] - mb).norm();
    si += (image[k] - mi).norm();
  }
  if (!(sb > 0.0) || !(si > 0.0)) return false;
  sb = n / sb;
  si = n / si;
  Eigen::Matrix<double, 8, 8> ata = Eigen::Matrix<double, 8, 8>::Zero();
  Eigen::Matrix<double, 8, 1> atb = Eigen::Matrix<double, 8, 1>::Zero();
  for (size_t k = 0; k < n; ++k) {
    const double x = (board[k].x() - mb.x()) * sb, y = (board[k].y() - mb.y()) * sb;
    const double u = (image[k].x() - mi.x()) * si, v = (image[k].y() - mi.y()) * si;
    Eigen::Matrix<double, 8, 1> r1, r2;
    r1 << x, y, 1, 0, 0, 0, -u * x, -u * y;
    r2 << 0, 0, 0, x, y, 1, -v * x, -v * y;
    ata += r1 * r1.transpose() + r2 * r2.transpose();
    atb += r1 * u + r2 * v;
  }
  const Eigen::LDLT<Eigen::Matrix<double, 8, 8>> ldlt(ata);
  if (ldlt.info() != Eigen::Success) return false;
  const Eigen::Matrix<double, 8, 1> p = ldlt.solve(atb);
  Eigen::Matrix3d normalized;
  normalized << p(0), p(1), p(2), p(3), p(4), p(5), p(6), p(7), 1.0;
  Eigen::Matrix3d tb, ti_inv;
  tb << sb, 0, -sb * mb.x(), 0, sb, -sb * mb.y(), 0, 0, 1;
  ti_inv << 1.0 / si, 0, mi.x(), 0, 1.0 / si, mi.y(), 0, 0, 1;
  *h = ti_inv * normalized * tb;
  return h->allFinite();
}

Eigen::Vector2d Apply(const Eigen::Matrix3d& h, const Eigen::Vector2d& p) {
  const Eigen::Vector3d q = h * Eigen::Vector3d(p.x(), p.y(), 1.0);
  return q.head<2>() / q.z();
}

// The image of a marker's centre: where its diagonals cross (projectively exact).
Eigen::Vector2d DiagonalCrossing(const std::array<Eigen::Vector2d, 4>& c) {
  const Eigen::Vector3d l1 =
      Eigen::Vector3d(c[0].x(), c[0].y(), 1.0).cross(Eigen::Vector3d(c[2].x(), c[2].y(), 1.0));
  const Eigen::Vector3d l2 =
      Eigen::Vector3d(c[1].x(), c[1].y(), 1.0).cross(Eigen::Vector3d(c[3].x(), c[3].y(), 1.0));
  const Eigen::Vector3d x = l1.cross(l2);
  if (std::abs(x.z()) < 1e-12) return 0.25 * (c[0] + c[1] + c[2] + c[3]);
  return x.head<2>() / x.z();
}

// Bilinear grey level at p (px); p must be at least 1 px inside the image.
double Bilinear(const cv::Mat& gray, const Eigen::Vector2d& p) {
  const int u = static_cast<int>(std::floor(p.x())), v = static_cast<int>(std::floor(p.y()));
  const double fu = p.x() - u, fv = p.y() - v;
  const uchar* r0 = gray.ptr<uchar>(v);
  const uchar* r1 = gray.ptr<uchar>(v + 1);
  return (1 - fv) * ((1 - fu) * r0[u] + fu * r0[u + 1]) + fv * ((1 - fu) * r1[u] + fu * r1[u + 1]);
}

struct MarkerState {
  int index = -1;  // into CharucoDetection::markers
  Eigen::Matrix3d image_from_board = Eigen::Matrix3d::Identity();
  bool homography_ok = false;
  int agree = 0, disagree = 0;
  bool checked = false;             // has an agreeing neighbour and does not disagree with most
  double black = 0.0, white = 0.0;  // its border cells' and white rim's grey levels
  bool levels_ok = false;
};

}  // namespace

std::vector<std::string> CharucoDetectorOptions::Validate() const {
  internal::OptionChecks c("charuco.");
  c.RequireInt(marker_level >= 0 && marker_level <= 3, "marker_level", marker_level,
               "must be in [0, 3]");
  c.RequireInt(min_search_width_px >= 0, "min_search_width_px", min_search_width_px,
               "must be >= 0");
  c.RequireInt(
      threshold_window_px >= 3 && threshold_window_px <= 99 && threshold_window_px % 2 == 1,
      "threshold_window_px", threshold_window_px, "must be odd, in [3, 99]");
  c.RequireInt(min_markers >= 1, "min_markers", min_markers, "must be >= 1");
  c.RequireInt(min_corners >= 1, "min_corners", min_corners, "must be >= 1");
  c.Require(max_marker_disagreement > 0.0 && max_marker_disagreement <= 1.0,
            "max_marker_disagreement", max_marker_disagreement, "must be in (0, 1]");
  c.Require(max_corner_disagreement > 0.0 && max_corner_disagreement <= 1.0,
            "max_corner_disagreement", max_corner_disagreement, "must be in (0, 1]");
  c.Require(border_margin_px >= 0.0 && std::isfinite(border_margin_px), "border_margin_px",
            border_margin_px, "must be >= 0");
  c.RequireInt(subpix_half_window_px >= 2 && subpix_half_window_px <= 20, "subpix_half_window_px",
               subpix_half_window_px, "must be in [2, 20]");
  c.Nest("charuco.refiner.", refiner.Validate());
  return c.Take();
}

std::string CharucoDetection::BriefReport() const {
  char buf[256];
  if (found) {
    std::snprintf(buf, sizeof(buf),
                  "found %zu corners from %zu markers at level %d (%d fits failed)", corners.size(),
                  markers.size(), marker_level, num_fit_failed);
    return buf;
  }
  return std::string("rejected (") + internal::NameOf(kCharucoFailureNames, failure) +
         "): " + reason;
}

void to_json(nlohmann::json& j, const CharucoDetection& d) {
  nlohmann::json corners = nlohmann::json::array();
  for (const CharucoCorner& c : d.corners) corners.push_back({c.id, c.px.x(), c.px.y()});
  nlohmann::json markers = nlohmann::json::array();
  for (const CharucoMarker& m : d.markers) {
    nlohmann::json pts = nlohmann::json::array();
    for (const Eigen::Vector2d& p : m.corners_px) pts.push_back({p.x(), p.y()});
    markers.push_back({{"id", m.id}, {"corners_px", pts}});
  }
  j = {{"found", d.found},
       {"failure", d.failure},
       {"reason", d.reason},
       {"corners", corners},
       {"markers", markers},
       {"marker_level", d.marker_level},
       {"num_isolated_markers", d.num_isolated_markers},
       {"num_predicted_corners", d.num_predicted_corners},
       {"num_fit_failed", d.num_fit_failed},
       {"edge_sigma_px", d.edge_sigma_px},
       {"sharpness_per_px", d.sharpness_per_px},
       {"contrast", d.contrast},
       {"markers_ms", d.markers_ms},
       {"corners_ms", d.corners_ms}};
}

CharucoDetection DetectCharuco(const cv::Mat& image, const CharucoBoardSpec& board,
                               const CharucoDetectorOptions& options) {
  CharucoDetection d;
  auto fail = [&](CharucoFailure failure, std::string reason) {
    d.found = false;
    d.failure = failure;
    d.reason = std::move(reason);
    d.corners.clear();
    return d;
  };
  std::vector<std::string> errors = board.Validate();
  for (std::string& e : options.Validate()) errors.push_back(std::move(e));
  if (image.empty())
    errors.push_back("image: empty");
  else if (image.type() != CV_8UC1 && image.type() != CV_16UC1) {
    errors.push_back("image type " + TypeName(image.type()) +
                     ": expected CV_8UC1 or CV_16UC1 (single-channel grey)");
  }
  if (!errors.empty()) {
    std::string all;
    for (const std::string& e : errors) all += (all.empty() ? "" : "; ") + e;
    return fail(CharucoFailure::kInvalidInput, all);
  }
  cv::Mat gray = image;
  if (image.type() == CV_16UC1) {
    double max_value = 0.0;
    cv::minMaxLoc(image, nullptr, &max_value);
    image.convertTo(gray, CV_8U, max_value > 0.0 ? 255.0 / max_value : 0.0);
  }

  // 2. Markers at the reduced level.
  const Clock::time_point t0 = Clock::now();
  int level = options.marker_level;
  while (level > 0 && (gray.cols >> level) < options.min_search_width_px) --level;
  d.marker_level = level;
  cv::Mat reduced = gray;
  if (level > 0) {
    cv::resize(gray, reduced, cv::Size(gray.cols >> level, gray.rows >> level), 0, 0,
               cv::INTER_AREA);
  }
  const ArucoDictionaryInfo* info = FindArucoDictionary(board.dictionary);
  const cv::Ptr<cv::aruco::Dictionary> dictionary =
      cv::aruco::getPredefinedDictionary(info->opencv_id);
  const cv::Ptr<cv::aruco::DetectorParameters> params = cv::aruco::DetectorParameters::create();
  params->cornerRefinementMethod = cv::aruco::CORNER_REFINE_NONE;  // refined below
  // One adaptive threshold window instead of OpenCV's three (3, 13, 23 px): a third of the
  // cost, and at the search level the markers' cells are 2..7 px, which one window suits.
  params->adaptiveThreshWinSizeMin = options.threshold_window_px;
  params->adaptiveThreshWinSizeMax = options.threshold_window_px;
  std::vector<std::vector<cv::Point2f>> marker_corners;
  std::vector<int> ids;
  cv::aruco::detectMarkers(reduced, dictionary, marker_corners, ids, params);
  const double scale = static_cast<double>(1 << level);
  for (size_t k = 0; k < ids.size(); ++k) {
    CharucoMarker m;
    m.id = ids[k];
    for (int c = 0; c < 4; ++c) {
      m.corners_px[c] = Eigen::Vector2d((marker_corners[k][c].x + 0.5) * scale - 0.5,
                                        (marker_corners[k][c].y + 0.5) * scale - 0.5);
    }
    d.markers.push_back(m);
  }
  // The marker corners at full resolution: the reduced search leaves them a few px off (the
  // polygon's vertices, refined on the reduced frame), so each is refined again by
  // cv::cornerSubPix at full resolution, in a window that stays inside the marker's border
  // cell and the white rim around it.
  const double rim_to_square = (board.square_mm - board.marker_mm) / 2.0 / board.marker_mm;
  const double cell_to_marker = 1.0 / (board.MarkerBits() + 2);
  for (CharucoMarker& m : d.markers) {
    double side_px = 1e300;
    for (int c = 0; c < 4; ++c) {
      side_px = std::min(side_px, (m.corners_px[(c + 1) % 4] - m.corners_px[c]).norm());
    }
    const double feature_px = side_px * std::min(rim_to_square, cell_to_marker);
    const int half = std::clamp(static_cast<int>(0.8 * feature_px), 2, 8);
    std::vector<cv::Point2f> pts;
    for (const Eigen::Vector2d& c : m.corners_px) {
      pts.emplace_back(static_cast<float>(c.x()), static_cast<float>(c.y()));
    }
    bool inside_image = true;
    for (const cv::Point2f& p : pts) {
      inside_image = inside_image && p.x >= half + 1 && p.y >= half + 1 &&
                     p.x <= gray.cols - half - 2 && p.y <= gray.rows - half - 2;
    }
    if (!inside_image) continue;
    cv::cornerSubPix(gray, pts, cv::Size(half, half), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 30, 0.01));
    for (int c = 0; c < 4; ++c) {
      const Eigen::Vector2d refined(pts[c].x, pts[c].y);
      if (refined.allFinite() && (refined - m.corners_px[c]).norm() <= 0.5 * feature_px + scale) {
        m.corners_px[c] = refined;
      }
    }
  }
  std::sort(d.markers.begin(), d.markers.end(),
            [](const CharucoMarker& a, const CharucoMarker& b) { return a.id < b.id; });
  d.markers_ms = MsSince(t0);

  // 3. Checks.
  const Clock::time_point t1 = Clock::now();
  const int num_markers = board.NumMarkers();
  for (size_t k = 0; k < d.markers.size(); ++k) {
    const int id = d.markers[k].id;
    if (id < 0 || id >= num_markers) {
      d.corners_ms = MsSince(t1);
      return fail(CharucoFailure::kForeignMarker,
                  "marker id " + std::to_string(id) + " does not belong to the board (a " +
                      std::to_string(board.squares_x) + "x" + std::to_string(board.squares_y) +
                      " board has ids 0.." + std::to_string(num_markers - 1) +
                      "): another board or dictionary in view?");
    }
    if (k > 0 && d.markers[k - 1].id == id) {
      d.corners_ms = MsSince(t1);
      return fail(CharucoFailure::kDuplicateMarker,
                  "marker id " + std::to_string(id) + " seen twice: two boards in view?");
    }
  }
  if (static_cast<int>(d.markers.size()) < options.min_markers) {
    d.corners_ms = MsSince(t1);
    return fail(CharucoFailure::kTooFewMarkers,
                std::to_string(d.markers.size()) + " markers of " + board.dictionary +
                    " found, min_markers = " + std::to_string(options.min_markers));
  }
  std::map<int, MarkerState> state;  // by marker id
  for (size_t k = 0; k < d.markers.size(); ++k) {
    MarkerState s;
    s.index = static_cast<int>(k);
    s.homography_ok = HomographyFrom4(board.MarkerCornersInBoard(d.markers[k].id),
                                      d.markers[k].corners_px, &s.image_from_board);
    state[d.markers[k].id] = s;
  }
  auto board_centre = [&](int id) {
    const auto c = board.MarkerCornersInBoard(id);
    return Eigen::Vector2d(0.25 * (c[0] + c[1] + c[2] + c[3]));
  };
  static constexpr int kOffsets[8][2] = {{-1, -1}, {1, -1}, {-1, 1}, {1, 1},
                                         {-2, 0},  {2, 0},  {0, -2}, {0, 2}};
  // How far (squares) marker `to`'s detected centre is from where marker `from` predicts it.
  auto error_squares = [&](int from, int to) {
    const MarkerState& a = state.at(from);
    if (!a.homography_ok) return std::numeric_limits<double>::infinity();
    const Eigen::Vector2d seen = Apply(a.image_from_board.inverse(),
                                       DiagonalCrossing(d.markers[state.at(to).index].corners_px));
    const double e = (seen - board_centre(to)).norm() / board.square_mm;
    return std::isfinite(e) ? e : std::numeric_limits<double>::infinity();
  };
  for (auto& [id, s] : state) {
    const Eigen::Vector2i sq = board.MarkerSquare(id);
    for (const auto& o : kOffsets) {
      const int n = board.MarkerAt(sq.x() + o[0], sq.y() + o[1]);
      if (n < 0 || state.find(n) == state.end()) continue;
      // A pair agrees when either marker predicts the other: one marker's 4 corners
      // extrapolated two squares away carry its corner noise several-fold, a misplaced marker
      // is off by at least sqrt(2) squares both ways.
      if (std::min(error_squares(id, n), error_squares(n, id)) <= options.max_marker_disagreement) {
        ++s.agree;
      } else {
        ++s.disagree;
      }
    }
  }
  for (auto& [id, s] : state) {
    if (s.disagree > s.agree) {
      d.corners_ms = MsSince(t1);
      char buf[64];
      std::snprintf(buf, sizeof(buf), "%g", options.max_marker_disagreement);
      return fail(CharucoFailure::kInconsistentMarkers,
                  "marker " + std::to_string(id) + " disagrees with " + std::to_string(s.disagree) +
                      " of its " + std::to_string(s.agree + s.disagree) +
                      " detected neighbours (by more than " + buf +
                      " square): a board of another size, layout or dictionary?");
    }
    s.checked = s.homography_ok && s.agree > 0;
    if (s.agree + s.disagree == 0) ++d.num_isolated_markers;
  }

  // The black and white levels of each checked marker: its border cells' centres and the
  // middle of the white rim around it.
  const double cell_mm = board.marker_mm / (board.MarkerBits() + 2);
  const double rim_mm = (board.square_mm - board.marker_mm) / 2.0;
  auto inside = [&](const Eigen::Vector2d& p, double margin) {
    return p.allFinite() && p.x() >= margin && p.y() >= margin && p.x() <= gray.cols - 1 - margin &&
           p.y() <= gray.rows - 1 - margin;
  };
  for (auto& [id, s] : state) {
    if (!s.checked) continue;
    const auto c = board.MarkerCornersInBoard(id);
    double black = 0.0, white = 0.0;
    int num = 0;
    bool ok = true;
    for (int e = 0; e < 4 && ok; ++e) {
      const Eigen::Vector2d along = (c[(e + 1) % 4] - c[e]).normalized();
      const Eigen::Vector2d out(along.y(), -along.x());  // away from the marker (clockwise)
      for (const double t : {0.25, 0.5, 0.75}) {
        const Eigen::Vector2d edge = c[e] + t * (c[(e + 1) % 4] - c[e]);
        const Eigen::Vector2d b = Apply(s.image_from_board, edge - 0.5 * cell_mm * out);
        const Eigen::Vector2d w = Apply(s.image_from_board, edge + 0.5 * rim_mm * out);
        if (!inside(b, 2.0) || !inside(w, 2.0)) {
          ok = false;
          break;
        }
        black += Bilinear(gray, b);
        white += Bilinear(gray, w);
        ++num;
      }
    }
    if (ok && num > 0) {
      s.black = black / num;
      s.white = white / num;
      s.levels_ok = s.white - s.black > 10.0;
    }
  }

  // 4. Corner predictions.
  const std::vector<Eigen::Vector3d> corners_in_board = board.CornersInBoard();
  const double s_mm = board.square_mm;
  const double rim_fraction = (board.square_mm - board.marker_mm) / 2.0 / board.square_mm;
  struct Predicted {
    int id;
    Eigen::Vector2d px;
    double square_px;  // local square size (the smaller of the two axes), px
    double angle_x, angle_y;
  };
  std::vector<Predicted> predicted;
  for (int id = 0; id < board.NumCorners(); ++id) {
    const Eigen::Vector2d c = corners_in_board[id].head<2>();
    std::vector<Eigen::Vector2d> preds;
    const Eigen::Matrix3d* h = nullptr;
    for (const int m : board.MarkersAtCorner(id)) {
      const auto it = state.find(m);
      if (m < 0 || it == state.end() || !it->second.checked) continue;
      preds.push_back(Apply(it->second.image_from_board, c));
      h = &it->second.image_from_board;
    }
    if (preds.empty()) continue;
    // The prediction itself: a homography fitted (least squares) to the corners of every
    // checked marker within 1.6 squares of the corner (its two, and the next ring), which
    // averages their noise; the single markers' predictions above only check each other.
    std::vector<Eigen::Vector2d> from, to;
    const int col = id % board.CornerCols(), row = id / board.CornerCols();
    for (int j = row - 1; j <= row + 2; ++j) {
      for (int i = col - 1; i <= col + 2; ++i) {
        const int mid = board.MarkerAt(i, j);
        const auto it = state.find(mid);
        if (mid < 0 || it == state.end() || !it->second.checked) continue;
        if ((board_centre(mid) - c).norm() > 1.6 * s_mm) continue;
        const auto mc = board.MarkerCornersInBoard(mid);
        for (int k = 0; k < 4; ++k) {
          from.push_back(mc[k]);
          to.push_back(d.markers[it->second.index].corners_px[k]);
        }
      }
    }
    Eigen::Matrix3d local = *h;
    if (from.size() >= 8 && !FitHomography(from, to, &local)) local = *h;
    h = &local;
    const Eigen::Vector2d ex = Apply(*h, c + Eigen::Vector2d(0.5 * s_mm, 0.0)) -
                               Apply(*h, c - Eigen::Vector2d(0.5 * s_mm, 0.0));
    const Eigen::Vector2d ey = Apply(*h, c + Eigen::Vector2d(0.0, 0.5 * s_mm)) -
                               Apply(*h, c - Eigen::Vector2d(0.0, 0.5 * s_mm));
    const double square_px = std::min(ex.norm(), ey.norm());
    if (preds.size() == 2) {
      const double apart = (preds[0] - preds[1]).norm();
      if (!(apart <= options.max_corner_disagreement * square_px)) {
        d.corners_ms = MsSince(t1);
        char buf[160];
        std::snprintf(buf, sizeof(buf),
                      "corner %d: its two markers predict it %.1f px apart (square %.1f px, "
                      "limit %g of it)",
                      id, apart, square_px, options.max_corner_disagreement);
        return fail(CharucoFailure::kInconsistentCorners, buf);
      }
    }
    // The black squares beside the corner must be black: a board of another size has white
    // margin where this board's outer black squares are (its markers are where this board's
    // are, so only the squares tell).
    for (const int m : board.MarkersAtCorner(id)) {
      const auto it = state.find(m);
      if (m < 0 || it == state.end() || !it->second.levels_ok) continue;
      const MarkerState& ms = it->second;
      const double threshold = 0.5 * (ms.black + ms.white);
      const int col = id % board.CornerCols(), row = id / board.CornerCols();
      for (int dj = 0; dj <= 1; ++dj) {
        for (int di = 0; di <= 1; ++di) {
          if ((col + di + row + dj) % 2 != 0) continue;  // a white square
          // Square (col + di, row + dj)'s centre, and 4 points a quarter square around it.
          const Eigen::Vector2d centre((col + di - 0.5) * s_mm, (row + dj - 0.5) * s_mm);
          double sum_level = 0.0;
          int num = 0;
          for (const auto& [ox, oy] :
               {std::pair{0.0, 0.0}, std::pair{0.25, 0.0}, std::pair{-0.25, 0.0},
                std::pair{0.0, 0.25}, std::pair{0.0, -0.25}}) {
            const Eigen::Vector2d q =
                Apply(ms.image_from_board, centre + Eigen::Vector2d(ox * s_mm, oy * s_mm));
            if (!inside(q, 2.0)) continue;
            sum_level += Bilinear(gray, q);
            ++num;
          }
          if (num < 5) continue;
          if (sum_level / num > threshold) {
            d.corners_ms = MsSince(t1);
            char buf[256];
            std::snprintf(buf, sizeof(buf),
                          "corner %d: square (%d, %d) beside it is white (grey %.0f; marker %d's "
                          "black %.0f, white %.0f) where the board has a black square: a board "
                          "of another size?",
                          id, col + di, row + dj, sum_level / num, m, ms.black, ms.white);
            return fail(CharucoFailure::kInconsistentCorners, buf);
          }
        }
      }
    }
    const Eigen::Vector2d p = Apply(local, c);
    const double margin = options.border_margin_px;
    if (!(p.x() >= margin && p.y() >= margin && p.x() <= gray.cols - 1 - margin &&
          p.y() <= gray.rows - 1 - margin)) {
      continue;
    }
    predicted.push_back({id, p, square_px, std::atan2(ex.y(), ex.x()), std::atan2(ey.y(), ey.x())});
  }
  d.num_predicted_corners = static_cast<int>(predicted.size());

  // 5. Refinement: cornerSubPix, then the X-junction fit, windows inside the white rim (the
  // markers' edges are 2 px further out, about 2.5 blur sigmas).
  std::vector<double> sigmas, contrasts;
  sigmas.reserve(predicted.size());
  contrasts.reserve(predicted.size());
  for (const Predicted& p : predicted) {
    const double rim_px = rim_fraction * p.square_px;
    const int limit = static_cast<int>(std::floor(rim_px - 2.0));
    const int subpix_half = std::clamp(
        std::min({options.subpix_half_window_px, limit, static_cast<int>(0.3 * p.square_px)}), 2,
        20);
    std::vector<cv::Point2f> pt = {
        cv::Point2f(static_cast<float>(p.px.x()), static_cast<float>(p.px.y()))};
    cv::cornerSubPix(gray, pt, cv::Size(subpix_half, subpix_half), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 30, 0.01));
    Eigen::Vector2d start(pt[0].x, pt[0].y);
    if (!start.allFinite() || (start - p.px).norm() > 0.25 * p.square_px) start = p.px;
    CornerRefinerOptions refiner = options.refiner;
    refiner.half_window_px = std::clamp(
        std::min({options.refiner.half_window_px, limit, static_cast<int>(0.4 * p.square_px)}), 2,
        20);
    const CornerFit fit = RefineCorner(gray, start, p.angle_x, p.angle_y, refiner);
    if (!fit.ok()) {
      ++d.num_fit_failed;
      continue;
    }
    d.corners.push_back({p.id, fit.corner_px});
    sigmas.push_back(fit.sigma_px);
    contrasts.push_back(fit.contrast);
  }
  d.corners_ms = MsSince(t1);
  if (static_cast<int>(d.corners.size()) < options.min_corners) {
    const int n = static_cast<int>(d.corners.size());
    return fail(CharucoFailure::kTooFewCorners,
                std::to_string(n) + " corners refined (" + std::to_string(d.num_predicted_corners) +
                    " predicted, " + std::to_string(d.num_fit_failed) +
                    " fits failed), min_corners = " + std::to_string(options.min_corners));
  }
  d.found = true;
  d.failure = CharucoFailure::kNone;
  // As the chessboard detector's figure (core/board_detector.cpp), from the same fit.
  d.edge_sigma_px = Median(std::move(sigmas));
  d.contrast = Median(std::move(contrasts));
  d.sharpness_per_px = 1.0 / (std::sqrt(2.0 * std::numbers::pi) * d.edge_sigma_px);
  return d;
}

BoardDetection BoardDetectionFromCharuco(const CharucoDetection& c) {
  BoardDetection d;
  d.found = c.found;
  switch (c.failure) {
    case CharucoFailure::kNone:
      d.failure = DetectionFailure::kNone;
      break;
    case CharucoFailure::kInvalidInput:
      d.failure = DetectionFailure::kInvalidInput;
      break;
    case CharucoFailure::kTooFewMarkers:
      d.failure = DetectionFailure::kNoBoard;
      break;
    default:
      d.failure = DetectionFailure::kRefinementFailed;
      break;
  }
  d.message = c.found ? std::string() : c.BriefReport();
  if (c.found) {
    d.corners_px.reserve(c.corners.size());
    d.corner_ids.reserve(c.corners.size());
    for (const CharucoCorner& k : c.corners) {
      d.corners_px.push_back(k.px);
      d.corner_ids.push_back(k.id);
    }
    d.sharpness_per_px = c.sharpness_per_px;
    d.edge_sigma_px = c.edge_sigma_px;
    d.contrast = c.contrast;
    d.num_model_fitted = static_cast<int>(c.corners.size());
  }
  d.pyramid_level = c.marker_level;
  d.search_ms = c.markers_ms;
  d.refine_ms = c.corners_ms;
  return d;
}

}  // namespace calibd
