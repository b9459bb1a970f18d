#include "core/printable_target.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>

#include <opencv2/imgproc.hpp>

namespace calibd {
namespace {

// Below the board: the gap, the scale bar (2.5 mm) and its ticks (to 4 mm), two text lines,
// then the edge margin.
constexpr double kGapMm = 6.0;
constexpr double kBarHeightMm = 2.5;
constexpr double kTextSizeMm = 2.8;
constexpr double kLineMm = 3.8;   // baseline to baseline
constexpr double kBandMm = 21.0;  // from the bar's top to the last (4th) baseline, descenders
constexpr double kMinTextWidthMm = 150.0;

std::string Num(double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.10g", v);
  return buf;
}

std::string Fixed(double v, int digits) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.*f", digits, v);
  return buf;
}

// The squares of a grid whose square (0, 0) is black, with a ChArUco board's markers when
// `charuco` is given; the scale bar and the text.
bool MakePage(int squares_x, int squares_y, double s, const CharucoBoardSpec* charuco,
              const std::vector<std::string>& lines, const std::string& paper, TargetPage* page,
              std::string* error) {
  double width = 0.0, height = 0.0;
  bool named = false;
  if (!ParsePaper(paper, &width, &height, &named, error)) return false;
  const double board_w = squares_x * s, board_h = squares_y * s;
  auto need_w = [&] { return std::max(board_w, kMinTextWidthMm) + 2.0 * kEdgeMarginMm; };
  const double need_h = board_h + 2.0 * kEdgeMarginMm + kGapMm + kBandMm;
  std::string orientation;
  if (named) {
    const bool portrait_fits = need_w() <= width && need_h <= height;
    const bool landscape_fits = need_w() <= height && need_h <= width;
    if (landscape_fits && (!portrait_fits || board_w > board_h)) {
      std::swap(width, height);
      orientation = " landscape";
    } else if (portrait_fits) {
      orientation = " portrait";
    } else {
      orientation = " either way round";
    }
  }
  const std::string paper_text =
      named ? paper + " (" + Num(width) + " x " + Num(height) + " mm)" + orientation
            : Num(width) + " x " + Num(height) + " mm";
  if (need_w() > width || need_h > height) {
    // The largest square that fits this paper (either way round for a named one).
    auto fit = [&](double w, double h) {
      const double by_w = (w - 2.0 * kEdgeMarginMm) / squares_x;
      const double by_h = (h - 2.0 * kEdgeMarginMm - kGapMm - kBandMm) / squares_y;
      return w - 2.0 * kEdgeMarginMm >= kMinTextWidthMm ? std::min(by_w, by_h) : 0.0;
    };
    const double best =
        named ? std::max(fit(width, height), fit(height, width)) : fit(width, height);
    *error = "the board (" + std::to_string(squares_x) + "x" + std::to_string(squares_y) +
             " squares of " + Num(s) + " mm: " + Num(board_w) + " x " + Num(board_h) +
             " mm) needs " + Num(need_w()) + " x " + Num(need_h) +
             " mm with the margins and the scale bar; it does not fit " + paper_text;
    *error += best > 0.0 ? ": use a larger paper or a square of at most " +
                               Fixed(std::floor(best * 10.0) / 10.0, 1) + " mm"
                         : ": use a larger paper";
    return false;
  }
  TargetPage p;
  p.width_mm = width;
  p.height_mm = height;
  p.paper = paper_text;
  p.square_mm = s;
  p.description = lines[0];
  const double x0 = (width - board_w) / 2.0, y0 = kEdgeMarginMm;
  p.board_origin_mm = Eigen::Vector2d(x0, y0);
  for (int j = 0; j < squares_y; ++j) {
    for (int i = 0; i < squares_x; ++i) {
      if ((i + j) % 2 == 0) {
        p.rects.push_back({x0 + i * s, y0 + j * s, s, s});
        continue;
      }
      if (charuco == nullptr) continue;
      const int id = charuco->MarkerAt(i, j);
      if (id < 0) continue;
      const std::vector<unsigned char> cells = charuco->MarkerCells(id);
      const int n = charuco->MarkerBits() + 2;
      const double cell = charuco->marker_mm / n;
      const auto corners = charuco->MarkerCornersInBoard(id);
      // Board coordinates have their origin one square in from the outer corner.
      const double mx = x0 + s + corners[0].x(), my = y0 + s + corners[0].y();
      // Runs of black cells in a row as one rectangle (fewer seams where renderers
      // anti-alias abutting edges).
      for (int r = 0; r < n; ++r) {
        for (int c = 0; c < n;) {
          if (!cells[r * n + c]) {
            ++c;
            continue;
          }
          int end = c;
          while (end < n && cells[r * n + end]) ++end;
          p.rects.push_back({mx + c * cell, my + r * cell, (end - c) * cell, cell});
          c = end;
        }
      }
    }
  }
  // The scale bar, left-aligned with the text, and its ticks every 10 mm (below the bar, so
  // the bar's 100 mm length is a single rectangle).
  const double left = std::max(kEdgeMarginMm, (width - std::max(board_w, kMinTextWidthMm)) / 2.0);
  const double bar_y = y0 + board_h + kGapMm;
  p.scale_bar_x_mm = left;
  p.scale_bar_y_mm = bar_y;
  p.rects.push_back({left, bar_y, kScaleBarMm, kBarHeightMm});
  for (int k = 0; k <= 10; ++k) {
    const double tick_w = 0.3;
    const double x = left + k * 10.0 - (k == 0 ? 0.0 : (k == 10 ? tick_w : tick_w / 2.0));
    p.rects.push_back({x, bar_y + kBarHeightMm, tick_w, k % 5 == 0 ? 1.5 : 0.8});
  }
  p.texts.push_back({left + kScaleBarMm + 2.0, bar_y + kBarHeightMm, kTextSizeMm, "100 mm"});
  for (size_t k = 0; k < lines.size(); ++k) {
    p.texts.push_back({left, bar_y + 4.0 + (k + 1) * kLineMm, kTextSizeMm, lines[k]});
  }
  *page = std::move(p);
  return true;
}

std::string PdfEscape(const std::string& text) {
  std::string out;
  for (const char c : text) {
    if (c == '(' || c == ')' || c == '\\') out += '\\';
    out += c;
  }
  return out;
}

std::string XmlEscape(const std::string& text) {
  std::string out;
  for (const char c : text) {
    if (c == '<') {
      out += "&lt;";
    } else if (c == '>') {
      out += "&gt;";
    } else if (c == '&') {
      out += "&amp;";
    } else {
      out += c;
    }
  }
  return out;
}

}  // namespace

