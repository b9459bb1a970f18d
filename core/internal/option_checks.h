// The one helper every Options::Validate() in core/ (and drivers/) writes its violations with,
// so that each reads "<prefix><field> = <value>: <rule>" (STYLE.md point 5), e.g.
// "calibration.particles = 0: must be in [1, 100000]".
//
//   std::vector<std::string> FooOptions::Validate() const {
//     internal::OptionChecks c("foo.");
//     c.InRange("ratio", ratio, 0, 1, "must be in [0, 1]");
//     c.Require(count >= 1, "count", count, "must be >= 1");
//     c.Nest("foo.", lm.Validate());  // "foo.lm.max_iterations = 0: ..."
//     return c.Take();
//   }
//
// Numbers print as printf's "%g" (what the messages have always shown: 1e-06, 1e+06, nan),
// whole numbers given as integers print in full (RequireInt), and FormatShortest() is the
// shortest text that reads back to the same double (QPSO's messages).
#pragma once

#include <charconv>
#include <cstdio>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace calibd::internal {

// printf "%g": 6 significant digits.
inline std::string FormatG(double value) {
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), "%g", value);
  return buffer;
}

// Shortest text that reads back to the same double ("1.781", "nan", "-inf").
inline std::string FormatShortest(double value) {
  char buffer[64];
  const auto result = std::to_chars(buffer, buffer + sizeof(buffer), value);
  return std::string(buffer, result.ptr);
}

class OptionChecks {
 public:
  // `prefix` starts every line ("capture."); may be empty.
  explicit OptionChecks(std::string prefix) : prefix_(std::move(prefix)) {}

  // "<prefix><field> = <value_text>: <rule>".
  void Fail(std::string_view field, std::string_view value_text, std::string_view rule) {
    std::string line = prefix_;
    line.append(field).append(" = ").append(value_text).append(": ").append(rule);
    lines_.push_back(std::move(line));
  }
  // Fail() unless `ok`, with the value as "%g".
  void Require(bool ok, std::string_view field, double value, std::string_view rule) {
    if (!ok) Fail(field, FormatG(value), rule);
  }
  // Fail() unless `ok`, with the value in full.
  void RequireInt(bool ok, std::string_view field, long long value, std::string_view rule) {
    if (!ok) Fail(field, std::to_string(value), rule);
  }
  // Require() that lo <= value <= hi (NaN fails); open bounds are written as lo/hi a hair
  // inside, the rule text says what the operator reads.
  void InRange(std::string_view field, double value, double lo, double hi, std::string_view rule) {
    Require(value >= lo && value <= hi, field, value, rule);
  }
  // A line that does not follow the "field = value" shape, taken as is (no prefix).
  void Add(std::string line) { lines_.push_back(std::move(line)); }
  // A nested struct's Validate() lines, each under `prefix` ("calibration.").
  void Nest(std::string_view prefix, const std::vector<std::string>& nested) {
    for (const std::string& line : nested) lines_.push_back(std::string(prefix) + line);
  }

  bool empty() const { return lines_.empty(); }
  std::vector<std::string> Take() { return std::move(lines_); }

 private:
  std::string prefix_;
  std::vector<std::string> lines_;
};

}  // namespace calibd::internal
