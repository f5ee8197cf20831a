#!/usr/bin/env python3
"""Interop check of /api/v1/foxglove with a client written here from the published spec
(github.com/foxglove/ws-protocol, docs/spec.md) on websockets (PyPI), none of the gateway's
code: serverInfo, advertise, subscribe, binary Message Data frames (opcode 0x01, u32
subscription id, u64 timestamp, payload; little-endian).

Connects with the given subprotocol, checks the handshake and the advertised channels and
schemas, subscribes to the rig's samples and events, runs a realtime experiment through
the HTTP API, and checks that every one of its samples arrives, one message each, in order,
with a tick timestamp that grows and lies near now, and that the finished event arrives on
the events channel. Also checks that a connection offering no Foxglove subprotocol is
refused with problem+json. Prints one JSON line; exit 0 only on success.
"""
import argparse
import json
import os
import struct
import sys
import time
import urllib.request

from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect


def refused_without_subprotocol(ws_url, auth):
    try:
        with connect(ws_url, additional_headers=auth):
            return None
    except InvalidStatus as e:
        body = json.loads(e.response.body or b"{}")
        return {"status": e.response.status_code, "detail": body.get("detail", "")}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--rig", default="sim")
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--subprotocol", default="foxglove.websocket.v1")
    ap.add_argument("--query-token", action="store_true", help="authenticate with ?token= instead of a header")
    ap.add_argument("--token", default=os.environ.get("RIG_GATEWAY_TOKEN"))
    a = ap.parse_args()
    auth = {"authorization": f"Bearer {a.token}"}
    ws_url = a.url.replace("http://", "ws://") + "/api/v1/foxglove"
    refused = refused_without_subprotocol(ws_url, auth)
    headers = {} if a.query_token else auth
    url = ws_url + (f"?token={a.token}" if a.query_token else "")
    with connect(url, subprotocols=[a.subprotocol], additional_headers=headers, max_size=2**24) as ws:
        chosen = ws.subprotocol
        info = json.loads(ws.recv(timeout=10))
        assert info["op"] == "serverInfo", info
        adv = json.loads(ws.recv(timeout=10))
        assert adv["op"] == "advertise", adv
        by_topic = {c["topic"]: c for c in adv["channels"]}
        samples_ch = by_topic[f"/rigs/{a.rig}/samples"]
        events_ch = by_topic[f"/rigs/{a.rig}/events"]
        schema = json.loads(samples_ch["schema"])
        schema_ok = samples_ch["encoding"] == "json" and samples_ch["schemaEncoding"] == "jsonschema" \
            and {"theta_m", "gamma_c", "theta_t_est", "tick", "seq"} <= set(schema["properties"])
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 10, "channelId": samples_ch["id"]}, {"id": 11, "channelId": events_ch["id"]}]}))
        body = json.dumps({"rig": a.rig, "pacing": "realtime", "duration_s": a.duration}).encode()
        req = urllib.request.Request(f"{a.url}/api/v1/experiments", data=body,
                                     headers={"content-type": "application/json", **auth})
        exp = json.loads(urllib.request.urlopen(req, timeout=60).read())["id"]
        seqs, stamps, ticks, finished, statuses, other_subs = [], [], [], None, [], 0
        deadline = time.time() + a.duration + 30
        while finished is None and time.time() < deadline:
            m = ws.recv(timeout=10)
            if isinstance(m, str):
                statuses.append(json.loads(m))
                continue
            assert m[0] == 0x01, m[:1]
            sub, ts = struct.unpack_from("<IQ", m, 1)
            payload = json.loads(m[13:])
            if sub == 10:
                if payload.get("experiment") == exp:
                    seqs.append(payload["seq"])
                    stamps.append(ts)
                    ticks.append(payload["tick"])
            elif sub == 11:
                if payload.get("experiment") == exp and payload.get("event") == "finished":
                    finished = payload
            else:
                other_subs += 1
    want = round(a.duration / 0.002)
    now_ns = time.time_ns()
    stamps_ok = bool(stamps) and all(b > a_ for a_, b in zip(stamps, stamps[1:])) \
        and abs(now_ns - stamps[-1]) < 60e9
    ticks_ok = ticks == list(range(ticks[0], ticks[0] + len(ticks))) if ticks else False
    lag = [s for s in statuses if s.get("op") == "status" and "fell behind" in s.get("message", "")]
    ok = chosen == a.subprotocol and schema_ok and finished is not None and finished["status"] == "succeeded" \
        and seqs == list(range(want)) and stamps_ok and ticks_ok and not lag and other_subs == 0 \
        and refused is not None and refused["status"] == 400 and "foxglove.websocket.v1" in refused["detail"]
    print(json.dumps({"ok": ok, "subprotocol": chosen, "experiment": exp, "samples": len(seqs),
                      "in_order": seqs == sorted(seqs), "stamps_ok": stamps_ok, "ticks_ok": ticks_ok,
                      "schema_ok": schema_ok, "statuses": statuses, "refused": refused,
                      "status": finished and finished["status"], "server": info.get("name")}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
