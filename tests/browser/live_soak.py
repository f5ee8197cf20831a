"""Bench (not a test): the live view kept open through a long realtime run, in Debian's
Chromium. Starts its own gateway (the release binary by default) on a loopback port with a
fresh data directory, then reports:

- first load of `/` with an empty cache: bytes transferred (as sent, gzipped) and requests,
  then the same reload with a warm cache (304s);
- the live view's time from navigation to the first plotted sample;
- the page's JS heap (after a forced GC) at the start and every minute of the run;
- the lag from the newest sample's arrival to the frame that drew it (p50, p99, max) and
  how far the drawn tick trails the received one.

    cargo build --release && .venv/bin/python tests/browser/live_soak.py --minutes 10

Prints a table and one JSON line; see BENCHMARKS.md.
"""

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from playwright.sync_api import expect, sync_playwright

sys.path.insert(0, str(Path(__file__).parent))
from dashboard import FLAGS  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def start_gateway(binary, data):
    proc = subprocess.Popen(
        [binary, "--listen", "127.0.0.1:0", "--data-dir", data, "--zenoh-listen", "off"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env={"RIG_GATEWAY_LOG": "warn"})
    deadline = time.monotonic() + 60
    for line in proc.stdout:
        m = re.match(r"listening on (\S+)", line)
        if m:
            return proc, m.group(1)
        if time.monotonic() > deadline:
            break
    proc.kill()
    raise SystemExit("the gateway did not say where it listens")


def cli(binary, data, *args):
    return subprocess.run([binary, *args, "--data-dir", data], check=True, capture_output=True, text=True,
                          env={"RIG_GATEWAY_LOG": "error"}).stdout.strip()


def percentile(hist, q):
    total = sum(hist)
    if total == 0:
        return None
    k = q * total
    acc = 0
    for ms, n in enumerate(hist):
        acc += n
        if acc >= k:
            return ms
    return len(hist) - 1


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--binary", default=str(ROOT / "target/release/rig-gateway"))
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    a = ap.parse_args()
    seconds = min(600.0, a.minutes * 60)
    data = tempfile.mkdtemp(prefix="rig-gw-soak-")
    proc, base = start_gateway(a.binary, data)
    out = {"minutes": seconds / 60}
    try:
        password = cli(a.binary, data, "user", "add", "ada", "--role", "student").rsplit(" ", 1)[1]
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=a.chromium, headless=True, args=FLAGS)
            ctx = browser.new_context(viewport={"width": 1280, "height": 900})
            page = ctx.new_page()
            errors = []
            page.on("console", lambda m: m.type == "error" and not m.text.startswith("Failed to load resource: the server responded with a status of 401") and errors.append(m.text))
            cdp = ctx.new_cdp_session(page)
            cdp.send("Network.enable")
            sizes = {}
            cdp.on("Network.loadingFinished", lambda e: sizes.__setitem__(e["requestId"], e["encodedDataLength"]))
            page.goto(base + "/login")
            page.get_by_label("User name").fill("ada")
            page.get_by_label("Password").fill(password)
            page.get_by_role("button", name="Log in").click()
            expect(page.locator("h1")).to_have_text("Rigs")
            # First load of / with an empty cache, then a warm reload.
            for label, clear in [("cold", True), ("warm", False)]:
                if clear:
                    cdp.send("Network.clearBrowserCache")
                sizes.clear()
                page.goto(base + "/", wait_until="commit")
                # From navigation start: the rig cards drawn (checked every frame), the load event.
                drawn = page.wait_for_function(
                    "() => document.querySelectorAll('#rigs .card').length > 0 && performance.now()", polling="raf").json_value()
                page.wait_for_load_state("networkidle")
                nav = page.evaluate("() => performance.getEntriesByType('navigation')[0].toJSON()")
                out[f"first_load_{label}"] = {"bytes": sum(sizes.values()), "requests": len(sizes),
                                              "load_event_ms": round(nav["loadEventEnd"], 1),
                                              "rigs_drawn_ms": round(drawn, 1)}
            # A realtime run as long as the soak, then the live view, cold.
            r = page.evaluate("""async (secs) => (await fetch('/api/v1/experiments', {method: 'POST',
                headers: {'content-type': 'application/json'}, body: JSON.stringify({rig: 'sim', pacing: 'realtime',
                duration_s: secs, payload: {mass_kg: 0}})})).json()""", seconds)
            cdp.send("Network.clearBrowserCache")
            page.goto(base + "/live/sim")
            page.wait_for_function("() => window.__live && window.__live.firstDraw !== null", timeout=60_000)
            out["first_plotted_sample_ms"] = round(page.evaluate(
                "() => window.__live.firstDraw - performance.getEntriesByType('navigation')[0].startTime"), 1)
            heap = []
            t_start = time.monotonic()

            def sample():
                cdp.send("HeapProfiler.collectGarbage")
                h = cdp.send("Runtime.getHeapUsage")
                s = page.evaluate("() => ({received: window.__live.received, newest: window.__live.newestTick, drawn: window.__live.drawnTick, draws: window.__live.draws})")
                heap.append({"t_s": round(time.monotonic() - t_start), "heap_mb": round(h["usedSize"] / 2**20, 2),
                             "received": s["received"], "trail_ticks": s["newest"] - s["drawn"], "draws": s["draws"]})
                print(f"  t={heap[-1]['t_s']:>4} s  heap {heap[-1]['heap_mb']:6.2f} MB  samples {s['received']:>7}  "
                      f"drawn tick trails by {heap[-1]['trail_ticks']}", file=sys.stderr)

            sample()
            next_at = 60
            while time.monotonic() - t_start < seconds - 2:
                time.sleep(1)
                if time.monotonic() - t_start >= next_at:
                    sample()
                    next_at += 60
            sample()
            hist = page.evaluate("() => Array.from(window.__live.lagHist)")
            out["heap"] = heap
            out["heap_start_mb"] = heap[0]["heap_mb"]
            out["heap_end_mb"] = heap[-1]["heap_mb"]
            out["heap_max_mb"] = max(h["heap_mb"] for h in heap)
            out["lag_ms"] = {"p50": percentile(hist, 0.5), "p99": percentile(hist, 0.99),
                             "max": max((i for i, n in enumerate(hist) if n), default=None), "draws": sum(hist)}
            out["samples_received"] = heap[-1]["received"]
            out["max_trail_ticks"] = max(h["trail_ticks"] for h in heap)
            out["experiment"] = r.get("id")
            out["console_errors"] = errors
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
