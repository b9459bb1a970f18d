# Captures real status objects and events from `calibd run` on the bundled replay stream into
# the folder given (tests/protocol/data/), for tests/protocol/status_test.cpp:
#   python3 tests/protocol/data/capture_golden.py tests/protocol/data
# (run from the source folder, after building build/bin/calibd). One status per state the run
# passes through (idle, capturing, calibrating, done, saved, verifying, verified) and the first
# event of each kind and form.
import json, os, socket, subprocess, sys, tempfile, time, threading

SRC = os.getcwd()
OUT = sys.argv[1]
d = tempfile.mkdtemp(prefix="calibd-status-capture-")
cfg = {
    "camera": {"source": "replay", "path": SRC + "/replay_data/manta_seed15/stream.json",
               "fps": 30, "loop": True, "pacing": "fixed"},
    "board": {"cols": 11, "rows": 8, "square_mm": 30},
    "capture": {"max_focal_std_fraction": 0.002},
    "calibration": {"method": "hybrid", "particles": 30, "iterations": 200, "seed": 1},
    "control": {"socket": d + "/calibd.sock"},
    "state_dir": d + "/state",
    "log": {"level": "info"},
}
json.dump(cfg, open(d + "/config.json", "w"))
log = open(d + "/log", "w")
p = subprocess.Popen([SRC + "/build/bin/calibd", "run", "--config", d + "/config.json"], stdout=log, stderr=log)

class Conn:
    def __init__(self):
        for _ in range(200):
            try:
                self.s = socket.socket(socket.AF_UNIX); self.s.connect(d + "/calibd.sock"); break
            except OSError:
                time.sleep(0.05)
        self.f = self.s.makefile("rb")
        self.greeting = self.line()
    def line(self):
        return json.loads(self.f.readline())
    def call(self, req):
        self.s.sendall((json.dumps(req) + "\n").encode())
        while True:
            m = self.line()
            if "ok" in m: return m

events = {}
def listen():
    c = Conn()
    c.s.sendall(b'{"cmd":"subscribe"}\n')
    while True:
        try:
            m = c.line()
        except Exception:
            return
        k = m.get("event")
        if k is None: continue
        key = k
        if k == "view":
            key = "view_" + ("verification" if m.get("verification") else ("kept" if m.get("kept") else "rejected"))
        if k == "result":
            key = "result_activated" if "activated" in m else "result"
        if k == "state":
            key = "state_" + m["state"]
        events.setdefault(key, m)
threading.Thread(target=listen, daemon=True).start()

c = Conn()
def status():
    r = c.call({"cmd": "status"}); r.pop("ok"); r.pop("id", None); return r
def save(name, obj):
    json.dump(obj, open(os.path.join(OUT, name), "w"), indent=1, sort_keys=True)
    print("saved", name, obj.get("state"))

time.sleep(1.5)
save("status_idle.json", status())
c.call({"cmd": "start_capture"})
time.sleep(2)
save("status_capturing.json", status())
deadline = time.time() + 120
while time.time() < deadline:
    s = status()
    if s["capture"]["ready"] or s["capture"]["kept"] >= 14: break
    time.sleep(0.5)
save("status_capturing_late.json", s)
print(c.call({"cmd": "calibrate"}))
time.sleep(0.3)
save("status_calibrating.json", status())
deadline = time.time() + 300
while time.time() < deadline:
    s = status()
    if s["state"] in ("done", "failed"): break
    time.sleep(0.5)
save("status_" + s["state"] + ".json", s)
print(c.call({"cmd": "save", "force": True}))
save("status_saved.json", status())
print(c.call({"cmd": "verify"}))
time.sleep(0.5)
save("status_verifying.json", status())
deadline = time.time() + 120
while time.time() < deadline:
    s = status()
    if s["state"] != "verifying": break
    time.sleep(0.5)
save("status_verified.json", s)
time.sleep(1.5)
for k, m in events.items():
    save("event_" + k + ".json", m)
p.terminate(); p.wait()
print("dir", d)
