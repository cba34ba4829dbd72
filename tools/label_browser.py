#!/usr/bin/env python3
"""Labels pairs in a real headless Chromium, as a person would with the keyboard, through
`pbrl-data label`, and checks what it wrote (tests/cli/label.rs runs it):

  python tools/label_browser.py --pbrl-data BIN --store S --pairs C --gold G --workdir W
      [--screenshot PNG] [--bench N]

1. starts the server, opens its page in Chromium (DevTools protocol, websocket-client),
   answers by key presses (left, right, equal, a skip, an undo), reading what the page shows;
2. kills the server (SIGKILL) with answers on disk, presses a key against the dead server
   (the page must say the answer was not saved), starts it again, reloads, and checks that
   the page resumes at the next item; finishes the queue;
3. replays the journal itself (undo records applied) and checks every item is answered
   exactly once, in order, by the annotator, with the key that was pressed last for it;
4. writes `answers.json` (item -> choice the script pressed) in the work folder for the
   caller's own checks, and with --screenshot a PNG of the page at 1280x800.
--bench N: a benchmark instead: N answers, then prints the latency from a key press to the
next pair painted (the page measures it), p50 and p95.
"""
import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request

import websocket  # websocket-client

KEYS = {
    "left": dict(key="ArrowLeft", code="ArrowLeft", windowsVirtualKeyCode=37),
    "right": dict(key="ArrowRight", code="ArrowRight", windowsVirtualKeyCode=39),
    "equal": dict(key="=", code="Equal", windowsVirtualKeyCode=187, text="="),
    "skip": dict(key=" ", code="Space", windowsVirtualKeyCode=32, text=" "),
    "undo": dict(key="Backspace", code="Backspace", windowsVirtualKeyCode=8),
}


