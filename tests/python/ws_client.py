#!/usr/bin/env python3
"""Interop check with a WebSocket client nobody here wrote: websockets (PyPI).

Subscribes to a rig's full-rate JSON stream and its events on /api/v1/ws, runs a realtime
experiment through the HTTP API, and checks that every sample of it arrives, in order, and
that the finished event carries the metrics. Prints one JSON line; exit 0 only on success.
"""
import argparse
import json
import os
import sys
import time
import urllib.request

from websockets.sync.client import connect


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--rig", default="sim")
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--token", default=os.environ.get("RIG_GATEWAY_TOKEN"),
                    help="API token (rig-gateway token create); default $RIG_GATEWAY_TOKEN")
    a = ap.parse_args()
    auth = {"authorization": f"Bearer {a.token}"} if a.token else {}
    ws_url = a.url.replace("http://", "ws://") + "/api/v1/ws"
    with connect(ws_url, additional_headers=auth) as ws:
        ws.send(json.dumps({"op": "subscribe", "rig": a.rig, "rate_hz": 500, "format": "json", "events": True}))
        ack = json.loads(ws.recv(timeout=10))
        assert ack["type"] == "subscribed", ack
        body = json.dumps({"rig": a.rig, "pacing": "realtime", "duration_s": a.duration}).encode()
        req = urllib.request.Request(f"{a.url}/api/v1/experiments", data=body, headers={"content-type": "application/json", **auth})
        exp = json.loads(urllib.request.urlopen(req, timeout=60).read())["id"]
        seqs, finished, lag = [], None, 0
        deadline = time.time() + a.duration + 30
        while finished is None and time.time() < deadline:
            m = json.loads(ws.recv(timeout=10))
            if m["type"] == "samples":
                seqs.extend(s["seq"] for s in m["samples"] if s["experiment"] == exp)
            elif m["type"] == "event" and m["event"] == "finished" and m.get("experiment") == exp:
                finished = m
            elif m["type"] == "lag":
                lag += m.get("dropped_frames", 0)
    want = round(a.duration / 0.002)
    ok = finished is not None and finished["status"] == "succeeded" and seqs == list(range(want)) and lag == 0 \
        and finished["detail"]["metrics"]["peak_voltage_v"] > 0
    print(json.dumps({"ok": ok, "experiment": exp, "samples": len(seqs), "in_order": seqs == sorted(seqs), "lag": lag,
                      "status": finished and finished["status"]}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
