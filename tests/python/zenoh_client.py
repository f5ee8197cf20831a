#!/usr/bin/env python3
"""Interop check with a Zenoh client nobody here wrote: eclipse-zenoh (PyPI).

Subscribes to <prefix>/rigs/<rig>/telemetry, runs a realtime experiment through the HTTP API,
checks that it receives the experiment's samples live, then fetches the stored record and
its samples through the queryable <prefix>/rigs/<rig>/experiments/**.
Prints one JSON line with what it saw; exit code 0 only if everything checked out.
"""
import argparse
import hashlib
import hmac
import json
import os
import queue
import sys
import time
import urllib.request

import zenoh


TOKEN = os.environ.get("RIG_GATEWAY_TOKEN")
CAP = {}  # the capability for the experiment read back (POST /api/v1/zenoh/capabilities)


def http(method, url, body=None):
    data = json.dumps(body).encode() if body is not None else None
    headers = {"content-type": "application/json"}
    if TOKEN:
        headers["authorization"] = f"Bearer {TOKEN}"
    req = urllib.request.Request(url, data=data, method=method, headers=headers)
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())


def sel(key, params=""):
    """A selector for the queryable: the stored records need a capability (?cap=), never a token."""
    parts = [f"cap={CAP['capability']}"] if CAP else []
    if params:
        parts.append(params)
    return f"{key}?{';'.join(parts)}" if parts else key


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--endpoint", required=True, help="tcp/127.0.0.1:PORT of the gateway's Zenoh listener")
    ap.add_argument("--url", required=True, help="the gateway's HTTP base URL")
    ap.add_argument("--rig", default="sim")
    ap.add_argument("--prefix", default="lab")
    ap.add_argument("--duration", type=float, default=1.0)
    a = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([a.endpoint]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    frames = queue.Queue()
    sub = session.declare_subscriber(f"{a.prefix}/rigs/{a.rig}/telemetry", lambda s: frames.put(s.payload.to_bytes()))
    # Wait until live frames flow (the rig streams idle samples too).
    deadline = time.time() + 20
    first = None
    while first is None and time.time() < deadline:
        try:
            first = json.loads(frames.get(timeout=1.0))
        except queue.Empty:
            pass
    if first is None:
        print(json.dumps({"ok": False, "why": "no telemetry frame within 20 s"}))
        return 1

    acc = http("POST", f"{a.url}/api/v1/experiments", {"rig": a.rig, "pacing": "realtime", "duration_s": a.duration})
    exp = acc["id"]
    want = round(a.duration / 0.002)
    seqs = []
    deadline = time.time() + a.duration + 30
    while (not seqs or seqs[-1] < want - 1) and time.time() < deadline:
        try:
            f = json.loads(frames.get(timeout=1.0))
        except queue.Empty:
            continue
        assert f["v"] == 1 and f["type"] == "samples" and f["rig"] == a.rig, f
        seqs.extend(s["seq"] for s in f["samples"] if s["experiment"] == exp)

    CAP.update(http("POST", f"{a.url}/api/v1/zenoh/capabilities", {"experiment": exp}))
    reply_key = bytes.fromhex(CAP["reply_key"])

    def genuine(sample, selector):
        """The gateway signs each answer: its attachment is HMAC-SHA256 of the selector asked,
        a newline and the payload (so another query's answer does not pass)."""
        msg = selector.encode() + b"\n" + sample.payload.to_bytes()
        mac = hmac.new(reply_key, msg, hashlib.sha256).hexdigest()
        return sample.attachment is not None and hmac.compare_digest(sample.attachment.to_string(), mac)

    unsigned = 0
    # Wait for the experiment to be stored, then fetch it through the queryable.
    deadline = time.time() + 30
    rec = None
    while time.time() < deadline:
        record_selector = sel(f"{a.prefix}/rigs/{a.rig}/experiments/{exp}")
        replies = list(session.get(record_selector, timeout=10.0))
        oks = [r.ok for r in replies if r.ok is not None]
        unsigned += sum(1 for o in oks if not genuine(o, record_selector))
        if oks:
            rec = json.loads(oks[0].payload.to_string())
            if rec["status"] not in ("queued", "running"):
                break
        time.sleep(0.2)
    replies = list(session.get(sel(f"{a.prefix}/rigs/{a.rig}/experiments/{exp}/samples"), timeout=30.0))
    oks = [r.ok for r in replies if r.ok is not None]
    stored = json.loads(oks[0].payload.to_string()) if oks else {"samples": [], "metadata": {}}
    # The same record a page at a time (selector parameters offset and limit).
    paged, offset = [], 0
    while offset is not None and len(paged) <= want:
        page_size = max(1, want // 3)
        replies = list(session.get(
            sel(f"{a.prefix}/rigs/{a.rig}/experiments/{exp}/samples", f"offset={offset};limit={page_size}"),
            timeout=30.0))
        oks = [r.ok for r in replies if r.ok is not None]
        if not oks:
            break
        page = json.loads(oks[0].payload.to_string())
        paged.extend(page["samples"])
        offset = page["next_offset"]
    # A bad parameter is answered with an error naming it.
    replies = list(session.get(sel(f"{a.prefix}/rigs/{a.rig}/experiments/{exp}/samples", "limit=0"), timeout=30.0))
    errs = [r.err.payload.to_string() for r in replies if r.err is not None]
    # Without a capability the stored record is not served: an anonymous peer learns nothing.
    replies = list(session.get(f"{a.prefix}/rigs/{a.rig}/experiments/{exp}", timeout=10.0))
    anon_oks = [r for r in replies if r.ok is not None]
    anon_errs = [r.err.payload.to_string() for r in replies if r.err is not None]
    sub.undeclare()
    session.close()

    # Live telemetry may drop under load (congestion control Drop), only when Zenoh's queue
    # is full: nearly all of it (more than 95 %) arrives, in order, and the stored record, fetched
    # through the queryable, is complete.
    ok = (
        len(seqs) > want * 95 // 100
        and all(a < b for a, b in zip(seqs, seqs[1:]))
        and rec is not None
        and rec["status"] == "succeeded"
        and len(stored["samples"]) == want
        and [s["seq"] for s in stored["samples"]] == list(range(want))
        and stored["metadata"].get("experiment") == exp
        and paged == stored["samples"]
        and len(errs) == 1 and errs[0].startswith("limit: must be an integer in [1, ")
        and not anon_oks and len(anon_errs) == 1 and "capability" in anon_errs[0]
        and unsigned == 0
    )
    print(json.dumps({
        "ok": ok,
        "experiment": exp,
        "live_samples": len(seqs),
        "status": rec and rec["status"],
        "stored_samples": len(stored["samples"]),
        "paged_samples": len(paged),
        "errors": errs,
        "anonymous_errors": anon_errs,
        "settling_time_s": rec and rec.get("metrics", {}).get("settling_time_s"),
    }))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
