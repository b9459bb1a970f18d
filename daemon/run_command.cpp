// Placeholder while `calibd run` is built (this session); replaced by the real command.
#include <cstdio>

#include "daemon/commands.h"

namespace calibd {

int RunRunCommand(const std::vector<std::string>& args) {
  std::fprintf(stderr, "calibd run: not built yet\n");
  return 1;
}

}  // namespace calibd
