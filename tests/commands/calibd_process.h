// Test support: runs the real `calibd` binary of this build and captures what a user sees.
#pragma once

#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <string>

namespace calibd::testing {

struct CommandRun {
  int status = -1;     // exit status, -1 when the process did not exit normally
  std::string output;  // stdout and stderr, interleaved
};

// Runs `calibd <args>` (args are passed to the shell as written).
inline CommandRun RunCalibd(const std::string& args) {
  const std::string cmd = std::string(CALIBD_BINARY_DIR) + "/bin/calibd " + args + " 2>&1";
  CommandRun r;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (p == nullptr) return r;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) r.output.append(buf.data(), n);
  const int status = ::pclose(p);
  r.status = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

}  // namespace calibd::testing
