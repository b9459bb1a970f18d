#include "commands/arguments.h"

#include <algorithm>
#include <cstdio>

namespace calibd {
namespace {

bool Contains(const std::vector<std::string>& list, const std::string& item) {
  return std::find(list.begin(), list.end(), item) != list.end();
}

}  // namespace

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
