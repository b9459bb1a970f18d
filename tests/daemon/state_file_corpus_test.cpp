// Runs every file of the state-file fuzz corpus through the fuzz target's checks
// (tools/fuzz/state_file_fuzz.cpp) in the normal test suite, so the corpus (every wrong-type
// example of issue 12 among it, and regression inputs for bugs the fuzzer finds) is exercised
// on every CI run without clang.
#define CALIBD_FUZZ_NO_ENTRY_POINT
#include "tools/fuzz/state_file_fuzz.cpp"

#include <filesystem>
#include <fstream>
#include <iterator>
#include <set>

#include <gtest/gtest.h>

namespace calibd {
namespace {

namespace fs = std::filesystem;

TEST(StateFileCorpusTest, EveryCorpusFileKeepsTheStoresPromises) {
  const fs::path dir = fs::path(CALIBD_SOURCE_DIR) / "tests/fuzz_corpus/state_file";
  ASSERT_TRUE(fs::is_directory(dir)) << dir;
  int num_files = 0;
  std::set<char> kinds;
  for (const auto& entry : fs::directory_iterator(dir)) {
    if (!entry.is_regular_file()) continue;
    std::ifstream in(entry.path(), std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    EXPECT_EQ(state_file_fuzz::CheckStateFileInput(reinterpret_cast<const uint8_t*>(bytes.data()),
                                                   bytes.size()),
              "")
        << entry.path();
    if (!bytes.empty()) kinds.insert(bytes[0]);
    ++num_files;
  }
  EXPECT_GE(num_files, 20);
  EXPECT_EQ(kinds, (std::set<char>{'s', 'c', 'a', 't', 'i'}));  // every kind has seeds
}

}  // namespace
}  // namespace calibd
