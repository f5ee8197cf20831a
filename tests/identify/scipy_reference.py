"""Bench (not a test): the gateway's identification beside an outside implementation on the
same records (issue 26). Starts its own gateway (the release binary) on a loopback port with a
fresh data directory, records as batch jobs

- the experiment the gateway designs (standard) at 0, 0.15 and 0.3 kg, N seeds each, and
- the paper's noise input (PD, 120 s, 0.02 rad RMS, 0.3-25 Hz), the same seeds,

then identifies each record twice: with `POST /api/v1/analysis/identify` (timed from here,
reading the record included), and with a reference written on numpy/scipy alone from the
record's CSV: for a periodic record the period-averaged FFT with its standard deviation and
`scipy.optimize.least_squares` on the same modal model (three modes, a feed-through and an
s^2 term, weighted by 1/std), started from peak picking; for a noise record
`scipy.signal.csd`/`welch` (H1, Hann, 8192 points) and the same fit weighted by the
coherence. Accuracy is against `GET /api/v1/model` (the arm the gateway simulates).

    .venv/bin/pip install scipy==1.14.1
    cargo build --release && .venv/bin/python tests/identify/scipy_reference.py --seeds 4

Prints a table and one JSON line; see BENCHMARKS.md, "Identification".
"""

import argparse
import io
import json
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
from scipy import optimize, signal

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "browser"))
from live_soak import cli, start_gateway  # noqa: E402

FS = 500.0


def api(base, token, method, path, body=None):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(base + path, data=data, method=method,
                                 headers={"authorization": f"Bearer {token}", "content-type": "application/json"})
    with urllib.request.urlopen(req, timeout=300) as r:
        raw = r.read()
        return json.loads(raw) if r.headers.get("content-type", "").startswith("application/json") else raw.decode()


def run(base, token, request):
    e = api(base, token, "POST", "/api/v1/experiments", request)
    while e["status"] not in ("succeeded", "failed", "aborted", "cancelled"):
        e = api(base, token, "GET", f"/api/v1/experiments/{e['id']}?wait=30")
    assert e["status"] == "succeeded", e
    return e


def samples(base, token, eid):
    text = api(base, token, "GET", f"/api/v1/experiments/{eid}/samples?format=csv&header=none")
    a = np.genfromtxt(io.StringIO(text), delimiter=",", names=True)
    return a["theta_m"], a["gamma_c"]


def sensor(w, gain, wc):
    s = 1j * w
    return gain * wc * wc / (s * s + np.sqrt(2) * wc * s + wc * wc)


def model_f(params, w, n):
    """G2 / s^2 in the gateway's form: J + e s^2 + sum (b1 s + b0) / (s^2 + 2 z w s + w^2)."""
    s = 1j * w
    out = params[0] + params[1] * s * s
    for i in range(n):
        wi, zi, b0, b1 = params[2 + 4 * i: 6 + 4 * i]
        out = out + (b1 * s + b0) / (s * s + 2 * zi * wi * s + wi * wi)
    return out


def fit(w, f, weight, n, guess_w):
    """Weighted least squares of the modal model, started from the peaks found."""
    x0 = [0.01, 0.0]
    for wi in guess_w[:n]:
        x0 += [wi, 0.01, 1.0, 0.0]
    # Residues from a linear solve at the start poles.
    def resid(p):
        r = (model_f(p, w, n) - f) * weight
        return np.concatenate([r.real, r.imag])
    scale = np.ones(len(x0))
    for i in range(n):
        scale[2 + 4 * i] = max(guess_w[i], 1.0)
    sol = optimize.least_squares(resid, x0, x_scale=scale, method="lm", max_nfev=4000)
    modes = sorted([(sol.x[2 + 4 * i], abs(sol.x[3 + 4 * i])) for i in range(n)])
    return [(wi / (2 * np.pi), zi) for wi, zi in modes]


def peaks(w, mag, lo, hi, n):
    """The n largest local maxima of |F| in the band (rad/s)."""
    idx = signal.find_peaks(np.log(mag))[0]
    idx = [i for i in idx if lo <= w[i] <= hi]
    idx = sorted(idx, key=lambda i: -mag[i])[:n]
    return sorted(w[i] for i in idx)


def reference_periodic(u, y, traj, gain, wc):
    T, settle = traj["period_s"], traj["settle_s"]
    per, skip = int(round(T * FS)), int(round(settle * FS))
    P = (len(u) - skip) // per
    U = np.fft.rfft(np.reshape(u[skip: skip + P * per], (P, per)), axis=1)
    Y = np.fft.rfft(np.reshape(y[skip: skip + P * per], (P, per)), axis=1)
    k = np.arange(U.shape[1])
    fk = k / T
    # The excited lines: where the input stands far above its median (the reference does not
    # know the gateway's line rule).
    pu = np.abs(U.mean(axis=0)) ** 2
    band = (fk >= traj["f_lo_hz"]) & (fk <= traj["f_hi_hz"])
    lines = band & (pu > 1e3 * np.median(pu[band]))
    G = Y.mean(axis=0)[lines] / U.mean(axis=0)[lines]
    var = ((Y[:, lines] - G * U[:, lines]).__abs__() ** 2).sum(axis=0) / (P - 1) / (P * np.abs(U.mean(axis=0)[lines]) ** 2)
    w = 2 * np.pi * fk[lines]
    sc = (1j * w) ** 2 * sensor(w, gain, wc)
    f = G / sc
    weight = np.abs(sc) / np.sqrt(var)
    guess = peaks(w, np.abs(f), w[0], w[-1], 3)
    return fit(w, f, weight, 3, guess)


