"""Runs every command block of README.md and clients/python/README.md against the real
binary, in order, as a reader would: one scratch directory (the reader's checkout, with the
repository's files linked in), one shell state carried from block to block (a TOKEN or an
ID set in one block is there in the next), `set -euo pipefail` (an error fails the step).

Every block is preceded by an HTML comment that says what it is, so a new block cannot go
untested by accident (an unmarked one fails the run):

    <!-- readme: gateway -->   start the gateway this block starts (`cargo run --release`)
    <!-- readme: run -->       a shell block: run it
    <!-- readme: python -->    a Python block: run it with the test venv's python
    <!-- readme: config -->    a TOML fragment: `rig-gateway config check` must accept it
    <!-- readme: toml -->      a TOML fragment naming this machine's absent files: parse it
    <!-- readme: skip WHY -->  not run here, and why (root, systemd, another machine...)

The only changes made to a block: `cargo run [-q] --release [-p hw --bin X] --` becomes the
built binary, the documented ports (8080, 7447) become this run's, and `rgw_...` becomes the
token the reader made. Prints one JSON line: {"ok", "blocks": [{file, line, kind, ok, ...}]}.

    python run_blocks.py --bin-dir target/release --repo . --work /tmp/readme --python .venv/bin/python
"""

import argparse
import json
import os
import re
import shlex
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

MARK = re.compile(r"<!--\s*readme:\s*(\w+)\s*(.*?)\s*-->")


