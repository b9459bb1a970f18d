// calibd's subcommands. Each takes argv after the subcommand name and returns the process
// exit status (0 success, 1 runtime failure, 2 usage error, 78 configuration error).
#pragma once

#include <string>
#include <vector>

namespace calibd {

int RunCalibrateCommand(const std::vector<std::string>& args);
int RunProbeCommand(const std::vector<std::string>& args);
int RunRecordCommand(const std::vector<std::string>& args);
int RunRunCommand(const std::vector<std::string>& args);
int RunVerifyCommand(const std::vector<std::string>& args);
int RunReportCommand(const std::vector<std::string>& args);
int RunExportCommand(const std::vector<std::string>& args);

}  // namespace calibd
