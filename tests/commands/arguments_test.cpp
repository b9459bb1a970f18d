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

}  // namespace
}  // namespace calibd