class Page:
    """One Chromium tab over the DevTools protocol."""

    def __init__(self, ws_url):
        self.ws = websocket.create_connection(ws_url, timeout=60, suppress_origin=True)
        self.next_id = 0

    def call(self, method, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def eval(self, expr):
        r = self.call("Runtime.evaluate", expression=expr, returnByValue=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expr}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def press(self, what):
        k = KEYS[what]
        self.call("Input.dispatchKeyEvent", type="keyDown", **k)
        up = {x: y for x, y in k.items() if x != "text"}
        self.call("Input.dispatchKeyEvent", type="keyUp", **up)

    def state(self):
        return json.loads(self.eval("JSON.stringify(window.pbrl || null)") or "null")

    def wait(self, pred, what, timeout=30):
        t0 = time.time()
        while time.time() - t0 < timeout:
            s = self.state()
            if s is not None and pred(s):
                return s
            time.sleep(0.02)
        raise AssertionError(f"page never reached: {what} (last state {self.state()})")


def start_browser(workdir):
    profile = tempfile.mkdtemp(prefix="chromium-", dir=workdir)
    p = subprocess.Popen(
        ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars", f"--user-data-dir={profile}", "--remote-debugging-port=0",
         "--window-size=1280,800", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    port = None
    t0 = time.time()
    while time.time() - t0 < 60:
        line = p.stderr.readline()
        if not line and p.poll() is not None:
            raise SystemExit(f"chromium exited with {p.returncode} before its DevTools port was up")
        if "DevTools listening on ws://" in line:
            port = int(line.split("ws://127.0.0.1:")[1].split("/")[0])
            break
    if port is None:
        raise SystemExit("chromium printed no DevTools address within 60 s")
    targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
    tab = next(t for t in targets if t["type"] == "page")
    return p, Page(tab["webSocketDebuggerUrl"])


def start_server(args, annotator="ana"):
    cmd = [args.pbrl_data, "label", args.store, "--pairs", args.pairs, "-o", args.journal,
           "--annotator", annotator, "--gold-rate", str(args.gold_rate), "--port", "0", "--json"] + args.server_arg
    if args.gold:
        cmd += ["--gold", args.gold]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    if not line:
        raise SystemExit(f"pbrl-data label printed nothing: {p.stderr.read()}")
    return p, json.loads(line)


def journal_answers(path, annotator):
    """Standing answers of `annotator`, replayed from the journal independently of pbrl."""
    lines = open(path, encoding="utf-8").read().splitlines()
    header = json.loads(lines[0])
    assert header["type"] == "header" and header["format"] == "pbrl-label-journal", header
    out = []
    for line in lines[1:]:
        r = json.loads(line)
        if r["annotator"] != annotator:
            continue
        if r["type"] == "answer":
            out.append(r)
        elif r["type"] == "undo":
            assert out and out[-1]["item"] == r["item"], f"undo of {r['item']} is not of the last answer"
            out.pop()
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pbrl-data", required=True)
    ap.add_argument("--store", required=True)
    ap.add_argument("--pairs", required=True)
    ap.add_argument("--gold")
    ap.add_argument("--gold-rate", type=float, default=0.2)
    ap.add_argument("--workdir", required=True)
    ap.add_argument("--screenshot")
    ap.add_argument("--bench", type=int, default=0)
    ap.add_argument("--think-ms", type=int, default=0, help="with --bench: pause before each key, as a person looks")
    ap.add_argument("--server-arg", action="append", default=[], help="one more flag for pbrl-data label (repeatable)")
    args = ap.parse_args()
    args.journal = os.path.join(args.workdir, "labels.jsonl")

    server, info = start_server(args)
    browser, page = start_browser(args.workdir)
    try:
        page.call("Page.enable")
        page.call("Emulation.setDeviceMetricsOverride", width=1280, height=800, deviceScaleFactor=1, mobile=False)
        page.call("Page.navigate", url=info["url"])
        s = page.wait(lambda s: s["ready"] and s["item"] == 0, "the first pair on screen")
        total = s["total"]
        if args.bench:
            for i in range(min(args.bench, total)):
                time.sleep(args.think_ms / 1000)
                page.press(["left", "right", "equal"][i % 3])
                page.wait(lambda s, i=i: s["ready"] and s["item"] == i + 1, f"item {i + 1}")
            lat = sorted(page.state()["latencies"])
            q = lambda p: lat[min(len(lat) - 1, int(p * len(lat)))]
            print(json.dumps({"answers": len(lat), "p50_ms": round(q(0.5), 1), "p95_ms": round(q(0.95), 1), "max_ms": round(lat[-1], 1)}))
            return
        pressed = {}  # item -> the choice standing for it

        def answer(choice):
            n = page.state()["item"]
            page.press(choice)
            if choice == "undo":
                page.wait(lambda s: s["ready"] and s["item"] == n - 1, f"undo back to {n - 1}")
                pressed.pop(n - 1)
            else:
                page.wait(lambda s: s["ready"] and s["item"] == n + 1, f"item {n + 1} after answering {n}")
                pressed[n] = choice

        for c in ["left", "right", "equal", "left", "skip", "right", "left", "undo", "right", "left"]:
            answer(c)
        if args.screenshot:
            time.sleep(0.5)  # a few steps of the playhead
            png = page.call("Page.captureScreenshot", format="png")["data"]
            import base64
            open(args.screenshot, "wb").write(base64.b64decode(png))
        # the server dies with every answer so far acknowledged; the next key press is lost,
        # and the page must say so
        before = page.state()["item"]
        server.send_signal(signal.SIGKILL)
        server.wait()
        page.press("left")
        page.wait(lambda s: s["ready"] and s["errors"] >= 1, "the page noticing the dead server")
        msg = page.eval("document.getElementById('message').textContent")
        assert "Not saved" in msg, msg
        server, info = start_server(args)
        assert info["position"] == before, f"the restarted server resumes at {info['position']}, the page was at {before}"
        page.call("Page.navigate", url=info["url"])
        page.wait(lambda s: s["ready"] and s["item"] == before, f"the page resuming at item {before}")
        while page.state()["item"] < total:
            n = page.state()["item"]
            answer(["left", "right", "equal"][n % 3])
        page.wait(lambda s: s["ready"] and s["item"] == total, "the finished page")
        done = page.eval("document.getElementById('done').textContent")
        assert "All" in done and "labelled" in done, done
        answers = journal_answers(args.journal, "ana")
        assert [a["item"] for a in answers] == list(range(total)), [a["item"] for a in answers]
        for a in answers:
            assert a["choice"] == pressed[a["item"]], (a, pressed[a["item"]])
        json.dump({str(k): v for k, v in sorted(pressed.items())}, open(os.path.join(args.workdir, "answers.json"), "w"))
        print(json.dumps({"items": total, "answers": len(answers), "kinds": sorted({a["kind"] for a in answers}),
                          "latency_ms_max": round(max(page.state()["latencies"]), 1)}))
    finally:
        server.kill()
        browser.kill()
        browser.wait()


if __name__ == "__main__":
    sys.exit(main())
