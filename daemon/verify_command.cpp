// Placeholder while `calibd verify` is built (this session); replaced by the real command.
#include <cstdio>

#include "daemon/commands.h"

namespace calibd {

int RunVerifyCommand(const std::vector<std::string>& args) {
  std::fprintf(stderr, "calibd verify: not built yet\n");
  return 1;
}

}  // namespace calibd
