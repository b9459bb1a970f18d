// Test data made once per build and shared by every test case and every process that asks for
// it under the same key. CTest runs each discovered test case as its own process, so data a
// suite rendered in SetUpTestSuite was rendered again for every case; through this cache it is
// rendered by the first case that needs it and read by the others.
//
//   const std::filesystem::path views = CachedTestData("calibrate_cli_views_n5_seed7",
//       [](const std::filesystem::path& dir) { ...write the images into dir... });
//
// The data lives in <build>/test_data/<key>-<stamp>/, where <stamp> is the size and
// modification time of the running test executable (and of any `inputs`): a rebuilt executable (its
// renderer or its parameters changed) never reads data an older build made. The first caller makes
// it in a temporary folder under an exclusive lock (flock) and renames it into place, so a
// concurrent caller waits and then reads complete data, and an interrupted make leaves nothing that
// looks complete. A fatal failure (ASSERT) inside `make` keeps nothing and returns an empty path.
// Callers only read the folder; a test that changes files copies them first.
#pragma once

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cctype>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <string>
#include <system_error>
#include <vector>

#include <gtest/gtest.h>

namespace calibd::testing {

// Aborts the test process with a message (test set-up that cannot work is a broken build).
[[noreturn]] inline void TestDataCacheFail(const std::string& what) {
  std::fprintf(stderr, "test data cache: %s\n", what.c_str());
  std::abort();
}

// `inputs`: other programs the data is made with (e.g. the calibd binary, when `make` runs
// `calibd calibrate`); their size and modification time enter the stamp too.
inline std::filesystem::path CachedTestData(
    const std::string& key, const std::function<void(const std::filesystem::path& dir)>& make,
    const std::vector<std::filesystem::path>& inputs = {}) {
  namespace fs = std::filesystem;
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (ec) TestDataCacheFail("cannot resolve /proc/self/exe: " + ec.message());
  std::string name = key;
  std::vector<fs::path> stamped = {exe};
  stamped.insert(stamped.end(), inputs.begin(), inputs.end());
  for (const fs::path& file : stamped) {
    const auto size = fs::file_size(file, ec);
    if (ec) TestDataCacheFail("cannot stat " + file.string() + ": " + ec.message());
    const auto mtime = fs::last_write_time(file, ec).time_since_epoch().count();
    name += "-" + std::to_string(size) + "-" + std::to_string(mtime);
  }
  const fs::path root = fs::path(CALIBD_BINARY_DIR) / "test_data";
  fs::create_directories(root, ec);
  if (ec) TestDataCacheFail("cannot create " + root.string() + ": " + ec.message());
  const fs::path dir = root / name;

  const std::string lock_path = (root / (key + ".lock")).string();
  const int lock = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock < 0) TestDataCacheFail("cannot open " + lock_path);
  while (::flock(lock, LOCK_EX) != 0) {
  }
  if (!fs::is_directory(dir)) {
    // Older builds' data for this key, and a temporary folder a killed make left behind.
    for (const auto& entry : fs::directory_iterator(root, ec)) {
      const std::string other = entry.path().filename().string();
      const bool same_key = other.size() > key.size() + 1 && other.rfind(key + "-", 0) == 0 &&
                            std::isdigit(static_cast<unsigned char>(other[key.size() + 1]));
      if (same_key && entry.is_directory()) fs::remove_all(entry.path(), ec);
    }
    const fs::path temporary = root / (name + ".tmp");
    fs::create_directories(temporary, ec);
    if (ec) TestDataCacheFail("cannot create " + temporary.string() + ": " + ec.message());
    make(temporary);
    if (::testing::Test::HasFatalFailure()) {  // an ASSERT in make: nothing is kept
      fs::remove_all(temporary, ec);
      ::flock(lock, LOCK_UN);
      ::close(lock);
      return {};
    }
    fs::rename(temporary, dir, ec);
    if (ec) TestDataCacheFail("cannot rename into " + dir.string() + ": " + ec.message());
  }
  ::flock(lock, LOCK_UN);
  ::close(lock);
  return dir;
}

}  // namespace calibd::testing