bool ParsePaper(const std::string& text, double* width_mm, double* height_mm, bool* named,
                std::string* error) {
  struct Named {
    const char* name;
    double w, h;
  };
  static constexpr Named kPapers[] = {
      {"A4", 210.0, 297.0}, {"A3", 297.0, 420.0}, {"letter", 215.9, 279.4}};
  for (const Named& p : kPapers) {
    if (text == p.name) {
      *width_mm = p.w;
      *height_mm = p.h;
      *named = true;
      return true;
    }
  }
  const auto x = text.find('x');
  auto parse = [](const std::string& s, double* out) {
    if (s.empty()) return false;
    const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), *out);
    return ec == std::errc() && ptr == s.data() + s.size() && std::isfinite(*out);
  };
  double w = 0.0, h = 0.0;
  if (x == std::string::npos || !parse(text.substr(0, x), &w) || !parse(text.substr(x + 1), &h) ||
      !(w >= 50.0 && w <= 5000.0 && h >= 50.0 && h <= 5000.0)) {
    *error = "paper '" + text + "': expected A4, A3, letter or WIDTHxHEIGHT in mm, each in [50, " +
             "5000], e.g. 300x200";
    return false;
  }
  *width_mm = w;
  *height_mm = h;
  *named = false;
  return true;
}

