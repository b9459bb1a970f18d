// Runs every file of the daemon request fuzz corpus (tests/fuzz_corpus/daemon_request) through
// the fuzz target's checks (tools/fuzz/daemon_request_fuzz.h) in the normal test suite: every
// command in every daemon state (idle, capturing, calibrating, done, failed, verifying),
// hostile frames, and the regression inputs of bugs the fuzzer found, on every CI run
// without clang. One test case per state, so a failure names it.
#include <filesystem>
#include <fstream>
#include <iterator>
#include <set>

#include <gtest/gtest.h>
#include <spdlog/spdlog.h>

#include "tools/fuzz/daemon_request_fuzz.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;

class DaemonRequestCorpusTest : public ::testing::TestWithParam<ServiceState> {
 protected:
  static void SetUpTestSuite() { spdlog::set_level(spdlog::level::off); }
};

TEST_P(DaemonRequestCorpusTest, EveryCorpusFileKeepsTheDaemonsPromises) {
  const fs::path dir = fs::path(CALIBD_SOURCE_DIR) / "tests/fuzz_corpus/daemon_request";
  ASSERT_TRUE(fs::is_directory(dir)) << dir;
  const ServiceState state = GetParam();
  std::set<std::string> commands_seen;
  int num_files = 0;
  for (const auto& entry : fs::directory_iterator(dir)) {
    if (!entry.is_regular_file()) continue;
    std::ifstream in(entry.path(), std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    EXPECT_EQ(fuzz::CheckDaemonRequestInput(reinterpret_cast<const uint8_t*>(bytes.data()),
                                            bytes.size(), &state),
              "")
        << entry.path();
    for (const ControlCommand command : AllControlCommands()) {
      if (bytes.find(std::string("\"") + ControlCommandName(command) + "\"") != std::string::npos) {
        commands_seen.insert(ControlCommandName(command));
      }
    }
    ++num_files;
  }
  EXPECT_GE(num_files, 12);
  // The corpus names every command, so each runs in this state.
  EXPECT_EQ(commands_seen.size(), AllControlCommands().size());
}

INSTANTIATE_TEST_SUITE_P(EveryState, DaemonRequestCorpusTest,
                         ::testing::ValuesIn(fuzz::FuzzStates()),
                         [](const ::testing::TestParamInfo<ServiceState>& info) {
                           return std::string(ServiceStateName(info.param));
                         });

}  // namespace
}  // namespace calibd