def reference_welch(u, y, gain, wc, band=(0.3, 25.0)):
    fr, puy = signal.csd(u, y, fs=FS, window="hann", nperseg=8192)
    _, puu = signal.welch(u, fs=FS, window="hann", nperseg=8192)
    _, coh = signal.coherence(u, y, fs=FS, window="hann", nperseg=8192)
    H = puy / puu
    sel = (fr >= band[0]) & (fr <= band[1])
    w = 2 * np.pi * fr[sel]
    sc = (1j * w) ** 2 * sensor(w, gain, wc)
    f = H[sel] / sc
    weight = np.sqrt(coh[sel]) / np.abs(f)
    guess = peaks(w, np.abs(f), w[0], w[-1], 3)
    return fit(w, f, weight, 3, guess)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--binary", default=str(ROOT / "target/release/rig-gateway"))
    ap.add_argument("--seeds", type=int, default=4)
    a = ap.parse_args()
    data = tempfile.mkdtemp(prefix="rig-gw-identify-")
    proc, base = start_gateway(a.binary, data)
    rows = []
    try:
        cli(a.binary, data, "user", "add", "ada", "--role", "student")
        token = cli(a.binary, data, "token", "create", "--user", "ada").split()[-1]
        for mass in (0.0, 0.15, 0.3):
            truth = api(base, token, "GET", f"/api/v1/model?payload_kg={mass}")["modes"][:3]
            for seed in range(1, a.seeds + 1):
                d = api(base, token, "POST", "/api/v1/analysis/identification-design",
                        {"payload": {"mass_kg": mass}, "quality": "standard", "seed": seed})
                noise = {"rig": "sim", "controller": "pd", "duration_s": 120, "seed": seed, "payload": {"mass_kg": mass},
                         "trajectory": {"kind": "noise", "rms_rad": 0.02, "f_lo_hz": 0.3, "f_hi_hz": 25}}
                for kind, req in (("designed", d["request"]), ("noise", noise)):
                    e = run(base, token, req)
                    t0 = time.perf_counter()
                    m = api(base, token, "POST", "/api/v1/analysis/identify", {"experiment": e["id"]})
                    t_gw = time.perf_counter() - t0
                    u, y = samples(base, token, e["id"])
                    # The strain bridge as the gateway's model has it (gauge gain 1 at the
                    # defaults, 300 Hz Butterworth).
                    gain, wc = 1.0, 2 * np.pi * 300.0
                    t0 = time.perf_counter()
                    try:
                        ref = (reference_periodic(u, y, req["trajectory"], gain, wc) if kind == "designed"
                               else reference_welch(u, y, gain, wc))
                    except Exception as x:  # a reference that fails is a figure too
                        ref = []
                        print(f"reference failed: {x}", file=sys.stderr)
                    t_ref = time.perf_counter() - t0

                    def errors(found):
                        out = []
                        for t in truth:
                            if not found:
                                out.append((float("inf"), float("inf")))
                                continue
                            f, z = min(found, key=lambda fz: abs(fz[0] - t["frequency_hz"]))
                            out.append((abs(f - t["frequency_hz"]) / t["frequency_hz"],
                                        abs(z - t["damping_ratio"]) / t["damping_ratio"]))
                        return out
                    gw_modes = [(x["frequency_hz"], x["damping_ratio"]) for x in m["modes"]]
                    rows.append({"kind": kind, "mass": mass, "seed": seed, "gateway": errors(gw_modes),
                                 "reference": errors(ref), "t_gateway_s": t_gw, "t_reference_s": t_ref,
                                 "reliable": m["reliable"]})
                    r = rows[-1]
                    print(f"{kind:8} {mass:4} kg seed {seed}: gateway f {max(e[0] for e in r['gateway']) * 100:7.3f} % "
                          f"zeta {max(e[1] for e in r['gateway']) * 100:6.1f} % ({t_gw * 1e3:5.0f} ms, reliable {m['reliable']}); "
                          f"reference f {max(e[0] for e in r['reference']) * 100:7.3f} % zeta {max(e[1] for e in r['reference']) * 100:6.1f} % "
                          f"({t_ref * 1e3:5.0f} ms)", file=sys.stderr)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    summary = {}
    for kind in ("designed", "noise"):
        rs = [r for r in rows if r["kind"] == kind]
        for who in ("gateway", "reference"):
            fe = [max(e[0] for e in r[who]) for r in rs]
            ze = [max(e[1] for e in r[who]) for r in rs]
            summary[f"{kind}_{who}"] = {
                "records": len(rs),
                "worst_f_pct": round(100 * max(fe), 4), "median_f_pct": round(100 * statistics.median(fe), 4),
                "worst_zeta_pct": round(100 * max(ze), 2), "median_zeta_pct": round(100 * statistics.median(ze), 2),
                "within_1pct_25pct": sum(1 for f, z in zip(fe, ze) if f <= 0.01 and z <= 0.25),
                "median_ms": round(1e3 * statistics.median(r[f"t_{who}_s"] for r in rs), 1),
            }
        summary[f"{kind}_reliable"] = sum(1 for r in rs if r["reliable"])
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
