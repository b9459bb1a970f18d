// The subcommands' one argument helper: both spellings of an option read alike, and every
// mistake is one line in one wording, followed by the usage, with the usage exit status.
#include "commands/arguments.h"

#include <gtest/gtest.h>

#include <string>
#include <vector>

namespace calibd {
namespace {

const CommandLineSpec kSpec = {"demo",
                               "usage: calibd demo --in FILE [--out FILE] [--quiet]\n",
                               {"--in", "--out"},
                               {"--quiet"},
                               {"--in"}};

struct Parsed {
  std::optional<int> status;
  CommandLine line;
  std::string out, err;
};

Parsed Parse(const std::vector<std::string>& argv, const CommandLineSpec& spec = kSpec) {
  Parsed p;
  ::testing::internal::CaptureStdout();
  ::testing::internal::CaptureStderr();
  p.status = ParseCommandLine(spec, argv, &p.line);
  p.out = ::testing::internal::GetCapturedStdout();
  p.err = ::testing::internal::GetCapturedStderr();
  return p;
}

TEST(CommandLineTest, BothSpellingsOfAnOptionReadAlike) {
  for (const auto& argv :
       std::vector<std::vector<std::string>>{{"--in", "a.json", "--out", "b=c.json", "--quiet"},
                                             {"--in=a.json", "--out=b=c.json", "--quiet"},
                                             {"--quiet", "--out", "b=c.json", "--in=a.json"}}) {
    const Parsed p = Parse(argv);
    ASSERT_FALSE(p.status.has_value()) << p.err;
    EXPECT_EQ(p.line.Value("--in"), "a.json");
    EXPECT_EQ(p.line.Value("--out"), "b=c.json");
    EXPECT_TRUE(p.line.Flag("--quiet"));
    EXPECT_TRUE(p.err.empty());
  }
  const Parsed bare = Parse({"--in", "a"});
  ASSERT_FALSE(bare.status.has_value());
  EXPECT_FALSE(bare.line.Has("--out"));
  EXPECT_EQ(bare.line.Value("--out"), "");
  EXPECT_EQ(bare.line.ValueOr("--out", "x"), "x");
  EXPECT_FALSE(bare.line.Flag("--quiet"));
}

TEST(CommandLineTest, EveryMistakeIsOneLineThenTheUsage) {
  const std::string usage = kSpec.usage;
  const std::vector<std::pair<std::vector<std::string>, std::string>> cases = {
      {{"--colour", "red"}, "unknown option '--colour'"},
      {{"--in", "a", "--quiet=1"}, "unknown option '--quiet=1'"},
      {{"--in"}, "option --in needs a value"},
      {{"--in="}, "option --in needs a value"},
      {{"--in", "a", "--in=b"}, "option --in given twice"},
      {{"--out", "b"}, "missing --in"},
      {{}, "missing --in"},
  };
  for (const auto& [argv, message] : cases) {
    const Parsed p = Parse(argv);
    ASSERT_TRUE(p.status.has_value()) << message;
    EXPECT_EQ(*p.status, kExitUsage) << message;
    EXPECT_EQ(p.err, "calibd demo: " + message + "\n" + usage);
    EXPECT_TRUE(p.out.empty());
  }
}

TEST(CommandLineTest, LastWinsWhenTheCommandSaysSo) {
  CommandLineSpec spec = kSpec;
  spec.last_wins = true;
  const Parsed p = Parse({"--in", "a", "--in=b"}, spec);
  ASSERT_FALSE(p.status.has_value()) << p.err;
  EXPECT_EQ(p.line.Value("--in"), "b");
}

TEST(CommandLineTest, HelpPrintsTheUsageAndSucceeds) {
  for (const auto& argv :
       std::vector<std::vector<std::string>>{{"--help"}, {"-h"}, {"--in", "a", "--help"}}) {
    const Parsed p = Parse(argv);
    ASSERT_TRUE(p.status.has_value());
    EXPECT_EQ(*p.status, kExitOk);
    EXPECT_EQ(p.out, kSpec.usage);
    EXPECT_TRUE(p.err.empty());
  }
  // As a value it is a value.
  const Parsed value = Parse({"--in", "--help"});
  ASSERT_FALSE(value.status.has_value());
  EXPECT_EQ(value.line.Value("--in"), "--help");
}

TEST(CommandLineTest, FailureAndUsageErrorStartTheSameWay) {
  ::testing::internal::CaptureStderr();
  EXPECT_EQ(Failure(kSpec, "no such file"), kExitFailure);
  EXPECT_EQ(UsageError(kSpec, "--in 'x': bad"), kExitUsage);
  EXPECT_EQ(::testing::internal::GetCapturedStderr(),
            std::string("calibd demo: no such file\ncalibd demo: --in 'x': bad\n") + kSpec.usage);
}

const CommandLineSpec kTargetSpec = {
    "demo",
    "usage: calibd demo [target options]\n",
    {"--target", "--board", "--square-mm", "--squares", "--marker-mm", "--dictionary"},
    {},
    {}};

std::optional<std::string> Target(const std::vector<std::string>& argv, bool require_all,
                                  TargetArgs* target) {
  const Parsed p = Parse(argv, kTargetSpec);
  EXPECT_FALSE(p.status.has_value()) << p.err;
  return ReadTargetArgs(p.line, require_all, target);
}

TEST(TargetArgsTest, ReadsEitherTarget) {
  TargetArgs chess;
  EXPECT_EQ(Target({"--board", "9x6", "--square-mm", "25"}, true, &chess), std::nullopt);
  EXPECT_FALSE(chess.charuco.has_value());
  EXPECT_EQ(chess.board.cols, 9);
  EXPECT_EQ(chess.board.rows, 6);
  EXPECT_EQ(chess.board.square_mm, 25.0);

  TargetArgs charuco;
  EXPECT_EQ(Target({"--target", "charuco", "--squares", "8x6", "--square-mm", "40", "--marker-mm",
                    "30", "--dictionary", "DICT_6X6_250"},
                   true, &charuco),
            std::nullopt);
  ASSERT_TRUE(charuco.charuco.has_value());
  EXPECT_EQ(charuco.charuco->squares_x, 8);
  EXPECT_EQ(charuco.charuco->marker_mm, 30.0);
  EXPECT_EQ(charuco.charuco->dictionary, "DICT_6X6_250");
  // The board is the ChArUco board's corners.
  EXPECT_EQ(charuco.board.cols, 7);
  EXPECT_EQ(charuco.board.rows, 5);
  EXPECT_EQ(charuco.board.square_mm, 40.0);

  // Without require_all the defaults stand in: `calibd target`'s 12x9, 30 mm, 22 mm board.
  TargetArgs defaults;
  EXPECT_EQ(Target({"--target", "charuco"}, false, &defaults), std::nullopt);
  ASSERT_TRUE(defaults.charuco.has_value());
  EXPECT_EQ(defaults.charuco->Describe(), CharucoBoardSpec().Describe());
}

TEST(TargetArgsTest, BadCombinationsNameTheFlag) {
  const std::vector<std::pair<std::vector<std::string>, std::string>> cases = {
      {{"--target", "ChArUco"}, "--target 'ChArUco': must be chessboard or charuco"},
      {{"--board", "11x8", "--square-mm", "30", "--marker-mm", "20"},
       "--marker-mm goes with --target charuco"},
      {{"--target", "charuco", "--board", "11x8"},
       "--board is the chessboard's; a ChArUco board takes --squares XxY"},
      {{"--board", "11x8"}, "missing --square-mm"},
      {{"--target", "charuco", "--squares", "12x9", "--square-mm", "30", "--marker-mm", "22"},
       "missing --dictionary (--target charuco needs --squares, --square-mm, --marker-mm and "
       "--dictionary)"},
      {{"--board", "11x8", "--square-mm", "inf"}, "--square-mm 'inf': must be a number > 0"},
      {{"--target", "charuco", "--squares", "12x9", "--square-mm", "30", "--marker-mm", "-1",
        "--dictionary", "DICT_5X5_1000"},
       "--marker-mm '-1': must be a number > 0"},
      {{"--target", "charuco", "--squares", "2x9", "--square-mm", "30", "--marker-mm", "22",
        "--dictionary", "DICT_5X5_1000"},
       "--squares: squares '2x9' is malformed: expected XxY squares, each in [3, 100]"},
      {{"--target", "charuco", "--squares", "40x40", "--square-mm", "30", "--marker-mm", "22",
        "--dictionary", "DICT_4X4_50"},
       "invalid ChArUco board: board.dictionary = DICT_4X4_50 has 50 markers"},
      {{"--board", "2x8", "--square-mm", "30"}, "--board: board size '2x8' is malformed"},
  };
  for (const auto& [argv, expected] : cases) {
    TargetArgs target;
    const auto error = Target(argv, true, &target);
    ASSERT_TRUE(error.has_value()) << expected;
    EXPECT_EQ(error->rfind(expected, 0), 0u) << *error;
  }
}

}  // namespace
}  // namespace calibd
