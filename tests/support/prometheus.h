// Test support for Prometheus expositions: Debian's `promtool` (package prometheus) as the
// linter, and the samples of an exposition by their written name and labels.
#pragma once

#include <unistd.h>

#include <fstream>
#include <map>
#include <sstream>
#include <string>

#include "tests/daemon/daemon_harness.h"

namespace calibd::testing {

inline constexpr char kPromtool[] = "/usr/bin/promtool";

inline bool HavePromtool() { return ::access(kPromtool, X_OK) == 0; }

// `promtool check metrics < DIR/metrics.txt`: its findings, "" when none (it exited 0 and said
// nothing).
inline std::string PromtoolFindings(const std::string& exposition, const std::string& dir) {
  const std::string file = dir + "/metrics.txt";
  std::ofstream(file) << exposition;
  const CommandOutput r = RunShell(std::string(kPromtool) + " check metrics < " + file);
  if (r.exit_code == 0 && r.output.empty()) return "";
  return "exit " + std::to_string(r.exit_code) + ": " + r.output;
}

// The exposition's samples: "name{labels}" as written -> value.
inline std::map<std::string, double> ExpositionSamples(const std::string& text) {
  std::map<std::string, double> samples;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    const size_t space = line.rfind(' ');
    samples[line.substr(0, space)] = std::stod(line.substr(space + 1));
  }
  return samples;
}

}  // namespace calibd::testing
