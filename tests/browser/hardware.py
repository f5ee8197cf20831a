"""A real rig in the dashboard: Debian's Chromium driven by Playwright for Python (no
browser download), against the real rig-gateway binary with a rig-emulator behind a `udp`
rig. Run by server/tests/browser.rs, after a run on the rig that faulted:

    .venv/bin/python tests/browser/hardware.py --base URL --student ada:PASSWORD \
        --rig arm1 --experiment ID --out /tmp/shots

The student sees the rig's I/O node on the rigs page, opens the faulted run (its error, the
digital twin's card and its dashed prediction in the plots), and carries on with the twin in
one click, landing on the twin run, which succeeds. Screenshots under --out; any console
error fails the run. Prints one JSON line of what it saw.
"""

import argparse
import json
import re
import sys
from pathlib import Path

from playwright.sync_api import expect, sync_playwright

from dashboard import FLAGS, Console


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", required=True)
    ap.add_argument("--student", required=True, help="NAME:PASSWORD")
    ap.add_argument("--rig", required=True)
    ap.add_argument("--experiment", required=True, type=int)
    ap.add_argument("--out", required=True)
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    user, password = a.student.split(":", 1)
    console = Console()
    seen = {}

    def shot(page, name):
        page.screenshot(path=str(out / f"{name}.png"), full_page=True)

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=a.chromium, headless=True, args=FLAGS)
        ctx = browser.new_context(viewport={"width": 1280, "height": 900}, timezone_id="UTC")
        ctx.set_default_timeout(30_000)
        page = ctx.new_page()
        console.watch(page)
        try:
            with console.expecting(401):
                page.goto(a.base + "/")
                expect(page).to_have_url(re.compile(r"/login"))
                page.get_by_label("User name").fill(user)
                page.get_by_label("Password").fill(password)
                page.get_by_role("button", name="Log in").click()
                expect(page.locator("h1")).to_have_text("Rigs")
            card = page.locator("section.card", has_text=a.rig)
            expect(card).to_contain_text("I/O node")
            expect(card).to_contain_text("(udp)")
            seen["rig_card"] = card.inner_text()
            shot(page, "hw-01-rigs")

            page.goto(f"{a.base}/experiments/{a.experiment}")
            expect(page.locator("#status")).to_contain_text("failed")
            expect(page.locator("#status")).to_contain_text("silent")
            twin = page.locator("#twin-card")
            expect(twin).to_be_visible()
            expect(twin).to_contain_text("open-loop")
            expect(twin).to_contain_text("θm error")
            # The prediction is drawn beside the measurement.
            expect(page.locator("#d-angles")).to_contain_text("twin θm")
            seen["twin_card"] = twin.inner_text()
            shot(page, "hw-02-faulted-run")

            page.get_by_role("button", name="Carry on with the twin").click()
            expect(page).not_to_have_url(re.compile(rf"/experiments/{a.experiment}$"))
            expect(page).to_have_url(re.compile(r"/experiments/\d+$"))
            seen["twin_run"] = int(page.url.rsplit("/", 1)[1])
            expect(page.locator("#params")).to_contain_text(f"the digital twin of {a.rig}")
            expect(page.locator("#status")).to_contain_text("succeeded")
            expect(page.locator("#history")).to_contain_text(f"carries on from experiment {a.experiment}")
            expect(page.locator("#plots .plot").first).to_be_visible()
            shot(page, "hw-03-twin-run")
        except Exception:
            page.screenshot(path=str(out / "hw-failure.png"), full_page=True)
            print(f"failing page {page.url}: {page.locator('main').inner_text()[:2000]}", file=sys.stderr)
            print("console errors so far:\n" + "\n".join(console.errors), file=sys.stderr)
            raise
        browser.close()
    seen["console_errors"] = console.errors
    print(json.dumps(seen))
    if console.errors:
        sys.exit(1)


if __name__ == "__main__":
    main()
