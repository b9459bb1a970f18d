// Runs every file of the control protocol's fuzz corpus through the fuzz target's checks
// (tools/fuzz/control_protocol_fuzz.cpp) in the normal test suite, so the corpus, including
// regression inputs for bugs the fuzzer found, is exercised on every CI run without clang.
#define CALIBD_FUZZ_NO_ENTRY_POINT
#include "tools/fuzz/control_protocol_fuzz.cpp"

#include <filesystem>
#include <fstream>
#include <iterator>

#include <gtest/gtest.h>

namespace calibd {
namespace {

namespace fs = std::filesystem;

TEST(ControlProtocolCorpusTest, EveryCorpusFileKeepsTheProtocolsPromises) {
  const fs::path dir = fs::path(CALIBD_SOURCE_DIR) / "tests/fuzz_corpus/control_protocol";
  ASSERT_TRUE(fs::is_directory(dir)) << dir;
  int num_files = 0;
  for (const auto& entry : fs::directory_iterator(dir)) {
    if (!entry.is_regular_file()) continue;
    std::ifstream in(entry.path(), std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    EXPECT_EQ(
        CheckControlProtocolInput(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size()), "")
        << entry.path();
    ++num_files;
  }
  EXPECT_GE(num_files, 12);
}

}  // namespace
}  // namespace calibd
