#!/usr/bin/env python3
"""Four cameras on one line PC (issue 15): N fake GigE Vision cameras (bench/fake_camera_main.cpp,
Aravis's fake camera serving the bundled replay_data/manta_seed15 stream byte for byte,
1624x1234 Mono8) on loopback addresses 127.0.0.2.., and one `calibd run` per camera (its own
state dir, socket and config, camera source aravis at 30 fps), all capturing at once. Over
equal windows, after the captures stopped keeping views, it reads per daemon: CPU (utime+stime
from /proc, % of one core), the frame rate from status, frames processed (status
camera.frames: the frames the daemon took from the camera) against 30 fps x the window and
against what its camera sent, camera.skipped (processing lagged) and camera.incomplete
(packets lost), and the per-frame latency from status.camera.latency (p50_ms, p99_ms, max_ms; "n/a" when the daemon
does not report it). The fake cameras' CPU (the test rig, which a real line PC does not pay)
is printed apart, and the machine's total, and the rest ("others": other processes, and the
kernel's interrupt and softirq time no process is charged with; this machine is shared: a
compiler running makes the figures worse).

1 camera and N cameras are run in turn in one run (1, N, 1, N, ... for --rounds), so their
figures are comparable; --socket and --rmem-max repeat that for each receive path (the normal
UDP socket, Aravis's packet socket: needs root or CAP_NET_RAW) and each net.core.rmem_max.

    bench/four_cameras_bench.py BUILD_DIR [--cameras 4] [--window S] [--windows K]
        [--warmup S] [--rounds R] [--socket udp|packet|both] [--rmem-max B[,B...]]
        [--packet-size BYTES] [--queue-depth N] [--pin] [--keep]

Needs root: the loopback aliases 127.0.0.2.. (Aravis's fake camera looks its interface up by
address, so each address must be configured on lo: `ip addr add 127.0.0.2/8 dev lo`; the
bench adds the missing ones and removes those it added), and --rmem-max writes
/proc/sys/net/core/rmem_max (restored at exit). Prints one line per daemon and window, then a
summary table per configuration (medians over the windows); exit 0. Before the windows, one
line per daemon gives the capture phase: from start_capture to the last poll (every 0.5 s)
that saw a view kept, the same figures while new poses were still being kept (PNG writes and
intermediate calibrations included).
"""
import argparse
import json
import os
import select
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time

from benchlib import SOURCE, cpu_seconds
FPS = 30.0
RMEM_MAX = "/proc/sys/net/core/rmem_max"


def thread_cpu_seconds(pid):
    """CPU seconds by thread name (threads of one name summed)."""
    by_name = {}
    task = "/proc/%d/task" % pid
    for tid in os.listdir(task):
        try:
            with open("%s/%s/comm" % (task, tid)) as f:
                name = f.read().strip()
            with open("%s/%s/stat" % (task, tid)) as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the thread ended meanwhile
        by_name[name] = by_name.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / \
            os.sysconf("SC_CLK_TCK")
    return by_name


def machine_busy_seconds():
    """CPU seconds all cores spent busy, from /proc/stat: user, nice, system, irq, softirq
    (not idle, I/O wait, nor steal: time the hypervisor gave another machine)."""
    with open("/proc/stat") as f:
        user, nice, system, _idle, _iowait, irq, softirq = \
            [int(v) for v in f.readline().split()[1:8]]
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")


class Control:
    """One connection to a daemon's control socket (protocol/control_protocol.h): a greeting
    line, then one JSON request per line and one reply per line, in order."""

    def __init__(self, path, timeout_s=30.0):
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                self.sock.connect(path)
                break
            except OSError:
                self.sock.close()
                if time.monotonic() > deadline:
                    raise RuntimeError("no daemon answers on %s after %.0f s" % (path, timeout_s))
                time.sleep(0.1)
        self.sock.settimeout(10.0)
        self.buffer = b""
        self.next_id = 1
        hello = self.read_line()
        if hello.get("event") != "hello":
            raise RuntimeError("%s: expected the greeting, got %s" % (path, hello))

    def read_line(self):
        while b"\n" not in self.buffer:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise RuntimeError("the daemon closed the control connection")
            self.buffer += chunk
        line, self.buffer = self.buffer.split(b"\n", 1)
        return json.loads(line)

    def call(self, cmd):
        request_id = self.next_id
        self.next_id += 1
        self.sock.sendall((json.dumps({"id": request_id, "cmd": cmd}) + "\n").encode())
        while True:
            reply = self.read_line()
            if reply.get("id") == request_id:
                return reply

    def status(self):
        reply = self.call("status")
        if not reply.get("ok"):
            raise RuntimeError("status failed: %s" % reply)
        return reply

    def close(self):
        self.sock.close()


