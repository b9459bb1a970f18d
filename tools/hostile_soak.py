#!/usr/bin/env python3
"""A soak of hostile clients against one `calibd run` while it captures from the replay stream.

Starts the daemon on a copy of the bundled replay recording (so one of its frames can be
replaced by a FIFO while it runs), then for --duration seconds runs, round after round:
  - protocol garbage: non-JSON, non-objects, deep nesting, invalid UTF-8, a 10 MB line,
    1000 pipelined requests, a client that sends half a request and vanishes;
  - duplicate keys ({"cmd":"status","cmd":"reset"} must not reset) and big integer ids
    (echoed exactly);
  - a calibration that fails (the config asks the paper's method for view 50, which does not
    exist) followed by `status` from a read-only client while the daemon is in `failed`;
  - unprivileged connection floods (children running as uid 65534 holding connections open)
    while root must still be served;
  - a client looping on `get_active` while capture must keep its frame rate;
  - SIGHUP (the daemon reloads, keeps serving);
  - a replay frame replaced by a FIFO (acquisition must not hang; unreadable frames counted).
The daemon's resident memory (VmRSS) and open descriptors are sampled throughout. At the end
the daemon must still answer `status`, exit 0 on SIGTERM and remove its socket.

Prints one JSON summary line; exits 0 when every check held, 1 otherwise (the failures are
listed). Usage:
  tools/hostile_soak.py --calibd build/bin/calibd [--duration 600] [--keep DIR]
"""
import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
failures = []
counts = {}


def fail(what):
    failures.append(what)
    print("FAIL: " + what, file=sys.stderr, flush=True)


def count(key, n=1):
    counts[key] = counts.get(key, 0) + n


class Client:
    """One control connection: sends lines, reads reply lines (skipping events)."""

    def __init__(self, path, timeout=20.0):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout)
        self.sock.connect(path)
        self.buf = b""
        self.hello = self.read_message()

    def send_raw(self, data):
        self.sock.sendall(data)

    def read_line(self):
        while b"\n" not in self.buf:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed by the daemon")
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return line

    def read_message(self):
        return json.loads(self.read_line())

    def read_reply(self):
        while True:
            line = self.read_line()
            msg = json.loads(line)
            if "event" not in msg:
                return msg, line

    def call(self, request):
        self.send_raw((json.dumps(request) + "\n").encode())
        return self.read_reply()[0]

    def close(self):
        try:
            self.sock.close()
        except OSError:
            pass


def rss_kib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def num_fds(pid):
    return len(os.listdir(f"/proc/{pid}/fd"))


