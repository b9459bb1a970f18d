// Exit statuses of calibd, the same meaning in every subcommand (the offline commands in
// commands/ and `calibd run` in daemon/). Each command's --help lists the ones it uses.
#pragma once

namespace calibd {

inline constexpr int kExitOk = 0;
// A runtime failure: nothing (or nothing new) was written; the message says why.
inline constexpr int kExitFailure = 1;
// The command line is wrong; the usage text follows the message.
inline constexpr int kExitUsage = 2;
// The command did its work and its verdict is not good; the result is written all the same
// (10-19, so a script tells a verdict from a failure with `case $?`):
//   `calibd verify`: the calibration is degraded (10) or has drifted (11);
inline constexpr int kExitVerifyDegraded = 10;
inline constexpr int kExitVerifyDrifted = 11;
//   `calibd calibrate` and `calibd run --once`: the calibration failed its quality gate
//   (core/quality_gate.h: "verdict": "fail"); it is written as a candidate (and, with
//   --once, not activated). The gate has no "warn": a result passes or fails.
inline constexpr int kExitVerdictFail = 12;
// `calibd run`: the configuration (or a path it names) is refused: kExitConfigError = 78 in
// daemon/config.h (sysexits.h EX_CONFIG), which the systemd unit does not restart.

}  // namespace calibd