def loopback_addresses():
    out = subprocess.run(["ip", "-o", "-4", "addr", "show", "dev", "lo"], capture_output=True,
                         text=True, check=True).stdout
    return {line.split()[3].split("/")[0] for line in out.splitlines()}


class Rig:
    """What the bench changed on the host, undone at exit: loopback aliases, rmem_max."""

    def __init__(self):
        self.added = []
        self.rmem_original = None

    def ensure_addresses(self, addresses):
        present = loopback_addresses()
        for address in addresses:
            if address not in present:
                subprocess.run(["ip", "addr", "add", address + "/8", "dev", "lo"], check=True)
                self.added.append(address)

    def set_rmem_max(self, value):
        with open(RMEM_MAX) as f:
            current = int(f.read())
        if self.rmem_original is None:
            self.rmem_original = current
        with open(RMEM_MAX, "w") as f:
            f.write(str(value))

    def restore(self):
        for address in self.added:
            subprocess.run(["ip", "addr", "del", address + "/8", "dev", "lo"])
        if self.rmem_original is not None:
            with open(RMEM_MAX, "w") as f:
                f.write(str(self.rmem_original))


def start_fake_camera(build, address, serial, log_path):
    camera = subprocess.Popen(
        [os.path.join(build, "bench", "calibd_fake_camera"), "--address", address, "--serial",
         serial], stdout=subprocess.PIPE, stderr=open(log_path, "w"), text=True)
    # "ready ..." once it listens; it first waits for the address's lock (another user's fake
    # camera on that address, or a test suite's on 127.0.0.1: see drivers/fake_gige_camera.h).
    ready, _, _ = select.select([camera.stdout], [], [], 120.0)
    line = camera.stdout.readline() if ready else ""
    if not line.startswith("ready"):
        camera.kill()
        raise RuntimeError("fake camera on %s did not start (%s); its log: %s" %
                           (address, line.strip() or "no answer in 120 s",
                            open(log_path).read().strip()))
    return camera


def daemon_config(work, index, address, a, packet_socket):
    config = {
        "camera": {"source": "aravis", "id": address, "width": 1624, "height": 1234,
                   "pixel_format": "Mono8", "fps": FPS, "trigger": "free-run",
                   "packet_size_bytes": a.packet_size, "socket_buffer_bytes": 16777216,
                   "use_packet_socket": packet_socket, "frame_timeout_s": 2.0},
        "board": {"cols": 11, "rows": 8, "square_mm": 30},
        "capture": {},
        "calibration": {"method": "hybrid"},
        "control": {"socket": "%s/cam%d.sock" % (work, index)},
        "state_dir": "%s/cam%d-state" % (work, index),
        "log": {"level": "warn"},
    }
    if a.queue_depth > 0:
        config["camera"]["queue_depth"] = a.queue_depth
    return config


def frames_sent(camera):
    """Frames the fake camera filled since it started (it answers SIGUSR1 with a line)."""
    camera.send_signal(signal.SIGUSR1)
    ready, _, _ = select.select([camera.stdout], [], [], 5.0)
    line = camera.stdout.readline() if ready else ""
    if not line.startswith("filled "):
        raise RuntimeError("fake camera %d: expected 'filled N', got %r" % (camera.pid, line))
    return int(line.split()[1])


def snapshot(daemons, cameras):
    return {
        "sent": [frames_sent(c) for c in cameras],
        "t": time.monotonic(),
        "busy": machine_busy_seconds(),
        "status": [d["control"].status() for d in daemons],
        "cpu": [cpu_seconds(d["process"].pid) for d in daemons],
        "threads": [thread_cpu_seconds(d["process"].pid) for d in daemons],
        "camera_cpu": [cpu_seconds(c.pid) for c in cameras],
    }


def fmt_latency(camera_status):
    latency = camera_status.get("latency")
    if not isinstance(latency, dict):
        return "n/a"
    parts = []
    for key in ("p50_ms", "p99_ms", "max_ms"):
        value = latency.get(key)
        parts.append("%.1f" % value if isinstance(value, (int, float)) else "n/a")
    return "/".join(parts)