bool MakeChessboardPage(const BoardSpec& board, const std::string& paper, TargetPage* page,
                        std::string* error) {
  const std::string size = std::to_string(board.cols) + "x" + std::to_string(board.rows);
  const std::vector<std::string> lines = {
      "Chessboard, " + size + " inner corners (" + std::to_string(board.cols + 1) + "x" +
          std::to_string(board.rows + 1) + " squares), square " + Num(board.square_mm) + " mm",
      "calibd --board " + size + " --square-mm " + Num(board.square_mm),
      "Top-left square black; inner corner 0 at its bottom-right corner",
      "Print at 100% (no fit to page) and check the 100 mm bar with a ruler. calibd target"};
  return MakePage(board.cols + 1, board.rows + 1, board.square_mm, nullptr, lines, paper, page,
                  error);
}

bool MakeCharucoPage(const CharucoBoardSpec& board, const std::string& paper, TargetPage* page,
                     std::string* error) {
  const std::string size = std::to_string(board.squares_x) + "x" + std::to_string(board.squares_y);
  const std::vector<std::string> lines = {
      "ChArUco, " + size + " squares of " + Num(board.square_mm) + " mm, markers " +
          Num(board.marker_mm) + " mm, " + board.dictionary,
      "calibd --target charuco --squares " + size + " --square-mm " + Num(board.square_mm) +
          " --marker-mm " + Num(board.marker_mm) + " --dictionary " + board.dictionary,
      "OpenCV 4.6 layout: top-left square black, marker 0 in square (1, 0); corner id = row * " +
          std::to_string(board.squares_x - 1) + " + column",
      "Print at 100% (no fit to page) and check the 100 mm bar with a ruler. calibd target"};
  return MakePage(board.squares_x, board.squares_y, board.square_mm, &board, lines, paper, page,
                  error);
}

std::string TargetPageSvg(const TargetPage& page) {
  std::string s = "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n";
  s += "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" + Num(page.width_mm) +
       "mm\" height=\"" + Num(page.height_mm) + "mm\" viewBox=\"0 0 " + Num(page.width_mm) + " " +
       Num(page.height_mm) + "\">\n";
  s += "<title>" + XmlEscape(page.description) + "</title>\n";
  s += "<rect x=\"0\" y=\"0\" width=\"" + Num(page.width_mm) + "\" height=\"" +
       Num(page.height_mm) + "\" fill=\"#ffffff\"/>\n";
  s += "<g fill=\"#000000\" shape-rendering=\"crispEdges\">\n";
  for (const TargetRect& r : page.rects) {
    s += "<rect x=\"" + Num(r.x_mm) + "\" y=\"" + Num(r.y_mm) + "\" width=\"" + Num(r.width_mm) +
         "\" height=\"" + Num(r.height_mm) + "\"/>\n";
  }
  s += "</g>\n";
  for (const TargetText& t : page.texts) {
    s += "<text x=\"" + Num(t.x_mm) + "\" y=\"" + Num(t.baseline_mm) + "\" font-size=\"" +
         Num(t.size_mm) + "\" font-family=\"Helvetica, Arial, sans-serif\" fill=\"#000000\">" +
         XmlEscape(t.text) + "</text>\n";
  }
  s += "</svg>\n";
  return s;
}

