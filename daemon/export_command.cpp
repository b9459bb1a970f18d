// Placeholder while `calibd export` is built (this session); replaced by the real command.
#include <cstdio>

#include "daemon/commands.h"

namespace calibd {

int RunExportCommand(const std::vector<std::string>& args) {
  std::fprintf(stderr, "calibd export: not built yet\n");
  return 1;
}

}  // namespace calibd
