// `calibd target`: writes a printable calibration target at exact scale (core/printable_target.h).
//
//   calibd target --out board.svg|board.pdf|board.png --paper A4|A3|letter|WxH [--dpi N]
//                 [--board COLSxROWS] [--square-mm MM]                       (chessboard)
//   calibd target --target charuco --squares XxY --square-mm MM --marker-mm MM
//                 --dictionary NAME --out ... --paper ...                     (ChArUco)
//
// The format follows the file's extension. The board's definition and a 100 mm scale bar are
// printed below it. Exit status: 0 written, 1 the file cannot be written, 2 usage error (a bad
// option, an invalid board, a board that does not fit the paper).
#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>

#include "commands/arguments.h"
#include "commands/commands.h"
#include "core/board.h"
#include "core/charuco_board.h"
#include "core/printable_target.h"
#include "runtime/atomic_file.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

constexpr const char* kUsage =
    "usage: calibd target --out FILE.svg|FILE.pdf|FILE.png --paper A4|A3|letter|WxH [--dpi N]\n"
    "                     [--target chessboard] [--board COLSxROWS] [--square-mm MM]\n"
    "       calibd target --target charuco [--squares XxY] [--square-mm MM] [--marker-mm MM]\n"
    "                     [--dictionary NAME] --out FILE --paper PAPER [--dpi N]\n"
    "  --out         the file; its extension says the format (svg, pdf or png)\n"
    "  --paper       A4, A3, letter (turned to landscape when the board fits only that way)\n"
    "                or WIDTHxHEIGHT in mm, e.g. 300x200\n"
    "  --dpi         PNG resolution, 50..1200 (default 300); the PNG records it\n"
    "  --target      chessboard (default) or charuco\n"
    "  --board       chessboard inner corners, default 11x8\n"
    "  --square-mm   square side, mm (default 30)\n"
    "  --squares     ChArUco squares, default 12x9\n"
    "  --marker-mm   ChArUco marker side, mm, < --square-mm (default 22)\n"
    "  --dictionary  ChArUco dictionary, default DICT_5X5_1000 (OpenCV 4.6's names)\n"
    "The board is printed in OpenCV 4.6's layout (README: ChArUco); print at 100%.\n";

const CommandLineSpec kSpec = {"target",
                               kUsage,
                               {"--out", "--paper", "--dpi", "--target", "--board", "--square-mm",
                                "--squares", "--marker-mm", "--dictionary"},
                               {},
                               {"--out", "--paper"}};

int UsageError(const std::string& message) { return calibd::UsageError(kSpec, message); }
int Failure(const std::string& message) { return calibd::Failure(kSpec, message); }

bool ParseNumber(const std::string& text, double* out) {
  if (text.empty()) return false;
  const char* end = text.data() + text.size();
  const auto [ptr, ec] = std::from_chars(text.data(), end, *out);
  return ec == std::errc() && ptr == end && std::isfinite(*out);
}

std::uint32_t Crc32(const unsigned char* data, size_t n, std::uint32_t crc = 0) {
  crc = ~crc;
  for (size_t i = 0; i < n; ++i) {
    crc ^= data[i];
    for (int k = 0; k < 8; ++k) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  return ~crc;
}

// The PNG with a pHYs chunk (pixels per metre) after IHDR, so that a printer prints it at the
// scale it was drawn at.
bool EncodePng(const cv::Mat& image, double dpi, std::string* out) {
  std::vector<unsigned char> png;
  if (!cv::imencode(".png", image, png) || png.size() < 33) return false;
  const std::uint32_t ppm = static_cast<std::uint32_t>(std::lround(dpi / 0.0254));
  std::vector<unsigned char> chunk = {0, 0, 0, 9, 'p', 'H', 'Y', 's'};
  for (int k = 0; k < 2; ++k) {
    for (int b = 3; b >= 0; --b) chunk.push_back(static_cast<unsigned char>(ppm >> (8 * b)));
  }
  chunk.push_back(1);  // unit: metre
  const std::uint32_t crc = Crc32(chunk.data() + 4, chunk.size() - 4);
  for (int b = 3; b >= 0; --b) chunk.push_back(static_cast<unsigned char>(crc >> (8 * b)));
  // Signature (8) + IHDR (4 length + 4 type + 13 data + 4 CRC) = 33 bytes.
  png.insert(png.begin() + 33, chunk.begin(), chunk.end());
  out->assign(png.begin(), png.end());
  return true;
}

}  // namespace

int RunTargetCommand(const std::vector<std::string>& argv) {
  CommandLine args;
  if (const auto status = ParseCommandLine(kSpec, argv, &args)) return *status;
  TargetArgs target;
  if (auto e = ReadTargetArgs(args, /*require_all=*/false, &target)) return UsageError(*e);
  const fs::path out_path(args.Value("--out"));
  std::string extension = out_path.extension().string();
  std::transform(extension.begin(), extension.end(), extension.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (extension != ".svg" && extension != ".pdf" && extension != ".png") {
    return UsageError("--out '" + out_path.string() +
                      "': the extension must be .svg, .pdf or .png (it says the format)");
  }
  double dpi = 300.0;
  if (args.Has("--dpi")) {
    if (extension != ".png") return UsageError("--dpi goes with a .png --out");
    if (!ParseNumber(args.Value("--dpi"), &dpi) || !(dpi >= 50.0 && dpi <= 1200.0)) {
      return UsageError("--dpi '" + args.Value("--dpi") + "': must be a number in [50, 1200]");
    }
  }
  TargetPage page;
  std::string error;
  if (target.charuco) {
    if (!MakeCharucoPage(*target.charuco, args.Value("--paper"), &page, &error))
      return UsageError(error);
  } else {
    if (!MakeChessboardPage(target.board, args.Value("--paper"), &page, &error))
      return UsageError(error);
  }

  std::error_code ec;
  const fs::path out_dir = out_path.parent_path().empty() ? fs::path(".") : out_path.parent_path();
  if (!fs::is_directory(out_dir, ec)) {
    return Failure("--out '" + out_path.string() + "': directory '" + out_dir.string() +
                   "' does not exist");
  }
  std::string bytes;
  std::string size_text;
  if (extension == ".svg") {
    bytes = TargetPageSvg(page);
  } else if (extension == ".pdf") {
    bytes = TargetPagePdf(page);
  } else {
    const cv::Mat image = TargetPageRaster(page, dpi);
    if (!EncodePng(image, dpi, &bytes)) return Failure("cannot encode the PNG");
    char buf[96];
    std::snprintf(buf, sizeof(buf), ", %g dpi: %dx%d px", dpi, image.cols, image.rows);
    size_text = buf;
  }
  if (!WriteFileAtomically(out_path.string(), bytes, &error)) return Failure(error);
  std::printf("wrote %s (%s; %s%s)\n", out_path.string().c_str(), page.description.c_str(),
              page.paper.c_str(), size_text.c_str());
  return 0;
}

}  // namespace calibd
