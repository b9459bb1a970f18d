#include "commands/arguments.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>

namespace calibd {
namespace {

bool Contains(const std::vector<std::string>& list, const std::string& item) {
  return std::find(list.begin(), list.end(), item) != list.end();
}

// A finite number > 0, the whole text.
bool ParsePositive(const std::string& text, double* out) {
  const char* end = text.data() + text.size();
  double v = 0;
  const auto [ptr, ec] = std::from_chars(text.data(), end, v);
  if (ec != std::errc() || ptr != end || !std::isfinite(v) || !(v > 0)) return false;
  *out = v;
  return true;
}

std::string JoinErrors(const std::vector<std::string>& errors) {
  std::string all;
  for (const std::string& e : errors) all += (all.empty() ? "" : "; ") + e;
  return all;
}

}  // namespace

std::optional<std::string> ReadTargetArgs(const CommandLine& line, bool require_all,
                                          TargetArgs* target) {
  const std::string type = line.ValueOr("--target", "chessboard");
  if (type != "chessboard" && type != "charuco") {
    return "--target '" + type + "': must be chessboard or charuco";
  }
  const bool charuco = type == "charuco";
  for (const char* only_charuco : {"--squares", "--marker-mm", "--dictionary"}) {
    if (!charuco && line.Has(only_charuco)) {
      return std::string(only_charuco) + " goes with --target charuco";
    }
  }
  if (charuco && line.Has("--board")) {
    return std::string("--board is the chessboard's; a ChArUco board takes --squares XxY");
  }
  if (require_all) {
    const std::vector<const char*> required =
        charuco
            ? std::vector<const char*>{"--squares", "--square-mm", "--marker-mm", "--dictionary"}
            : std::vector<const char*>{"--board", "--square-mm"};
    for (const char* option : required) {
      if (!line.Has(option)) {
        return std::string("missing ") + option +
               (charuco ? " (--target charuco needs --squares, --square-mm, --marker-mm and "
                          "--dictionary)"
                        : "");
      }
    }
  }
  double square_mm =
      charuco && target->charuco ? target->charuco->square_mm : target->board.square_mm;
  if (line.Has("--square-mm") && !ParsePositive(line.Value("--square-mm"), &square_mm)) {
    return "--square-mm '" + line.Value("--square-mm") + "': must be a number > 0";
  }
  std::string error;
  if (charuco) {
    CharucoBoardSpec board = target->charuco.value_or(CharucoBoardSpec{});
    board.square_mm = square_mm;
    if (line.Has("--squares") &&
        !CharucoBoardSpec::ParseSquares(line.Value("--squares"), &board.squares_x, &board.squares_y,
                                        &error)) {
      return "--squares: " + error;
    }
    if (line.Has("--marker-mm") && !ParsePositive(line.Value("--marker-mm"), &board.marker_mm)) {
      return "--marker-mm '" + line.Value("--marker-mm") + "': must be a number > 0";
    }
    board.dictionary = line.ValueOr("--dictionary", board.dictionary);
    if (const auto errors = board.Validate(); !errors.empty()) {
      return "invalid ChArUco board: " + JoinErrors(errors);
    }
    target->charuco = board;
    target->board = board.ChessboardEquivalent();
    return std::nullopt;
  }
  BoardSpec board = target->board;
  board.square_mm = square_mm;
  if (line.Has("--board") &&
      !BoardSpec::ParseSize(line.Value("--board"), &board.cols, &board.rows, &error)) {
    return "--board: " + error;
  }
  if (const auto errors = board.Validate(); !errors.empty()) {
    return "invalid board: " + errors.front();
  }
  target->charuco.reset();
  target->board = board;
  return std::nullopt;
}

const std::string& CommandLine::Value(const std::string& option) const {
  static const std::string kEmpty;
  const auto it = values_.find(option);
  return it == values_.end() ? kEmpty : it->second;
}

std::string CommandLine::ValueOr(const std::string& option, const std::string& fallback) const {
  const auto it = values_.find(option);
  return it == values_.end() ? fallback : it->second;
}

int UsageError(const CommandLineSpec& spec, const std::string& message) {
  std::fprintf(stderr, "calibd %s: %s\n%s", spec.command, message.c_str(), spec.usage);
  return kExitUsage;
}

int Failure(const CommandLineSpec& spec, const std::string& message) {
  std::fprintf(stderr, "calibd %s: %s\n", spec.command, message.c_str());
  return kExitFailure;
}

std::optional<int> ParseCommandLine(const CommandLineSpec& spec,
                                    const std::vector<std::string>& argv, CommandLine* line) {
  CommandLine parsed;
  for (size_t i = 0; i < argv.size(); ++i) {
    const std::string& arg = argv[i];
    if (arg == "--help" || arg == "-h") {
      std::printf("%s", spec.usage);
      return kExitOk;
    }
    std::string name = arg;
    std::optional<std::string> value;
    if (const size_t eq = arg.find('='); arg.rfind("--", 0) == 0 && eq != std::string::npos) {
      name = arg.substr(0, eq);
      value = arg.substr(eq + 1);
    }
    if (!value && Contains(spec.flags, name)) {
      parsed.values_[name].clear();
      continue;
    }
    if (!Contains(spec.with_value, name)) return UsageError(spec, "unknown option '" + arg + "'");
    if (!value) {
      if (i + 1 >= argv.size()) return UsageError(spec, "option " + name + " needs a value");
      value = argv[++i];
    } else if (value->empty()) {
      return UsageError(spec, "option " + name + " needs a value");
    }
    if (!spec.last_wins && parsed.Has(name)) {
      return UsageError(spec, "option " + name + " given twice");
    }
    parsed.values_[name] = std::move(*value);
  }
  for (const auto& required : spec.required) {
    if (!parsed.Has(required)) return UsageError(spec, "missing " + required);
  }
  *line = std::move(parsed);
  return std::nullopt;
}

}  // namespace calibd
