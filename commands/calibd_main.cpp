// calibd: the calibration daemon and its offline batch commands.
#include <cstdio>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "commands/commands.h"
#include "daemon/run_command.h"

namespace {

struct Subcommand {
  std::function<int(const std::vector<std::string>&)> run;
  const char* help;
};

const std::map<std::string, Subcommand>& Subcommands() {
  static const std::map<std::string, Subcommand> commands = {
      {"calibrate",
       {calibd::RunCalibrateCommand, "calibrate a camera offline from a folder of images"}},
      {"probe", {calibd::RunProbeCommand, "show a GigE Vision camera's identity and settings"}},
      {"record", {calibd::RunRecordCommand, "record frames from a camera as PNGs + manifest"}},
      {"run", {calibd::RunRunCommand, "run the daemon for one camera (--config FILE)"}},
      {"verify",
       {calibd::RunVerifyCommand, "check a calibration against fresh views of the board"}},
      {"report", {calibd::RunReportCommand, "draw a calibration's pictures and an HTML page"}},
      {"export", {calibd::RunExportCommand, "write a calibration as OpenCV, ROS or mrcal"}},
      {"target",
       {calibd::RunTargetCommand,
        "write a printable chessboard or ChArUco target (SVG, PDF, PNG)"}},
  };
  return commands;
}

void PrintUsage(FILE* out) {
  std::fprintf(out, "usage: calibd <command> [options]\n\ncommands:\n");
  for (const auto& [name, command] : Subcommands()) {
    std::fprintf(out, "  %-10s %s\n", name.c_str(), command.help);
  }
  std::fprintf(out, "\n'calibd <command> --help' describes a command's options.\n");
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    PrintUsage(stderr);
    return 2;
  }
  const std::string name = argv[1];
  if (name == "--help" || name == "-h" || name == "help") {
    PrintUsage(stdout);
    return 0;
  }
  const auto it = Subcommands().find(name);
  if (it == Subcommands().end()) {
    std::fprintf(stderr, "calibd: unknown command '%s'\n", name.c_str());
    PrintUsage(stderr);
    return 2;
  }
  return it->second.run(std::vector<std::string>(argv + 2, argv + argc));
}
