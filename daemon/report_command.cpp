// Placeholder while `calibd report` is built (this session); replaced by the real command.
#include <cstdio>

#include "daemon/commands.h"

namespace calibd {

int RunReportCommand(const std::vector<std::string>& args) {
  std::fprintf(stderr, "calibd report: not built yet\n");
  return 1;
}

}  // namespace calibd
