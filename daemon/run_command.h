// `calibd run`: the daemon for one camera (see ARCHITECTURE.md, "The daemon's threads").
// Takes argv after "run" and returns the process exit status (runtime/exit_codes.h; a refused
// configuration is kExitConfigError, daemon/config.h).
#pragma once

#include <string>
#include <vector>

namespace calibd {

int RunRunCommand(const std::vector<std::string>& args);

}  // namespace calibd
