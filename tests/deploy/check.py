#!/usr/bin/env python3
"""Consistency of the deployment files with the binary (no Docker engine here).

docker/Dockerfile, docker/compose.yaml, docker/router.json5 and deploy/rig-gateway.service
name paths, ports, environment variables, flags and a health command; each is checked
against what the real binary (--binary) accepts, and the image's health command is run
against a real gateway (--url) and against a closed port. Prints one JSON line of checks;
exit 0 only if every check holds. Run by server/tests/deploy.rs.
"""
import argparse
import json
import os
import re
import shlex
import subprocess
import sys

import json5
import yaml

ROOT = os.path.normpath(os.path.join(os.path.dirname(__file__), "..", ".."))


def read(path):
    with open(os.path.join(ROOT, path)) as f:
        return f.read()


def dockerfile(text):
    """Instructions of a Dockerfile, continuation lines joined, comments dropped."""
    out, cur = [], ""
    for line in text.splitlines():
        if not cur and line.lstrip().startswith("#"):
            continue
        if line.rstrip().endswith("\\"):
            cur += line.rstrip()[:-1] + " "
            continue
        cur += line
        if cur.strip():
            word, _, rest = cur.strip().partition(" ")
            out.append((word.upper(), rest.strip()))
        cur = ""
    return out


