// calibd's offline subcommands (`calibd run`, the daemon, is daemon/run_command.h). Each takes argv
// after the subcommand name and returns the process exit status, from the table below (each
// command's --help lists the ones it uses).
#pragma once

#include <string>
#include <vector>

#include "runtime/exit_codes.h"

namespace calibd {

int RunCalibrateCommand(const std::vector<std::string>& args);
int RunProbeCommand(const std::vector<std::string>& args);
int RunRecordCommand(const std::vector<std::string>& args);
int RunVerifyCommand(const std::vector<std::string>& args);
int RunReportCommand(const std::vector<std::string>& args);
int RunExportCommand(const std::vector<std::string>& args);
int RunTargetCommand(const std::vector<std::string>& args);

}  // namespace calibd
