#!/usr/bin/env python3
"""What the operator's page costs the daemon (issue 14): `calibd run` capturing the bundled
replay stream (1624x1234 at 30 fps), its CPU measured from /proc over equal windows with no
page open and with one page open in headless Chromium (tools/cdp_page.py, the real page: the
event stream, the status and the live view at 5 frames a second), alternated in one run
(ABAB...) because this machine is noisy. Also the frames the acquisition skipped in each
window (camera.skipped: processing lagged).

    bench/page_cost_bench.py BUILD_DIR [--rounds N] [--window S] [--warmup S]

Prints one line per window and the medians; exit 0.
"""
import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request

from benchlib import SOURCE, cpu_seconds


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("build")
    ap.add_argument("--rounds", type=int, default=5)
    # A multiple of the recording's loop (120 frames, 4 s): every window sees the same frames.
    ap.add_argument("--window", type=float, default=8.0)
    ap.add_argument("--warmup", type=float, default=12.0)
    a = ap.parse_args()
    calibd = os.path.join(a.build, "bin", "calibd")
    calibctl = os.path.join(a.build, "bin", "calibctl")
    work = tempfile.mkdtemp(prefix="calibd-page-bench-")
    config = {
        "camera": {"source": "replay",
                   "path": SOURCE + "/replay_data/manta_seed15/stream.json",
                   "fps": 30, "loop": True, "pacing": "fixed"},
        "board": {"cols": 11, "rows": 8, "square_mm": 30},
        "capture": {},
        "calibration": {"method": "hybrid"},
        "control": {"socket": work + "/calibd.sock"},
        "state_dir": work + "/state",
        "log": {"level": "warn"},
        "http": {"listen": "127.0.0.1:0"},
    }
    with open(work + "/config.json", "w") as f:
        json.dump(config, f)
    daemon = subprocess.Popen([calibd, "run", "--config", work + "/config.json"],
                              stdout=subprocess.DEVNULL, stderr=open(work + "/daemon.log", "w"))

    def status():
        out = subprocess.run([calibctl, "--socket", work + "/calibd.sock", "--json", "status"],
                             capture_output=True, text=True, timeout=10).stdout
        return json.loads(out.splitlines()[0])

    try:
        for _ in range(100):
            try:
                s = status()
                break
            except Exception:
                time.sleep(0.1)
        url = s["http"]["url"]
        token = open(s["http"]["token_file"]).read().strip()
        req = urllib.request.Request(url + "api/start_capture", data=b"{}", method="POST",
                                     headers={"Authorization": "Bearer " + token})
        urllib.request.urlopen(req, timeout=10).read()
        # Until the capture keeps no more views (each kept view writes a PNG and starts an
        # intermediate calibration: bursts of work that would fall into one window or
        # another): then every frame is detected and scheduled, the steady load of a capture.
        kept, since = -1, time.monotonic()
        while time.monotonic() - since < a.warmup:
            k = status()["capture"]["kept"]
            if k != kept:
                kept, since = k, time.monotonic()
            time.sleep(0.5)
        print("capture steady: %d views kept, none for %.0f s" % (kept, a.warmup), flush=True)

        def window(label):
            s0, c0, t0 = status()["camera"], cpu_seconds(daemon.pid), time.monotonic()
            time.sleep(a.window)
            s1, c1, t1 = status()["camera"], cpu_seconds(daemon.pid), time.monotonic()
            cpu = 100.0 * (c1 - c0) / (t1 - t0)
            skipped = s1["skipped"] - s0["skipped"]
            frames = s1["frames"] - s0["frames"]
            print("%-9s cpu %5.1f%% of one core, frames %4d (%.1f fps), skipped %d"
                  % (label, cpu, frames, frames / (t1 - t0), skipped), flush=True)
            return cpu, skipped

        results = {"no page": [], "one page": []}
        steps = work + "/steps.json"
        with open(steps, "w") as f:  # keep the page open until killed
            json.dump([{"wait": "window.calibdLive && window.calibdLive.seq > 0 && 'x'"},
                       {"wait": "false", "timeout_s": 100000}], f)
        for _ in range(a.rounds):
            results["no page"].append(window("no page"))
            page = subprocess.Popen(
                [sys.executable, SOURCE + "/tools/cdp_page.py", url + "?token=" + token, steps],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
            time.sleep(3.0)  # Chromium started and the page streaming
            results["one page"].append(window("one page"))
            os.killpg(page.pid, signal.SIGTERM)
            page.wait(timeout=20)
            time.sleep(1.0)
        a_cpu = statistics.median(c for c, _ in results["no page"])
        b_cpu = statistics.median(c for c, _ in results["one page"])
        # Each page window against the mean of the windows without a page around it.
        a = [c for c, _ in results["no page"]]
        b = [c for c, _ in results["one page"]]
        paired = [b[i] - (a[i] + a[i + 1]) / 2 if i + 1 < len(a) else b[i] - a[i]
                  for i in range(len(b))]
        print("median: no page %.1f%%, one page %.1f%%; the page's cost per window (against "
              "the windows around it): median %.1f%%, range %.1f..%.1f%% of one core; frames "
              "skipped %d without, %d with" %
              (a_cpu, b_cpu, statistics.median(paired), min(paired), max(paired),
               sum(k for _, k in results["no page"]), sum(k for _, k in results["one page"])))
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=30)


if __name__ == "__main__":
    main()