def env_pairs(rest):
    return dict(kv.split("=", 1) for kv in shlex.split(rest))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--binary", required=True)
    ap.add_argument("--url", required=True, help="a running gateway, for the health command")
    ap.add_argument("--closed-url", required=True, help="a port nothing listens on")
    a = ap.parse_args()
    help_text = subprocess.run([a.binary, "serve", "--help"], capture_output=True, text=True, check=True).stdout
    envs = set(re.findall(r"\[env: (RIG_GATEWAY_[A-Z_]+)=", help_text)) | {"RIG_GATEWAY_LOG"}
    flags = set(re.findall(r"(--[a-z][a-z-]*)", help_text))
    subcommands = subprocess.run([a.binary, "--help"], capture_output=True, text=True, check=True).stdout
    c = {}

    # Dockerfile.
    d = dockerfile(read("docker/Dockerfile"))
    froms = [r for w, r in d if w == "FROM"]
    c["multi_stage"] = len(froms) == 2 and froms[0].endswith(" AS build")
    rust_version = re.search(r'rust-version = "([0-9.]+)"', read("Cargo.toml")).group(1)
    image_version = re.match(r"rust:([0-9.]+)", froms[0]).group(1)
    c["toolchain_meets_rust_version"] = tuple(map(int, image_version.split("."))) >= tuple(map(int, rust_version.split(".")))
    runs = [r for w, r in d if w == "RUN"]
    build = next(r for r in runs if "build.sh" in r)
    out_dir = build.split()[-1]
    c["build_script_exists"] = os.access(os.path.join(ROOT, build.split()[0]), os.X_OK)
    copy = next(r for w, r in d if w == "COPY" and r.startswith("--from=build"))
    src, dst = copy.split()[1:3]
    c["copies_what_the_build_made"] = src == f"{out_dir}/rig-gateway"
    env = {}
    for w, r in d:
        if w == "ENV":
            env.update(env_pairs(r))
    c["env_known_to_binary"] = sorted(set(env) - envs) == []
    user = next(r for w, r in d if w == "USER")
    c["non_root_user"] = user not in ("root", "0") and f" {user}" in next(r for r in runs if "useradd" in r)
    volume = json.loads(next(r for w, r in d if w == "VOLUME"))
    c["volume_is_data_dir"] = volume == [env["RIG_GATEWAY_DATA_DIR"]]
    expose = next(r for w, r in d if w == "EXPOSE")
    c["exposes_listen_port"] = env["RIG_GATEWAY_LISTEN"].rsplit(":", 1)[1] == expose
    health = next(r for w, r in d if w == "HEALTHCHECK")
    cmd = json.loads(health.split("CMD", 1)[1].strip())
    c["health_on_api_health_port"] = cmd[0] == os.path.basename(dst) and cmd[1] in subcommands \
        and cmd[-1].endswith(":" + expose)
    entry = json.loads(next(r for w, r in d if w == "ENTRYPOINT"))
    command = json.loads(next(r for w, r in d if w == "CMD"))
    c["entrypoint_runs"] = entry == [os.path.basename(dst)] and subprocess.run(
        [a.binary, *command, "--help"], capture_output=True).returncode == 0
    # The health command as the image runs it, pointed at a real gateway, then at nothing.
    ok = subprocess.run([a.binary, *cmd[1:-1], a.url], capture_output=True, text=True, timeout=30)
    down = subprocess.run([a.binary, *cmd[1:-1], a.closed_url], capture_output=True, text=True, timeout=30)
    c["health_up_exit_0"] = ok.returncode == 0
    c["health_down_exit_1"] = down.returncode == 1

    # compose.yaml.
    comp = yaml.safe_load(read("docker/compose.yaml"))
    gw, router = comp["services"]["gateway"], comp["services"]["zenohd"]
    c["compose_builds_this_dockerfile"] = gw["build"]["dockerfile"] == "docker/Dockerfile" and gw["build"]["context"] == ".."
    c["compose_env_known"] = sorted(set(gw["environment"]) - envs) == []
    c["compose_publishes_on_loopback"] = all(p.startswith("127.0.0.1:") for s in comp["services"].values()
                                             for p in s.get("ports", []))
    c["compose_port_is_exposed_port"] = [p.rsplit(":", 1)[1] for p in gw["ports"]] == [expose]
    c["compose_volume_is_data_dir"] = [v.split(":", 1)[1] for v in gw["volumes"]] == volume
    c["compose_realtime"] = "SYS_NICE" in gw["cap_add"] and gw["ulimits"]["rtprio"] >= 1 and gw["ulimits"]["memlock"] == -1
    c["router_official_image"] = router["image"].startswith("eclipse/zenoh:")
    router_cfg = json5.loads(read("docker/router.json5"))
    router_port = router_cfg["listen"]["endpoints"][0].rsplit(":", 1)[1]
    connect = gw["environment"]["RIG_GATEWAY_ZENOH_CONNECT"]
    c["gateway_connects_to_router"] = connect == f"tcp/zenohd:{router_port}" \
        and [p.rsplit(":", 1)[1] for p in router["ports"]] == [router_port]
    c["router_no_multicast"] = router_cfg["scouting"]["multicast"]["enabled"] is False \
        and router_cfg["scouting"]["gossip"]["enabled"] is False
    mounted = router["volumes"][0].split(":")
    c["router_config_mounted"] = mounted[0] == "./router.json5" and router["command"][-1] == mounted[1]

    # The secured router (docker/router-secure.json5; server/tests/zenoh_security.rs runs it).
    sec = json5.loads(read("docker/router-secure.json5"))
    c["secure_router_tls_only"] = all(e.startswith("tls/") for e in sec["listen"]["endpoints"]) \
        and "dictionary_file" in sec["transport"]["auth"]["usrpwd"]
    c["secure_router_no_scouting"] = sec["scouting"]["multicast"]["enabled"] is False \
        and sec["scouting"]["gossip"]["enabled"] is False
    acl = sec["access_control"]
    c["secure_router_acl_default_deny"] = acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    tool_rules = [rules[r] for p in acl["policies"] if "tools" in p["subjects"] for r in p["rules"]]
    c["secure_router_tools_publish_nothing"] = bool(tool_rules) and not any(
        "ingress" in r["flows"] and {"put", "delete", "declare_queryable", "liveliness_token"} & set(r["messages"])
        for r in tool_rules)

    # The systemd unit.
    unit = {}
    for line in read("deploy/rig-gateway.service").splitlines():
        if "=" in line and not line.startswith("#"):
            k, v = line.split("=", 1)
            unit.setdefault(k.strip(), []).append(v.strip())
    unit_env = dict(e.split("=", 1) for e in unit["Environment"])
    c["unit_env_known"] = sorted(set(unit_env) - envs) == []
    exec_start = shlex.split(unit["ExecStart"][0])
    c["unit_flags_known"] = exec_start[1] in subcommands and all(f in flags for f in exec_start if f.startswith("--"))
    c["unit_user_matches_image"] = unit["User"] == [user]
    c["unit_data_dir_writable"] = unit_env["RIG_GATEWAY_DATA_DIR"] in unit["ReadWritePaths"][0].split() \
        and unit_env["RIG_GATEWAY_DATA_DIR"] == "/var/lib/" + unit["StateDirectory"][0]
    c["unit_realtime_limits"] = unit["LimitRTPRIO"] == ["99"] and unit["LimitMEMLOCK"] == ["infinity"] \
        and "CAP_SYS_NICE" in unit["AmbientCapabilities"][0]
    c["unit_hardening"] = unit["NoNewPrivileges"] == ["yes"] and unit["ProtectSystem"] == ["strict"] \
        and unit["ProtectHome"] == ["yes"]
    c["unit_listens_on_loopback"] = unit_env["RIG_GATEWAY_LISTEN"].startswith("127.0.0.1:")

    failed = [k for k, v in c.items() if not v]
    print(json.dumps({"ok": not failed, "failed": failed, "checks": c, "health_up": ok.stdout.strip(),
                      "health_down": down.stdout.strip() or down.stderr.strip()}))
    return 0 if not failed else 1


if __name__ == "__main__":
    sys.exit(main())
