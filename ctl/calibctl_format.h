// calibctl's pure half: command-line parsing, the request each command sends, and the text it
// prints for replies and events. No sockets, no I/O, so all of it is unit-tested
// (tests/ctl/calibctl_test.cpp); ctl/calibctl_main.cpp does the talking.
//
// Everything here formats JSON that comes from a daemon, possibly of another version:
// any field may be missing, null or of the wrong type. The JSON is read once, through the
// protocol's typed codecs (protocol/status.h for the status and the events, protocol/
// replies.h for the replies and the calibration document's fields shown), which leave such a
// field unset; an unset field prints as "-", and nothing throws or aborts.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "protocol/status.h"

namespace calibd::ctl {

// Exit statuses of calibctl.
inline constexpr int kExitOk = 0;
inline constexpr int kExitDaemonError = 1;  // the daemon replied an error (or watch saw failed)
inline constexpr int kExitUsage = 2;        // bad command line
inline constexpr int kExitConnection = 3;   // cannot connect, connection lost, timeout
// `watch --until-done` interrupted (SIGINT/SIGTERM) before the state became done or failed,
// as a shell reports a process killed by SIGINT, so `watch --until-done && save` never saves.
inline constexpr int kExitInterrupted = 130;

// Where calibctl looks when no --socket is given: --camera NAME -> /run/calibd/NAME.sock,
// else $CALIBD_SOCKET, else /run/calibd/cam0.sock.
inline constexpr const char* kDefaultSocket = "/run/calibd/cam0.sock";
inline constexpr double kDefaultTimeoutS = 5.0;

struct CtlOptions {
  std::string socket_path;              // resolved (flag, camera, environment or default)
  bool json = false;                    // --json: raw replies/events, one JSON object per line
  double timeout_s = kDefaultTimeoutS;  // --timeout S: connect and each reply, > 0
  std::string command;                  // the operator's word: status, start, ..., watch
  bool until_done = false;              // watch --until-done
  nlohmann::json request;               // what is sent (for watch: the subscribe request)
  // export / report: written on the client's side from the active calibration.
  std::string format, out, camera_name;
};

enum class ParseOutcome {
  kRun,         // *options is filled in
  kHelp,        // --help: print UsageText() to stdout, exit 0
  kUsageError,  // *error names the problem; print it and the usage hint, exit 2
};

// Parses argv[1..] (`args` excludes the program name). `env_socket` is $CALIBD_SOCKET
// (nullptr or empty when unset). Options may come before or after the command; an option
// taking a value accepts "--opt VALUE" and "--opt=VALUE".
ParseOutcome ParseArgs(const std::vector<std::string>& args, const char* env_socket,
                       CtlOptions* options, std::string* error);
// The --help text.
std::string UsageText();

// "[#########...........]  47%": `width` cells (>= 1), '#' for the done fraction rounded to
// the nearest cell, then the percentage rounded down (100% only when complete). A fraction
// outside [0, 1] is clamped; a non-finite one shows an empty bar and "  -".
std::string ProgressBar(double fraction, int width = 20);
// The same for a JSON value: a number as above, anything else (missing, null, text) as
// non-finite.
std::string ProgressBar(const nlohmann::json& fraction, int width = 20);

// `calibctl status`: a block of "label   value" lines, one section per line (state, camera,
// capture, optimizer, result, active, history). `status` is the status object (the reply
// itself, or its "status" member when it has one).
std::string FormatStatus(const nlohmann::json& status);
// `calibctl result`: method, RMS, verdict and reasons, each intrinsic parameter with its
// standard deviation when the result carries an uncertainty. `result` is the calibration
// document (calibd.calibration/1), the reply's "result" member when it has one, or null ("no
// calibration result yet").
std::string FormatResult(const nlohmann::json& result);
// The human text for a successful reply to `command` (the operator's word) other than status
// and result: one line, e.g. "capture started (state: capturing)".
std::string FormatOkReply(const std::string& command, const nlohmann::json& reply);
// "calibctl: <code>: <message>" for an error reply (without a newline).
std::string FormatErrorReply(const nlohmann::json& reply);

// The object a reply carries for status (reply["status"] when it is an object, else the reply)
// and for result (reply["result"] when present, else the reply without id/ok).
const nlohmann::json& StatusOf(const nlohmann::json& reply);
nlohmann::json ResultOf(const nlohmann::json& reply);

// `calibctl watch`: turns the status and the events into what is written to stdout. On a
// terminal (`tty`) the bar line (capture coverage and optimizer progress) is redrawn in place
// with '\r' and messages (views kept or rejected, state changes, results, drift) are printed
// above it; otherwise every message and every bar update is one line. Pure: the caller writes
// the returned text.
class WatchRenderer {
 public:
  explicit WatchRenderer(bool tty) : tty_(tty) {}

  // The initial status (from a `status` call after subscribing).
  std::string Begin(const nlohmann::json& status);
  // One event; returns the text to write (may be empty).
  std::string OnEvent(const nlohmann::json& event);
  // Ends the output (on a terminal, the newline after the bar line).
  std::string Finish();

  // The daemon's state as last seen ("-" when unknown).
  const std::string& state() const { return state_; }
  // The error of a failed state, when the status said one.
  const std::string& error() const { return error_; }
  // The bar line as it stands, without '\r' or '\n'.
  std::string BarLine() const;

 private:
  void TakeStatus(const protocol::Status& status);
  std::string Message(const std::string& line);
  std::string Redraw();

  bool tty_;
  bool bar_drawn_ = false;
  std::string last_bar_;
  std::string state_ = "-";
  std::string error_;
  // The bar's figures as last seen (unset: shown as "-").
  std::optional<int> kept_, target_;
  std::optional<double> coverage_;
  std::optional<std::string> phase_;
  std::optional<int> iteration_, iterations_;
  std::optional<double> best_fitness_;
};

// `calibctl ui`: the page's address with the token (`token_file_text`: the token file's
// content, as read). Empty with *error when the daemon serves no page or the text holds no
// token.
std::string PageUrl(const protocol::Status& status, const std::string& token_file_text,
                    std::string* error);

}  // namespace calibd::ctl
