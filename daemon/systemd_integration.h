// The daemon's glue to systemd (libsystemd's sd-daemon): readiness and status notification,
// the watchdog, and the control socket handed over by socket activation (calibd@.socket).
// See systemd/README.md for the units these functions serve.
//
// Every function is a quiet no-op when the process does not run under systemd (no
// NOTIFY_SOCKET, no WATCHDOG_USEC, no LISTEN_FDS in the environment), so `calibd run` behaves
// the same from a terminal, in tests and as a service. None of them logs: the daemon decides.
//
// Call order in `calibd run` (systemd's Type=notify contract):
//   1. TakeListenSocket(config.control.socket, &error): the inherited listening socket, or -1
//      (not socket-activated: bind the socket yourself), or -1 with `error` set (refuse to
//      start);
//   2. start the control server on it;
//   3. NotifyReady("...") once the socket accepts connections (not when the camera is up: a
//      missing camera is a state, not a start failure);
//   4. NotifyWatchdog() from the main loop every WatchdogInterval() / 2, while it really
//      makes progress; NotifyStatus() on each state change;
//   5. on SIGHUP (`systemctl reload`, the unit's ExecReload=): NotifyReloading() before the
//      configuration is re-read, NotifyReady() when it has been applied (or refused);
//   6. NotifyStopping() as soon as SIGTERM arrives, before the slow shutdown work.
//
// All functions are thread-safe (each notification is one datagram on a fresh socket).
#pragma once

#include <chrono>
#include <optional>
#include <string>

namespace calibd {

// Tells the service manager that start-up is complete: sends "READY=1" and
// "STATUS=<status>" in one datagram to $NOTIFY_SOCKET. Under Type=notify, systemd holds the
// unit in "activating" (and units ordered after it wait) until this arrives. An empty
// `status` sends READY=1 alone. Newlines in `status` are replaced by spaces, so a status
// text can never smuggle in another assignment (e.g. "...\nREADY=1").
void NotifyReady(const std::string& status);

// Sends "STATUS=<status>": the one-line text `systemctl status calibd@cam0` shows, e.g.
// "capturing: 12/20 views kept". Newlines become spaces, as in NotifyReady().
void NotifyStatus(const std::string& status);

// Sends "RELOADING=1" with "MONOTONIC_USEC=<now, CLOCK_MONOTONIC, us>" in one datagram: the
// daemon has begun re-reading its configuration; systemd shows "reloading" until the next
// NotifyReady(). (systemd >= 253 requires MONOTONIC_USEC with RELOADING=1 to match it with
// the reload request; older versions ignore it.)
void NotifyReloading();

// Sends "STOPPING=1": the daemon has begun shutting down (call it when SIGTERM arrives), so
// systemd shows "deactivating" and does not take the exit for a crash in the meantime.
void NotifyStopping();

// Sends "WATCHDOG=1": keeps the unit's WatchdogSec= timer from firing. Call it from the
// loop whose liveness it vouches for, every WatchdogInterval() / 2.
void NotifyWatchdog();

// The watchdog timeout systemd expects pings within (WatchdogSec= of the unit, passed as
// $WATCHDOG_USEC, for this process if $WATCHDOG_PID is set): ping at half of it.
// std::nullopt when the watchdog is off, the variables are absent or malformed, or
// $WATCHDOG_PID names another process.
std::optional<std::chrono::microseconds> WatchdogInterval();

// The listening control socket systemd passed by socket activation ($LISTEN_FDS /
// $LISTEN_PID, file descriptors from SD_LISTEN_FDS_START = 3 on).
//
// Returns the inherited descriptor that is a listening AF_UNIX stream socket bound to
// `socket_path` (compared after lexical normalization: "/run//calibd/./x.sock" matches
// "/run/calibd/x.sock"; symbolic links are not followed), with FD_CLOEXEC set, and clears
// *error. The caller owns it; it must not unlink `socket_path` at shutdown (systemd keeps
// the socket, and that is what lets clients reach the daemon across a restart).
//
// Returns -1 with *error cleared when the process is not socket-activated (no $LISTEN_FDS,
// or $LISTEN_PID names another process): the caller binds `socket_path` itself.
//
// Returns -1 with *error set when descriptors were passed but none fits: the error names
// `socket_path` and what each inherited descriptor is (e.g. "bound to /run/calibd/cam1.sock"),
// so a config whose control.socket differs from the socket unit's ListenStream= is reported
// with both paths. Also when $LISTEN_FDS is malformed. Inherited descriptors that are not
// returned are left open (close-on-exec).
//
// The $LISTEN_* variables are removed from the environment by the call, so descriptors are
// taken at most once and never advertised to a child process.
int TakeListenSocket(const std::string& socket_path, std::string* error);

}  // namespace calibd