std::string TargetPagePdf(const TargetPage& page) {
  const double pt = 72.0 / 25.4;
  auto x = [&](double mm) { return Fixed(mm * pt, 4); };
  auto y = [&](double mm) { return Fixed((page.height_mm - mm) * pt, 4); };
  std::string content = "0 g\n";
  for (const TargetRect& r : page.rects) {
    content += x(r.x_mm) + " " + y(r.y_mm + r.height_mm) + " " + Fixed(r.width_mm * pt, 4) + " " +
               Fixed(r.height_mm * pt, 4) + " re\n";
  }
  content += "f\n";
  for (const TargetText& t : page.texts) {
    content += "BT /F1 " + Fixed(t.size_mm * pt, 3) + " Tf " + x(t.x_mm) + " " + y(t.baseline_mm) +
               " Td (" + PdfEscape(t.text) + ") Tj ET\n";
  }
  std::vector<std::string> objects = {
      "<< /Type /Catalog /Pages 2 0 R >>",
      "<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
      "<< /Type /Page /Parent 2 0 R /MediaBox [0 0 " + x(page.width_mm) + " " +
          Fixed(page.height_mm * pt, 4) +
          "] /Resources << /Font << /F1 5 0 R >> >> /Contents 4 0 R >>",
      "<< /Length " + std::to_string(content.size()) + " >>\nstream\n" + content + "endstream",
      "<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
      "<< /Title (" + PdfEscape(page.description) + ") /Producer (calibd target) >>",
  };
  std::string pdf = "%PDF-1.4\n%\xE2\xE3\xCF\xD3\n";
  std::vector<size_t> offsets;
  for (size_t k = 0; k < objects.size(); ++k) {
    offsets.push_back(pdf.size());
    pdf += std::to_string(k + 1) + " 0 obj\n" + objects[k] + "\nendobj\n";
  }
  const size_t xref = pdf.size();
  pdf += "xref\n0 " + std::to_string(objects.size() + 1) + "\n0000000000 65535 f \n";
  for (const size_t off : offsets) {
    char line[32];
    std::snprintf(line, sizeof(line), "%010zu 00000 n \n", off);
    pdf += line;
  }
  pdf += "trailer\n<< /Size " + std::to_string(objects.size() + 1) +
         " /Root 1 0 R /Info 6 0 R >>\nstartxref\n" + std::to_string(xref) + "\n%%EOF\n";
  return pdf;
}

cv::Mat TargetPageRaster(const TargetPage& page, double dpi) {
  const double ppmm = dpi / 25.4;
  const int width = static_cast<int>(std::lround(page.width_mm * ppmm));
  const int height = static_cast<int>(std::lround(page.height_mm * ppmm));
  cv::Mat black(height, width, CV_32F, cv::Scalar(0.0f));
  // Each rectangle's exact coverage of each pixel: the product of its overlaps along x and y.
  for (const TargetRect& r : page.rects) {
    const double x0 = r.x_mm * ppmm, x1 = (r.x_mm + r.width_mm) * ppmm;
    const double y0 = r.y_mm * ppmm, y1 = (r.y_mm + r.height_mm) * ppmm;
    const int u0 = std::max(0, static_cast<int>(std::floor(x0)));
    const int u1 = std::min(width - 1, static_cast<int>(std::ceil(x1)) - 1);
    const int v0 = std::max(0, static_cast<int>(std::floor(y0)));
    const int v1 = std::min(height - 1, static_cast<int>(std::ceil(y1)) - 1);
    for (int v = v0; v <= v1; ++v) {
      const double oy = std::min(y1, v + 1.0) - std::max(y0, static_cast<double>(v));
      if (oy <= 0.0) continue;
      float* row = black.ptr<float>(v);
      for (int u = u0; u <= u1; ++u) {
        const double ox = std::min(x1, u + 1.0) - std::max(x0, static_cast<double>(u));
        if (ox > 0.0) row[u] += static_cast<float>(ox * oy);
      }
    }
  }
  cv::Mat image;
  black.convertTo(image, CV_8U, -255.0, 255.0);
  for (const TargetText& t : page.texts) {
    // Hershey simplex: a capital is about 22/30 of the font scale's 30 px height.
    const double scale = t.size_mm * 0.72 * ppmm / 22.0;
    cv::putText(image, t.text,
                cv::Point(static_cast<int>(std::lround(t.x_mm * ppmm)),
                          static_cast<int>(std::lround(t.baseline_mm * ppmm))),
                cv::FONT_HERSHEY_SIMPLEX, scale, cv::Scalar(0),
                std::max(1, static_cast<int>(std::lround(0.08 * t.size_mm * ppmm))), cv::LINE_AA);
  }
  return image;
}

}  // namespace calibd