def run_phase(a, rig, n, packet_socket, label):
    """Starts n cameras and n daemons, warms up, measures a.windows windows; returns them."""
    addresses = ["127.0.0.%d" % (2 + i) for i in range(n)]
    rig.ensure_addresses(addresses)
    work = tempfile.mkdtemp(prefix="calibd-fourcam-")
    cameras, daemons = [], []
    calibd = os.path.join(a.build, "bin", "calibd")
    try:
        for i, address in enumerate(addresses):
            cameras.append(start_fake_camera(a.build, address, "CALIBD-BENCH-%d" % (i + 1),
                                             "%s/fake%d.log" % (work, i + 1)))
        for i, address in enumerate(addresses):
            config_path = "%s/cam%d.json" % (work, i + 1)
            config = daemon_config(work, i + 1, address, a, packet_socket)
            with open(config_path, "w") as f:
                json.dump(config, f, indent=1)
            log = "%s/cam%d.log" % (work, i + 1)
            # --pin: daemon i on CPU i mod cores, as CPUAffinity= in calibd@<camera>.service
            # would; set before exec so every thread the daemon starts inherits it.
            cpu = i % os.cpu_count()
            pin = (lambda c=cpu: os.sched_setaffinity(0, {c})) if a.pin else None
            process = subprocess.Popen([calibd, "run", "--config", config_path],
                                       stdout=subprocess.DEVNULL, stderr=open(log, "w"),
                                       preexec_fn=pin)
            daemons.append({"process": process, "log": log, "address": address,
                            "socket": config["control"]["socket"]})
        for d in daemons:
            d["control"] = Control(d["socket"])
        # Streaming before the capture starts: a capture's first frames would otherwise be
        # the camera's connection and configuration.
        deadline = time.monotonic() + 60.0
        for d in daemons:
            while not d["control"].status()["camera"].get("connected"):
                if d["process"].poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("daemon for %s never streamed; status camera: %s; log: %s"
                                       % (d["address"], d["control"].status()["camera"],
                                          open(d["log"]).read()[-2000:]))
                time.sleep(0.2)
        capture_start = snapshot(daemons, cameras)
        for d in daemons:
            reply = d["control"].call("start_capture")
            if not reply.get("ok"):
                raise RuntimeError("start_capture on %s: %s" % (d["address"], reply))
        # Until no capture keeps views any more (a kept view writes a PNG and starts an
        # intermediate calibration: bursts that would fall into one window or another): then
        # every frame is detected and scheduled, the steady load of a capture.
        kept = [-1] * n
        since = time.monotonic()
        last_keep = capture_start
        give_up = since + a.max_warmup
        while time.monotonic() - since < a.warmup and time.monotonic() < give_up:
            now_kept = [d["control"].status()["capture"]["kept"] for d in daemons]
            if now_kept != kept:
                kept, since = now_kept, time.monotonic()
                last_keep = snapshot(daemons, cameras)
            time.sleep(0.5)
        steady = time.monotonic() - since >= a.warmup
        print("%s: capture %s: views kept %s" % (
            label, "steady (none kept for %.0f s)" % a.warmup if steady else
            "NOT steady after %.0f s (still keeping views)" % a.max_warmup, kept), flush=True)

        def rows_between(s0, s1):
            dt = s1["t"] - s0["t"]
            rows = []
            for i, d in enumerate(daemons):
                c0, c1 = s0["status"][i]["camera"], s1["status"][i]["camera"]
                threads = {k: 100.0 * (v - s0["threads"][i].get(k, 0.0)) / dt
                           for k, v in s1["threads"][i].items()}
                row = {
                    "camera": "cam%d %s" % (i + 1, d["address"]),
                    "cpu": 100.0 * (s1["cpu"][i] - s0["cpu"][i]) / dt,
                    "fps": c1.get("fps", 0.0),
                    "frames": c1["frames"] - c0["frames"],
                    "expected": FPS * dt,
                    "sent": s1["sent"][i] - s0["sent"][i],
                    "skipped": c1["skipped"] - c0["skipped"],
                    "incomplete": c1["incomplete"] - c0["incomplete"],
                    "latency": fmt_latency(c1),
                    "threads": threads,
                }
                rows.append(row)
            return dt, rows

        # The capture itself, from start_capture to the last poll that saw a view kept (each
        # keep a PNG write and an intermediate calibration on the assess worker): the cost
        # while new poses come, against the steady windows below, where every pose is known.
        s1 = last_keep
        dt, rows = rows_between(capture_start, s1) if s1 is not capture_start else (0.0, [])
        for row in rows:
            print("%s capture phase (%.1f s from start_capture to the last keep): %s cpu %5.1f%% of one core, "
                  "frames processed %4d of %.0f (camera sent %d), skipped %d, incomplete %d, "
                  "threads %s" % (
                      label, dt, row["camera"], row["cpu"], row["frames"], row["expected"],
                      row["sent"], row["skipped"], row["incomplete"],
                      ", ".join("%s %.1f" % (k, v) for k, v in sorted(
                          row["threads"].items(), key=lambda kv: -kv[1]) if v >= 0.05)),
                  flush=True)
        if dt > 0:
            machine = 100.0 * (s1["busy"] - capture_start["busy"]) / dt
            print("%s capture phase: machine %.1f%% of %d%%, views kept %s" % (
                label, machine, 100 * os.cpu_count(),
                [st["capture"]["kept"] for st in s1["status"]]), flush=True)

        windows = []
        for w in range(a.windows):
            s0 = snapshot(daemons, cameras)
            time.sleep(a.window)
            s1 = snapshot(daemons, cameras)
            dt, rows = rows_between(s0, s1)
            for row in rows:
                print("%s window %d: %s cpu %5.1f%% of one core, fps %5.2f, frames processed %4d of %.0f "
                      "(camera sent %d), skipped %d, incomplete %d, latency p50/p99/max ms %s" % (
                          label, w + 1, row["camera"], row["cpu"], row["fps"], row["frames"],
                          row["expected"], row["sent"], row["skipped"], row["incomplete"],
                          row["latency"]), flush=True)
            daemon_total = sum(r["cpu"] for r in rows)
            fakes = 100.0 * sum(c1 - c0 for c0, c1 in zip(s0["camera_cpu"], s1["camera_cpu"])) / dt
            machine = 100.0 * (s1["busy"] - s0["busy"]) / dt
            others = max(0.0, machine - daemon_total - fakes)
            print("%s window %d: daemons %.1f%%, fake cameras %.1f%%, machine %.1f%% of %d%% "
                  "(others %.1f%%), load average %s" % (
                      label, w + 1, daemon_total, fakes, machine, 100 * os.cpu_count(), others,
                      open("/proc/loadavg").read().split()[0]), flush=True)
            windows.append({"rows": rows, "daemons": daemon_total, "fakes": fakes,
                            "machine": machine, "others": others})
        return windows
    finally:
        for d in daemons:
            if "control" in d:
                d["control"].close()
            d["process"].send_signal(signal.SIGTERM)
        for d in daemons:
            try:
                d["process"].wait(timeout=30)
            except subprocess.TimeoutExpired:
                d["process"].kill()
        for c in cameras:
            c.send_signal(signal.SIGTERM)
        for c in cameras:
            try:
                c.wait(timeout=30)
            except subprocess.TimeoutExpired:
                c.kill()
        if a.keep:
            print("kept %s" % work)
        else:
            shutil.rmtree(work, ignore_errors=True)


