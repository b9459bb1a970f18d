// The command line of an offline subcommand (commands/*_command.cpp), read one way for all:
// options that take a value ("--out DIR" or "--out=DIR"), flags ("--quiet"), "--help" / "-h"
// (the usage on stdout, exit 0), and every error in one wording, printed as
//   calibd <command>: <error>
//   <the command's usage>
// with exit status kExitUsage (runtime/exit_codes.h). The errors:
//   unknown option '--colour'          not in the command's lists (a flag given "=VALUE" too)
//   option --out needs a value         the last argument, or "--out=" with nothing after it
//   option --out given twice           unless the command lets the last one win
//   missing --out                      a required option is absent
// A command's own checks of the values (ranges, formats) go through UsageError and Failure
// below, so its messages start the same way.
#pragma once

#include <map>
#include <optional>
#include <string>
#include <vector>

#include "core/board.h"
#include "core/charuco_board.h"
#include "runtime/exit_codes.h"

namespace calibd {

struct CommandLineSpec {
  const char* command = "";             // "report": every message starts "calibd report: "
  const char* usage = "";               // printed after a usage error, and for --help
  std::vector<std::string> with_value;  // "--out", ...
  std::vector<std::string> flags;       // "--quiet", ...
  std::vector<std::string> required;    // among with_value, in the order they are reported
  // false: an option given twice is an error; true: the last one counts.
  bool last_wins = false;
};

// The parsed command line.
class CommandLine {
 public:
  bool Has(const std::string& option) const { return values_.count(option) > 0; }
  // The option's value; empty when absent.
  const std::string& Value(const std::string& option) const;
  // The value, or `fallback` when the option is absent.
  std::string ValueOr(const std::string& option, const std::string& fallback) const;
  bool Flag(const std::string& flag) const { return Has(flag); }
  // Sets (or replaces) an option's value, for aliases resolved by the command.
  void Set(const std::string& option, std::string value) { values_[option] = std::move(value); }

 private:
  friend std::optional<int> ParseCommandLine(const CommandLineSpec&,
                                             const std::vector<std::string>&, CommandLine*);
  std::map<std::string, std::string> values_;  // flags map to ""
};

// Parses `argv` (the arguments after the subcommand's name). Returns nothing when it parsed
// (*line holds the options); otherwise the exit status to return, after printing: the usage
// on stdout for --help / -h (kExitOk), the error and the usage on stderr (kExitUsage).
std::optional<int> ParseCommandLine(const CommandLineSpec& spec,
                                    const std::vector<std::string>& argv, CommandLine* line);

// "calibd <command>: <message>" and the usage on stderr; returns kExitUsage.
int UsageError(const CommandLineSpec& spec, const std::string& message);
// "calibd <command>: <message>" on stderr; returns kExitFailure.
int Failure(const CommandLineSpec& spec, const std::string& message);

// The target a command is about, from the options every board-taking command spells alike:
//   --target chessboard (the default) with --board COLSxROWS (inner corners) --square-mm MM
//   --target charuco with --squares XxY --square-mm MM --marker-mm MM --dictionary NAME
struct TargetArgs {
  std::optional<CharucoBoardSpec> charuco;  // set for --target charuco
  BoardSpec board;  // the chessboard, or the ChArUco board's corners (ChessboardEquivalent)
};
// Reads the target from `line` into *target, which holds the defaults on entry. With
// `require_all`, the options that define the target are required (--board and --square-mm,
// or --squares, --square-mm, --marker-mm and --dictionary). Returns the usage error naming
// the flag: an unknown --target, an option of the other target ("--squares goes with
// --target charuco"), a malformed or missing value, an invalid board (every rule it breaks).
std::optional<std::string> ReadTargetArgs(const CommandLine& line, bool require_all,
                                          TargetArgs* target);

}  // namespace calibd
