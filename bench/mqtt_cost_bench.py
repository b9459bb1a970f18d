#!/usr/bin/env python3
"""What MQTT costs the capture (issue 15), and whether a broker that never reads slows it:
three `calibd run` daemons capture the bundled replay stream (1624x1234 at 30 fps) at once,
one without MQTT, one publishing to a real Mosquitto broker on loopback (status every second),
one connected to a "broker" that accepts, answers CONNACK and never reads again. Side by side
in the same windows, so the machine's noise falls on all three alike. Per daemon and window:
CPU (% of one core, from /proc), frames received and skipped (processing lagged), and the
per-frame processing time when the status reports it (camera.latency).

    bench/mqtt_cost_bench.py BUILD_DIR [--rounds N] [--window S] [--warmup S]

Prints one line per daemon and window, then the medians; exit 0.
"""
import argparse
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import tempfile
import threading
import time

from benchlib import SOURCE, cpu_seconds


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class StalledBroker:
    """Accepts, reads the CONNECT, answers CONNACK, then never reads (small receive buffer)."""

    def __init__(self):
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.port = self.sock.getsockname()[1]
        self.clients = []
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self):
        while True:
            c, _ = self.sock.accept()
            c.recv(1024)
            c.sendall(bytes([0x20, 0x02, 0x00, 0x00]))
            self.clients.append(c)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("build")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--window", type=float, default=8.0)
    # Long enough for the stalled client to reach its bound (32 statuses, one a second).
    ap.add_argument("--warmup", type=float, default=40.0)
    a = ap.parse_args()
    calibd = os.path.join(a.build, "bin", "calibd")
    calibctl = os.path.join(a.build, "bin", "calibctl")
    work = tempfile.mkdtemp(prefix="calibd-mqtt-bench-")

    broker_port = free_port()
    with open(work + "/mosquitto.conf", "w") as f:
        f.write("listener %d 127.0.0.1\nallow_anonymous true\npersistence false\n" % broker_port)
        if os.geteuid() == 0:
            f.write("user root\n")
    broker = subprocess.Popen(["/usr/sbin/mosquitto", "-c", work + "/mosquitto.conf"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stalled = StalledBroker()

    daemons = {}
    for name, mqtt in [("no mqtt", None),
                       ("broker", {"host": "127.0.0.1", "port": broker_port}),
                       ("stalled", {"host": "127.0.0.1", "port": stalled.port})]:
        d = work + "/" + name.replace(" ", "_")
        os.makedirs(d)
        config = {
            "camera": {"source": "replay",
                       "path": SOURCE + "/replay_data/manta_seed15/stream.json",
                       "fps": 30, "loop": True, "pacing": "fixed"},
            "board": {"cols": 11, "rows": 8, "square_mm": 30},
            "capture": {},
            "calibration": {"method": "lm"},
            "control": {"socket": d + "/calibd.sock"},
            "state_dir": d + "/state",
            "log": {"level": "warn"},
        }
        if mqtt:
            # A long keep-alive: the stalled connection stays (no PINGRESP renews it), so after
            # 32 unacknowledged statuses the client's bound is what holds, as in a real stall.
            config["mqtt"] = dict(mqtt, status_every_s=1, keepalive_s=600, qos=1,
                                  topic_prefix="bench/" + name.replace(" ", "_"))
        with open(d + "/config.json", "w") as f:
            json.dump(config, f)
        proc = subprocess.Popen([calibd, "run", "--config", d + "/config.json"],
                                stdout=subprocess.DEVNULL, stderr=open(d + "/daemon.log", "w"))
        daemons[name] = (proc, d + "/calibd.sock")

    def call(sock, cmd):
        out = subprocess.run([calibctl, "--socket", sock, "--json", cmd],
                             capture_output=True, text=True, timeout=10).stdout
        return json.loads(out.splitlines()[0])

    try:
        for name, (proc, sock) in daemons.items():
            for _ in range(100):
                try:
                    call(sock, "status")
                    break
                except Exception:
                    time.sleep(0.1)
            call(sock, "start")
        time.sleep(a.warmup)  # every distinct pose kept: the steady load of a capture
        results = {name: [] for name in daemons}
        for r in range(a.rounds):
            before = {n: (call(s, "status"), cpu_seconds(p.pid)) for n, (p, s) in daemons.items()}
            t0 = time.monotonic()
            time.sleep(a.window)
            t1 = time.monotonic()
            for name, (proc, sock) in daemons.items():
                s1, c1 = call(sock, "status"), cpu_seconds(proc.pid)
                s0, c0 = before[name]
                cpu = 100.0 * (c1 - c0) / (t1 - t0)
                frames = s1["camera"]["frames"] - s0["camera"]["frames"]
                skipped = s1["camera"]["skipped"] - s0["camera"]["skipped"]
                lat = {k: "%.1f" % v for k, v in (s1["camera"].get("latency") or {}).items()
                       if isinstance(v, float)}
                m = s1.get("mqtt") or {}
                print("round %d %-8s cpu %5.1f%%  frames %4d (%.1f fps)  skipped %3d  latency "
                      "p50 %s p99 %s ms  mqtt connected %s published %s status_dropped %s"
                      % (r, name, cpu, frames, frames / (t1 - t0), skipped,
                         lat.get("p50_ms", "n/a"), lat.get("p99_ms", "n/a"),
                         m.get("connected", "-"), m.get("published", "-"),
                         m.get("status_dropped", "-")), flush=True)
                p99 = lat.get("p99_ms")
                results[name].append((cpu, skipped, float(p99) if p99 else None))
        for name, rows in results.items():
            p99 = [x for _, _, x in rows if x is not None]
            print("median %-8s cpu %.1f%% of one core, frames skipped %d in all, latency p99 %s"
                  % (name, statistics.median(c for c, _, _ in rows), sum(k for _, k, _ in rows),
                     "%.1f ms" % statistics.median(p99) if p99 else "n/a"))
    finally:
        for proc, _ in daemons.values():
            proc.send_signal(signal.SIGTERM)
        for proc, _ in daemons.values():
            proc.wait(timeout=30)
        broker.kill()
        broker.wait()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