def summarize(label, phases):
    """Per camera, medians over all windows of all rounds of one configuration."""
    windows = [w for phase in phases for w in phase]
    n = len(windows[0]["rows"])
    print("\n%s (%d windows; CPU: median (range) over the windows; status fps: median of the "
          "daemon's own rate at the windows' ends; counts: all windows together)"
          % (label, len(windows)))
    print("| camera | CPU, % of one core | frames/s processed (status fps) "
          "| frames processed / at 30 fps (camera sent) | skipped | incomplete "
          "| latency p50/p99/max ms |")
    print("|---|---|---|---|---|---|---|")
    for i in range(n):
        rows = [w["rows"][i] for w in windows]
        cpu = [r["cpu"] for r in rows]
        print("| %s | %.1f (%.1f-%.1f) | %.1f (%.2f) | %d / %.0f (%d) | %d | %d | %s |" % (
            rows[0]["camera"], statistics.median(cpu), min(cpu), max(cpu),
            FPS * sum(r["frames"] for r in rows) / sum(r["expected"] for r in rows),
            statistics.median(r["fps"] for r in rows), sum(r["frames"] for r in rows),
            sum(r["expected"] for r in rows), sum(r["sent"] for r in rows),
            sum(r["skipped"] for r in rows),
            sum(r["incomplete"] for r in rows), rows[-1]["latency"]))
    threads = {}
    for w in windows:
        for r in w["rows"]:
            for name, value in r["threads"].items():
                threads.setdefault(name, []).append(value)
    top = sorted(((statistics.median(v), k) for k, v in threads.items()), reverse=True)[:5]
    print("daemon threads (median per daemon, %% of one core): %s" %
          ", ".join("%s %.1f" % (k, v) for v, k in top if v >= 0.05))
    print("daemons together %.1f%%, fake cameras %.1f%%, machine %.1f%% of %d%%, others %.1f%% "
          "(medians)" % (statistics.median(w["daemons"] for w in windows),
                         statistics.median(w["fakes"] for w in windows),
                         statistics.median(w["machine"] for w in windows), 100 * os.cpu_count(),
                         statistics.median(w["others"] for w in windows)), flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("build")
    ap.add_argument("--cameras", type=int, default=4, help="cameras of the large phase (1..250)")
    # A multiple of the recording's loop (120 frames, 4 s): every window sees the same frames.
    ap.add_argument("--window", type=float, default=8.0, help="seconds per window")
    ap.add_argument("--windows", type=int, default=2, help="windows per phase")
    ap.add_argument("--rounds", type=int, default=1, help="1-camera and N-camera phases each")
    ap.add_argument("--warmup", type=float, default=10.0,
                    help="seconds without a view kept before measuring")
    ap.add_argument("--max-warmup", type=float, default=90.0)
    ap.add_argument("--socket", choices=["udp", "packet", "both"], default="udp",
                    help="the receive path: UDP socket, Aravis's packet socket (root), or both")
    ap.add_argument("--rmem-max", default="",
                    help="comma-separated net.core.rmem_max values to run with (default: as is)")
    ap.add_argument("--packet-size", type=int, default=1500,
                    help="GVSP packet size, bytes (config/manta_g201.json: 1500; jumbo: 8228)")
    ap.add_argument("--queue-depth", type=int, default=0,
                    help="camera.queue_depth: frames waiting for the processing before the "
                         "oldest is skipped (0, the default: the daemon's default, 4)")
    ap.add_argument("--pin", action="store_true",
                    help="pin daemon i to CPU i mod cores (as the unit's CPUAffinity=)")
    ap.add_argument("--keep", action="store_true", help="keep the daemons' folders and logs")
    a = ap.parse_args()
    if not 1 <= a.cameras <= 250:
        sys.exit("--cameras = %d: must be in 1..250 (127.0.0.2..)" % a.cameras)
    for binary in ("bin/calibd", "bench/calibd_fake_camera"):
        if not os.access(os.path.join(a.build, binary), os.X_OK):
            sys.exit("%s/%s: missing; build the targets calibd and calibd_fake_camera"
                     % (a.build, binary))
    if os.geteuid() != 0:
        sys.exit("needs root: loopback aliases (ip addr add), rmem_max, the packet socket")
    sockets = {"udp": [False], "packet": [True], "both": [False, True]}[a.socket]
    rmems = [int(v) for v in a.rmem_max.split(",") if v] or [None]
    counts = [1, a.cameras] if a.cameras > 1 else [1]
    def stop(signum, _frame):
        # Through the finally clauses: the daemons, cameras, aliases and rmem_max are undone.
        raise SystemExit("stopped by signal %d" % signum)
    # Also SIGINT, which a shell ignores in a background job.
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    rig = Rig()
    results = []
    try:
        with open(RMEM_MAX) as f:
            print("net.core.rmem_max at start %s, packet size %d bytes, %d cores, window %.0f s, daemons %s"
                  % (f.read().strip(), a.packet_size, os.cpu_count(), a.window,
                     "pinned to CPU i mod %d" % os.cpu_count() if a.pin else "not pinned"),
                  flush=True)
        for rmem in rmems:
            if rmem is not None:
                rig.set_rmem_max(rmem)
            for packet_socket in sockets:
                phases = {n: [] for n in counts}

                def label(n):
                    return "%d camera%s, %s socket, rmem_max %s" % (
                        n, "" if n == 1 else "s", "packet" if packet_socket else "UDP",
                        open(RMEM_MAX).read().strip())
                for _ in range(a.rounds):
                    for n in counts:
                        phases[n].append(run_phase(a, rig, n, packet_socket, label(n)))
                results += [(label(n), phases[n]) for n in counts]
        print("\n## Summary")
        for label, phases in results:
            summarize(label, phases)
    finally:
        rig.restore()


if __name__ == "__main__":
    main()
