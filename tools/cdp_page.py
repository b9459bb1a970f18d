#!/usr/bin/env python3
"""Drives a page in headless Chromium over the DevTools protocol (--remote-debugging-pipe:
null-terminated JSON on the browser's fds 3 and 4; the standard library only), for tests.

    cdp_page.py URL SCRIPT.json

SCRIPT is a list of steps, run in order:
    {"eval": "JS expression"}                  evaluate it, record its value
    {"wait": "JS expression", "timeout_s": 20}  evaluate it until truthy (bounded), record it
    {"screenshot": "out.png"}                  write a PNG (or, for .jpg, a JPEG) of the viewport
Prints one JSON object: {"ok": true, "results": [...]} or {"ok": false, "error": "..."}.
"""
import base64
import json
import os
import subprocess
import sys
import time

CHROMIUM = "/usr/bin/chromium"


class Browser:
    def __init__(self):
        to_child_r, self.to_child = os.pipe()
        self.from_child, from_child_w = os.pipe()

        def fds():
            os.dup2(to_child_r, 3)
            os.dup2(from_child_w, 4)

        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
             "--window-size=1280,900", "--remote-debugging-pipe", "--no-first-run",
             "--user-data-dir=" + os.environ.get("CDP_PROFILE", "/tmp/cdp-profile-%d" % os.getpid()),
             "about:blank"],
            preexec_fn=fds, pass_fds=(3, 4),  # kept open after preexec_fn dup2()ed them
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_child_r)
        os.close(from_child_w)
        self.buffer = b""
        self.next_id = 0

    def call(self, method, params=None, session=None, timeout_s=30):
        self.next_id += 1
        message = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self.to_child, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            while b"\0" in self.buffer:
                raw, self.buffer = self.buffer.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self.next_id:
                    if "error" in reply:
                        raise RuntimeError("%s: %s" % (method, reply["error"]))
                    return reply.get("result", {})
            chunk = os.read(self.from_child, 1 << 16)
            if not chunk:
                raise RuntimeError("chromium closed the pipe")
            self.buffer += chunk
        raise RuntimeError("%s: no answer in %s s" % (method, timeout_s))

    def close(self):
        try:
            self.call("Browser.close", timeout_s=5)
        except Exception:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def main():
    url, script = sys.argv[1], json.load(open(sys.argv[2]))
    browser = Browser()
    results = []
    try:
        target = browser.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = browser.call("Target.attachToTarget",
                               {"targetId": target, "flatten": True})["sessionId"]
        browser.call("Page.enable", session=session)
        browser.call("Page.navigate", {"url": url}, session=session)

        def evaluate(expression):
            r = browser.call("Runtime.evaluate",
                             {"expression": expression, "returnByValue": True,
                              "awaitPromise": True}, session=session)
            if "exceptionDetails" in r:
                raise RuntimeError("%s: %s" % (expression, r["exceptionDetails"].get("text")))
            return r.get("result", {}).get("value")

        for step in script:
            if "eval" in step:
                results.append(evaluate(step["eval"]))
            elif "wait" in step:
                deadline = time.monotonic() + step.get("timeout_s", 20)
                value = None
                while time.monotonic() < deadline:
                    try:
                        value = evaluate(step["wait"])
                    except RuntimeError:
                        value = None  # the page is still loading
                    if value:
                        break
                    time.sleep(0.1)
                results.append(value)
            elif "screenshot" in step:
                jpeg = step["screenshot"].endswith(".jpg")
                shot = browser.call("Page.captureScreenshot",
                                    {"format": "jpeg", "quality": 70} if jpeg else {"format": "png"},
                                    session=session)
                with open(step["screenshot"], "wb") as f:
                    f.write(base64.b64decode(shot["data"]))
                results.append(step["screenshot"])
        print(json.dumps({"ok": True, "results": results}))
    except Exception as e:  # reported to the test, which names it
        print(json.dumps({"ok": False, "error": str(e), "results": results}))
    finally:
        browser.close()


if __name__ == "__main__":
    main()