def wait_for(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    fail("timed out waiting for " + what)
    return None


def check_reply(reply, what):
    ok = isinstance(reply, dict) and ("ok" in reply)
    if not ok:
        fail(f"{what}: not a reply: {reply!r:.200}")
    elif reply["ok"] is False and not (isinstance(reply.get("error"), dict)
                                       and reply["error"].get("code")
                                       and reply["error"].get("message")):
        fail(f"{what}: error reply without code/message: {reply!r:.200}")
    return ok


def garbage_round(sock_path):
    c = Client(sock_path)
    lines = [b"not json", b"[1,2,3]", b"42", b'"cmd"', b"{", b"{}", b'{"cmd":5}',
             b'{"cmd":"nope"}', b'{"cmd":"status","bogus":1}', b"[" * 40 + b"]" * 40,
             b'{"cmd":"st\xff\xfeatus"}', b'{"cmd":"save","force":"yes"}', b"\r", b"\x00\x01"]
    for line in lines:
        c.send_raw(line + b"\n")
        if line.strip() in (b"", b"\r"):
            continue
        reply, _ = c.read_reply()
        check_reply(reply, f"garbage {line[:20]!r}")
        if reply.get("ok") is not False:
            fail(f"garbage {line[:20]!r} was accepted")
        count("garbage_lines")
    # A 10 MB line: one line_too_long reply, then the connection goes on.
    c.send_raw(b"x" * (10 * 1024 * 1024) + b"\n")
    reply, _ = c.read_reply()
    if reply.get("error", {}).get("code") != "line_too_long":
        fail(f"10 MB line: {reply!r:.200}")
    reply = c.call({"cmd": "status", "id": "after-long"})
    if reply.get("id") != "after-long" or reply.get("ok") is not True:
        fail("status after a 10 MB line")
    # Pipelined requests: replies in order.
    c.send_raw(b"".join(b'{"cmd":"status","id":%d}\n' % i for i in range(1000)))
    for i in range(1000):
        reply, _ = c.read_reply()
        if reply.get("id") != i:
            fail(f"pipelined reply {i} has id {reply.get('id')!r}")
            break
    count("pipelined_requests", 1000)
    c.close()
    # Half a request, then gone.
    v = Client(sock_path)
    v.send_raw(b'{"cmd":"sta')
    v.close()
    count("vanished_clients")


def protocol_details_round(sock_path):
    c = Client(sock_path)
    before = c.call({"cmd": "status"})
    c.send_raw(b'{"cmd":"status","cmd":"reset"}\n')
    reply, _ = c.read_reply()
    check_reply(reply, "duplicate key")
    if reply.get("ok") is not False:
        fail("a request with a duplicate key was run")
    after = c.call({"cmd": "status"})
    kept_before = before.get("capture", {}).get("kept", 0)
    kept_after = after.get("capture", {}).get("kept", 0)
    if kept_after < kept_before:
        fail(f"duplicate-key request reset the session ({kept_before} -> {kept_after})")
    for id_text in (b"18446744073709551615", b"-9223372036854775808",
                    b"123456789012345678901234567890", b"0.1", b"-0.0", b"1E+2"):
        c.send_raw(b'{"id":' + id_text + b',"cmd":"status"}\n')
        _, raw = c.read_reply()
        if not raw.startswith(b'{"id":' + id_text + b","):
            fail(f"id {id_text!r} not echoed exactly: {raw[:60]!r}")
        count("big_ids")
    # A number no double can hold is not JSON a parser can represent: a clear error.
    c.send_raw(b'{"id":1e400,"cmd":"status"}\n')
    reply, _ = c.read_reply()
    if reply.get("error", {}).get("code") != "invalid_json":
        fail(f"id 1e400: {reply!r:.200}")
    c.close()


def failed_state_round(sock_path, reader_path):
    """Capture until 3 views, calibrate (fails: paper view 50), status from a reader."""
    c = Client(sock_path)
    c.call({"cmd": "start_capture"})
    status = wait_for(lambda: (lambda s: s if s.get("capture", {}).get("kept", 0) >= 3 else None)(
        c.call({"cmd": "status"})), 120, "3 kept views")
    if status is None:
        c.close()
        return
    reply = c.call({"cmd": "calibrate"})
    check_reply(reply, "calibrate")
    s = wait_for(lambda: (lambda s: s if s.get("state") in ("failed", "done") else None)(
        c.call({"cmd": "status"})), 120, "the calibration to end")
    if s is not None and s.get("state") != "failed":
        fail(f"the paper calibration of view 50 did not fail: {s.get('state')}")
    # A read-only client (uid 65534) asks for status in `failed`.
    ok = run_as_nobody(lambda: Client(reader_path).call({"cmd": "status"}).get("ok") is True)
    if not ok:
        fail("status from an unprivileged client in state failed")
    count("failed_state_status")
    c.call({"cmd": "start_capture"})  # failed -> capturing, the session goes on
    c.close()


def run_as_nobody(fn):
    """Runs fn() in a child with uid/gid 65534; True when it returned true."""
    pid = os.fork()
    if pid == 0:
        try:
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            os._exit(0 if fn() else 1)
        except Exception:
            os._exit(2)
    _, status = os.waitpid(pid, 0)
    return os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0


def flood_round(sock_path, num_connections, hold_s):
    """uid 65534 opens num_connections and holds them; root must still be served."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            held = []
            for _ in range(num_connections):
                try:
                    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                    s.connect(sock_path)
                    held.append(s)
                except OSError:
                    break
            os.write(w, b"%d\n" % len(held))
            time.sleep(hold_s)
        finally:
            os._exit(0)
    os.close(w)
    opened = int(os.read(r, 64) or b"0")
    os.close(r)
    try:
        c = Client(sock_path, timeout=10)
        reply = c.call({"cmd": "status", "id": "root-during-flood"})
        if reply.get("ok") is not True:
            fail(f"root during a flood of {opened} idle connections: {reply!r:.200}")
        c.close()
    except (OSError, ConnectionError, ValueError) as e:
        fail(f"root locked out by {opened} idle unprivileged connections: {e}")
    count("flood_connections", opened)
    os.waitpid(pid, 0)


def get_active_loop(sock_path, stop):
    c = Client(sock_path)
    while not stop.is_set():
        reply = c.call({"cmd": "get_active"})
        check_reply(reply, "get_active")
        count("get_active_calls")
    c.close()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--calibd", default=os.path.join(REPO, "build/bin/calibd"))
    ap.add_argument("--duration", type=float, default=600)
    ap.add_argument("--keep", help="work folder to use and keep (default: a temporary one)")
    args = ap.parse_args()

    work = args.keep or tempfile.mkdtemp(prefix="calibd-soak-")
    os.makedirs(work, exist_ok=True)
    os.chmod(work, 0o755)
    replay = os.path.join(work, "replay")
    shutil.copytree(os.path.join(REPO, "replay_data/manta_seed15"), replay, dirs_exist_ok=True)
    sock_path = os.path.join(work, "calibd.sock")
    config = {
        "camera": {"source": "replay", "path": os.path.join(replay, "stream.json"), "fps": 30,
                   "loop": True, "pacing": "fixed"},
        "board": {"cols": 11, "rows": 8, "square_mm": 30},
        "capture": {},
        "calibration": {"method": "paper", "paper_views": [50], "particles": 10,
                        "iterations": 20, "seed": 1},
        "control": {"socket": sock_path},
        "state_dir": os.path.join(work, "state"),
        "log": {"level": "info"},
    }
    config_path = os.path.join(work, "config.json")
    with open(config_path, "w") as f:
        json.dump(config, f, indent=2)
    log = open(os.path.join(work, "daemon.log"), "ab")
    daemon = subprocess.Popen([args.calibd, "run", "--config", config_path], stdout=log,
                              stderr=subprocess.STDOUT)
    wait_for(lambda: os.path.exists(sock_path), 30, "the control socket")
    # Let unprivileged peers connect (the socket is 0660 root:root here): they are the attackers.
    os.chmod(sock_path, 0o666)
    reader_path = sock_path

    samples = []  # (t_s, rss_kib, fds)
    t0 = time.monotonic()
    stop = threading.Event()

    def sampler():
        while not stop.is_set():
            try:
                samples.append((time.monotonic() - t0, rss_kib(daemon.pid), num_fds(daemon.pid)))
            except OSError:
                pass
            stop.wait(2.0)

    threading.Thread(target=sampler, daemon=True).start()
    fps_samples = []
    rounds = 0
    fifo_done = False
    try:
        while time.monotonic() - t0 < args.duration and daemon.poll() is None:
            rounds += 1
            garbage_round(sock_path)
            protocol_details_round(sock_path)
            failed_state_round(sock_path, reader_path)
            flood_round(sock_path, 300, 1.0)
            # get_active in a loop from one client while capture runs; fps must hold.
            loop_stop = threading.Event()
            t = threading.Thread(target=get_active_loop, args=(sock_path, loop_stop))
            t.start()
            time.sleep(3.0)
            c = Client(sock_path)
            fps = c.call({"cmd": "status"}).get("camera", {}).get("fps")
            c.close()
            loop_stop.set()
            t.join()
            if isinstance(fps, (int, float)):
                fps_samples.append(fps)
            os.kill(daemon.pid, signal.SIGHUP)
            count("sighup")
            if not fifo_done and time.monotonic() - t0 > args.duration / 3:
                frame = os.path.join(replay, "view07.png")
                os.replace(frame, frame + ".orig")
                os.mkfifo(frame)
                fifo_done = True
                count("fifo_frames")
    except Exception as e:  # a crash of the daemon shows up here as a broken connection
        fail(f"round {rounds}: {type(e).__name__}: {e}")
    stop.set()

    alive = daemon.poll() is None
    if not alive:
        fail(f"the daemon exited during the soak with {daemon.returncode}")
    final_status = None
    if alive:
        try:
            c = Client(sock_path)
            final_status = c.call({"cmd": "status"})
            c.close()
            if final_status.get("ok") is not True:
                fail("final status not ok")
        except Exception as e:
            fail(f"final status: {e}")
        daemon.send_signal(signal.SIGTERM)
        try:
            rc = daemon.wait(30)
            if rc != 0:
                fail(f"exit code {rc} on SIGTERM")
        except subprocess.TimeoutExpired:
            fail("no exit within 30 s of SIGTERM")
            daemon.kill()
        if os.path.exists(sock_path):
            fail("the socket file was left behind")

    rss = [s[1] for s in samples]
    fds = [s[2] for s in samples]
    third = max(1, len(rss) // 3)
    summary = {
        "duration_s": round(time.monotonic() - t0, 1),
        "rounds": rounds,
        "counts": counts,
        "rss_kib": {"first": rss[0] if rss else None, "max": max(rss) if rss else None,
                    "max_first_third": max(rss[:third]) if rss else None,
                    "max_last_third": max(rss[-third:]) if rss else None,
                    "last": rss[-1] if rss else None},
        "fds": {"max": max(fds) if fds else None, "last": fds[-1] if fds else None},
        "fps_during_get_active_loop": {"min": min(fps_samples) if fps_samples else None,
                                       "max": max(fps_samples) if fps_samples else None},
        "final_camera": (final_status or {}).get("camera"),
        "failures": failures,
        "work": work,
    }
    # Bounded memory: the last third's peak within 20% (+16 MiB) of the first third's.
    if rss and len(rss) >= 6 and summary["rss_kib"]["max_last_third"] > \
            1.2 * summary["rss_kib"]["max_first_third"] + 16384:
        fail(f"memory grew: {summary['rss_kib']}")
    if fps_samples and min(fps_samples) < 20:
        fail(f"capture slowed to {min(fps_samples)} fps while a client looped on get_active")
    summary["failures"] = failures
    print(json.dumps(summary))
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
