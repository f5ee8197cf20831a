#!/usr/bin/env python3
"""Reproduces the comparison of the paper's Figs. 7 and 8 (Pereira, Aphale, Feliu,
Moheimani) on the simulated rig, through the gateway's HTTP API.

The paper moves the arm along a 4th-order Bezier reference to 0.5 rad in 1 s, with no
payload and with 0.3 kg at the tip, and compares the joint angle (Fig. 7) and the coupling
torque (Fig. 8) without the outer loop (the inner PD joint loop alone: "open loop") and with
Integral Resonant Control. Here that is four batch experiments; the script prints a table of
their metrics, saves the two figures when matplotlib is installed, and prints one JSON line
with the figures the paper's text states (IRC cancels the vibration at both payloads; the
heavier payload settles later).

    RIG_GATEWAY_TOKEN=rgw_... python fig7_8.py --url http://127.0.0.1:8080 --out figs/
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

import numpy as np

from rig_gateway import Client, Samples

PAYLOADS = (0.0, 0.3)
CONTROLLERS = ("pd", "irc")


def request(rig: str, controller: str, mass: float) -> dict[str, Any]:
    return {
        "rig": rig,
        "controller": controller,
        "trajectory": {"kind": "bezier", "order": 4, "target_rad": 0.5, "duration_s": 1.0},
        "payload": {"mass_kg": mass},
        "duration_s": 8.0,
        "pacing": "batch",
    }


def vibration(s: Samples, after_s: float = 1.0) -> float:
    """RMS of the coupling torque after the reference has arrived (the residual vibration)."""
    late = s.t >= after_s
    g = s.gamma_c[late]
    return float(np.sqrt(np.mean((g - g.mean()) ** 2)))


def plot(runs: dict[tuple[str, float], tuple[dict[str, Any], Samples]], out: str) -> list[str]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no figures (pip install rig-gateway-client[plot])", file=sys.stderr)
        return []
    os.makedirs(out, exist_ok=True)
    files = []
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ref = runs[("irc", 0.0)][1]
    ax.plot(ref.t, ref.theta_t_ref, ":", color="k", label="reference")
    for mass, style in zip(PAYLOADS, ("-", "--")):
        s = runs[("irc", mass)][1]
        ax.plot(s.t, s.theta_m, style, label=f"$M_P$ = {mass} kg")
    ax.set(xlabel="t (s)", ylabel=r"$\theta_m$ (rad)", title="Fig. 7: joint angle with IRC")
    ax.legend()
    fig.tight_layout()
    files.append(os.path.join(out, "fig7_joint_angle.png"))
    fig.savefig(files[-1], dpi=120)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), sharey=True)
    for ax, mass, tag in zip(axes, PAYLOADS, "ab"):
        for controller, style, label in (("pd", "--", "open loop (PD)"), ("irc", "-", "closed loop (IRC)")):
            s = runs[(controller, mass)][1]
            ax.plot(s.t, s.gamma_c, style, label=label)
        ax.set(xlabel="t (s)", title=f"Fig. 8({tag}): $M_P$ = {mass} kg")
        ax.legend()
    axes[0].set_ylabel(r"$\Gamma_c$ (N m)")
    fig.tight_layout()
    files.append(os.path.join(out, "fig8_coupling_torque.png"))
    fig.savefig(files[-1], dpi=120)
    return files


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", default=None, help="gateway URL (default $RIG_GATEWAY_URL or http://127.0.0.1:8080)")
    ap.add_argument("--token", default=None, help="API token (default $RIG_GATEWAY_TOKEN)")
    ap.add_argument("--rig", default="sim")
    ap.add_argument("--out", default="figs", help="folder for the PNG figures")
    a = ap.parse_args()
    c = Client(a.url, a.token)
    runs: dict[tuple[str, float], tuple[dict[str, Any], Samples]] = {}
    for controller in CONTROLLERS:
        for mass in PAYLOADS:
            e = c.run(request(a.rig, controller, mass))
            runs[(controller, mass)] = (e, c.samples(e["id"]))
    print(f"{'controller':>10} {'M_P kg':>7} {'overshoot %':>12} {'settling s':>11} {'residual Gc rms':>16} {'final err rad':>14}")
    table = {}
    for (controller, mass), (e, s) in runs.items():
        m = e["metrics"]
        final_err = float(abs(s.theta_m[-1] - 0.5))
        table[f"{controller}@{mass}"] = {"experiment": e["id"], "vibration_nm": vibration(s),
                                         "settling_time_s": m.get("settling_time_s"),
                                         "overshoot_pct": m.get("overshoot_pct"), "final_error_rad": final_err}
        settle = m.get("settling_time_s")
        print(f"{controller:>10} {mass:7.1f} {m.get('overshoot_pct', float('nan')):12.2f} "
              f"{settle if settle is not None else float('nan'):11.3f} {vibration(s):16.5f} {final_err:14.5f}")
    files = plot(runs, a.out)
    damped = all(table[f"irc@{m}"]["vibration_nm"] < 0.5 * table[f"pd@{m}"]["vibration_nm"] for m in PAYLOADS)
    s0, s3 = table["irc@0.0"]["settling_time_s"], table["irc@0.3"]["settling_time_s"]
    # Not settled within the record counts as later still.
    slower = s0 is not None and (s3 is None or s3 > s0)
    print(json.dumps({"ok": damped and slower, "irc_damps_vibration": damped, "heavier_settles_later": slower,
                      "runs": table, "figures": files}))
    return 0 if damped and slower else 1


if __name__ == "__main__":
    sys.exit(main())
