#include "drivers/replay_options.h"

#include <cmath>

namespace calibd {

std::vector<std::string> ReplaySourceOptions::Validate() const {
  std::vector<std::string> errors;
  if (path.empty())
    errors.push_back("replay.path = '': must name a folder of images or a manifest");
  if ((pacing != Pacing::kAsFastAsPossible) && !(fps > 0.0 && std::isfinite(fps))) {
    errors.push_back("replay.fps = " + std::to_string(fps) + ": must be > 0 when paced");
  }
  if (max_file_bytes <= 0) {
    errors.push_back("replay.max_file_bytes = " + std::to_string(max_file_bytes) + ": must be > 0");
  }
  return errors;
}

}  // namespace calibd
