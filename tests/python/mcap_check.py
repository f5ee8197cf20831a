#!/usr/bin/env python3
"""The MCAP exports read back by the `mcap` package (PyPI, Foxglove's reader), nothing of
the gateway's: an experiment's file (message count equal to its sample count, the schema,
the `experiment` metadata record with its request, gains and metrics, log times from `t`)
and a booked session's (every run of the slot, a channel each, and the `session` record; a
run from before the slot is not in it). Prints one JSON line; exit 0 only on success.
"""
import argparse
import datetime
import io
import json
import os
import sys
import urllib.request

from mcap.reader import make_reader


def call(url, token, method="GET", path="", body=None):
    data = json.dumps(body).encode() if body is not None else None
    h = {"authorization": f"Bearer {token}", "content-type": "application/json"}
    with urllib.request.urlopen(urllib.request.Request(url + path, data=data, method=method, headers=h),
                                timeout=120) as r:
        return r.read(), r.headers


def run(url, token, **req):
    accepted = json.loads(call(url, token, "POST", "/api/v1/experiments", {"rig": "sim", **req})[0])
    e = json.loads(call(url, token, path=f"/api/v1/experiments/{accepted['id']}?wait=60")[0])
    assert e["status"] == "succeeded", e
    return e


def read(raw):
    r = make_reader(io.BytesIO(raw))
    summary = r.get_summary()
    msgs = [(ch.topic, m.log_time, m.sequence, json.loads(m.data), sc.name, sc.encoding)
            for sc, ch, m in r.iter_messages()]
    meta = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
    return summary, msgs, meta


def start_ns(e):
    t = datetime.datetime.fromisoformat(e["started_at"].replace("Z", "+00:00"))
    return int(t.timestamp()) * 10**9 + t.microsecond * 1000


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--token", default=os.environ.get("RIG_GATEWAY_TOKEN"))
    a = ap.parse_args()
    checks = {}
    before = run(a.url, a.token, duration_s=0.5, payload={"mass_kg": 0.3})
    raw, headers = call(a.url, a.token, path=f"/api/v1/experiments/{before['id']}/samples?format=mcap")
    summary, msgs, meta = read(raw)
    exp_meta = dict(meta).get("experiment", {})
    checks["content_type"] = headers.get("content-type") == "application/x-mcap"
    checks["count"] = len(msgs) == before["sample_count"] == summary.statistics.message_count == 250
    checks["schema"] = all(m[4] == "rig_gateway.Sample" and m[5] == "jsonschema" for m in msgs)
    checks["topic"] = {m[0] for m in msgs} == {f"/experiments/{before['id']}/samples"}
    checks["in_order"] = [m[2] for m in msgs] == list(range(250))
    t0 = start_ns(before)
    checks["log_time_from_t"] = all(abs(lt - (t0 + round(s["t"] * 1e9))) <= 1000 for _, lt, _, s, _, _ in msgs)
    checks["metadata"] = json.loads(exp_meta.get("payload", "{}")).get("mass_kg") == 0.3 \
        and "kc" in json.loads(exp_meta.get("gains", "{}")) \
        and "kp" in json.loads(exp_meta.get("derived_gains", "{}")) \
        and json.loads(exp_meta.get("metrics", "{}")).get("overshoot_pct") == before["metrics"]["overshoot_pct"] \
        and json.loads(exp_meta.get("request", "{}"))["duration_s"] == 0.5
    checks["chunk_indexed"] = len(summary.chunk_indexes) >= 1

    now = datetime.datetime.now(datetime.timezone.utc)
    end = now + datetime.timedelta(minutes=5)
    booking = json.loads(call(a.url, a.token, "POST", "/api/v1/bookings", {
        "rig": "sim", "start": now.isoformat().replace("+00:00", "Z"),
        "end": end.isoformat().replace("+00:00", "Z")})[0])
    runs = [run(a.url, a.token, duration_s=0.4), run(a.url, a.token, duration_s=0.6, controller="pd")]
    raw, headers = call(a.url, a.token, path=f"/api/v1/bookings/{booking['id']}/samples?format=mcap")
    summary, msgs, meta = read(raw)
    topics = sorted({m[0] for m in msgs})
    session = dict(meta).get("session", {})
    checks["session_count"] = len(msgs) == sum(r["sample_count"] for r in runs) == 500
    checks["session_channels"] = topics == sorted(f"/experiments/{r['id']}/samples" for r in runs)
    checks["session_metadata"] = session.get("booking") == str(booking["id"]) \
        and session.get("experiments") == ",".join(str(r["id"]) for r in runs) \
        and [n for n, _ in meta].count("experiment") == 2
    checks["session_disposition"] = f"session-{booking['id']}.mcap" in headers.get("content-disposition", "")
    ok = all(checks.values())
    print(json.dumps({"ok": ok, "checks": checks, "session_messages": len(msgs), "topics": topics}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