def blocks(path: Path):
    """(line, (kind, note) or None, text) of each code block (indented or fenced) of a Markdown file."""
    lines = path.read_text().split("\n")
    out, i, mark = [], 0, None
    while i < len(lines):
        line = lines[i]
        m = MARK.search(line)
        if m:
            mark = (m.group(1), m.group(2))
            i += 1
            continue
        if line.startswith("```"):
            start, body = i + 1, []
            i += 1
            while i < len(lines) and not lines[i].startswith("```"):
                body.append(lines[i])
                i += 1
            out.append((start, mark, "\n".join(body)))
            mark = None
            i += 1
            continue
        prev_blank = i == 0 or lines[i - 1].strip() == "" or MARK.search(lines[i - 1])
        if line.startswith("    ") and prev_blank:
            # A block in a list item is indented two more.
            indent = 6 if line.startswith("      ") and not line.startswith("        ") else 4
            start, body = i + 1, []
            while i < len(lines) and (lines[i].startswith(" " * indent) or lines[i].strip() == ""):
                body.append(lines[i][indent:])
                i += 1
            while body and body[-1].strip() == "":
                body.pop()
            out.append((start, mark, "\n".join(body)))
            mark = None
            continue
        if line.strip():
            mark = None  # a mark is for the block right after it, not one further on
        i += 1
    return out


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin-dir", required=True)
    ap.add_argument("--repo", required=True)
    ap.add_argument("--work", required=True)
    ap.add_argument("--python", default=sys.executable)
    a = ap.parse_args()
    repo, work, bins = Path(a.repo).resolve(), Path(a.work), Path(a.bin_dir).resolve()
    work.mkdir(parents=True, exist_ok=True)
    # The reader's checkout: the repository's files, linked (what a block writes stays here).
    for entry in repo.iterdir():
        if entry.name not in ("target", "data", ".git") and not (work / entry.name).exists():
            (work / entry.name).symlink_to(entry)
    port, zport = free_port(), free_port()
    binary = shlex.quote(str(bins / "rig-gateway"))

    token = {"value": None}

    def adapt(text):
        if token["value"]:
            text = text.replace("rgw_...", token["value"])
        text = re.sub(r"cargo run (?:-q )?--release -p hw --bin ([\w-]+) --", lambda m: shlex.quote(str(bins / m.group(1))), text)
        text = re.sub(r"cargo run (?:-q )?--release(?: --)?", binary, text)
        text = re.sub(r"^rig-gateway ", binary + " ", text, flags=re.M)
        text = text.replace("localhost:8080", f"127.0.0.1:{port}").replace("127.0.0.1:8080", f"127.0.0.1:{port}")
        text = text.replace("127.0.0.1%3A8080", f"127.0.0.1%3A{port}").replace("127.0.0.1:7447", f"127.0.0.1:{zport}")
        return text

    state = work / ".readme-state.sh"
    state.write_text("")
    env = dict(os.environ, RIG_GATEWAY_LOG="warn", PYTHON=a.python, PATH=f"{Path(a.python).parent}:{os.environ['PATH']}")
    gateway, results, ok = None, [], True
    try:
        for name in ["README.md", "clients/python/README.md"]:
            for line, mark, text in blocks(repo / name):
                r = {"file": name, "line": line, "kind": mark[0] if mark else None}
                results.append(r)
                if mark is None:
                    r.update(ok=False, error="no <!-- readme: KIND --> comment before this block")
                    ok = False
                    continue
                kind, note = mark
                t0 = time.monotonic()
                if kind == "skip":
                    r.update(ok=bool(note), why=note or "a skip must say why")
                    ok &= bool(note)
                    continue
                if kind == "gateway":
                    cmd = adapt(text.strip())
                    genv = dict(env, RIG_GATEWAY_LISTEN=f"127.0.0.1:{port}", RIG_GATEWAY_ZENOH_LISTEN=f"tcp/127.0.0.1:{zport}")
                    gateway = subprocess.Popen(["bash", "-c", "exec " + cmd], cwd=work, env=genv,
                                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
                    first = gateway.stdout.readline()
                    r.update(ok=first.startswith("listening on "), said=first.strip())
                    ok &= r["ok"]
                    continue
                if kind in ("config", "toml"):
                    try:
                        tomllib.loads(text)
                        if kind == "config":
                            f = work / f".readme-{line}.toml"
                            f.write_text(text)
                            p = subprocess.run([str(bins / "rig-gateway"), "config", "check", "--config", str(f)],
                                               capture_output=True, text=True, env=env)
                            r.update(ok=p.returncode == 0, said=(p.stdout + p.stderr).strip()[-400:])
                        else:
                            r.update(ok=True)
                    except tomllib.TOMLDecodeError as e:
                        r.update(ok=False, error=str(e))
                    ok &= r["ok"]
                    continue
                if kind == "python":
                    script = f"set -a\n. {shlex.quote(str(state))}\nset +a\nexec \"$PYTHON\" - <<'READMEPY'\n{adapt(text)}\nREADMEPY\n"
                elif kind == "run":
                    script = (f"set -a\n. {shlex.quote(str(state))}\nset -euo pipefail\n{adapt(text)}\n"
                              f"declare -px > {shlex.quote(str(state))}.new\n")
                else:
                    r.update(ok=False, error=f"unknown kind {kind!r}")
                    ok = False
                    continue
                p = subprocess.run(["bash", "-c", script], cwd=work, env=env, capture_output=True, text=True, timeout=600)
                if kind == "run" and (work / ".readme-state.sh.new").exists():
                    os.replace(work / ".readme-state.sh.new", state)
                    t = subprocess.run(["bash", "-c", f". {shlex.quote(str(state))}; printf %s \"${{TOKEN:-}}\""],
                                       capture_output=True, text=True)
                    token["value"] = t.stdout or token["value"]
                r.update(ok=p.returncode == 0, seconds=round(time.monotonic() - t0, 1),
                         out=p.stdout[-300:], err=p.stderr[-600:])
                ok &= r["ok"]
                if not r["ok"]:
                    break
            if not ok:
                break
    finally:
        if gateway:
            gateway.terminate()
            try:
                gateway.wait(timeout=30)
            except subprocess.TimeoutExpired:
                gateway.kill()
    print(json.dumps({"ok": ok, "blocks": results}))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
