"""The dashboard in a real browser: Debian's Chromium (/usr/bin/chromium) driven by
Playwright for Python, with no browser download. Run by server/tests/browser.rs against the
real rig-gateway binary on a loopback port; it can also be run by hand:

    .venv/bin/python tests/browser/dashboard.py --base http://127.0.0.1:8080 \
        --student ada:PASSWORD --instructor ian:PASSWORD --out /tmp/shots

A student logs in (by keyboard), sees the rigs, gets a field's error from the server,
submits the paper's experiment, opens the result and downloads its CSV, runs it again with
PD, compares the two, opens the frequency response and tunes, watches a realtime run move
the live plot with its progress, sees the connection drop and come back, uses the e-stop
(Escape) and gets the link to the result, and books a slot. An instructor clears the fault
from the monitor and reads the class's runs (and their CSV). Every page is also loaded at
390 px (no sideways scrolling, the e-stop on screen) and in the dark scheme, and every page
reached has a help link to its own section of /help.

Accessibility: axe-core (from the npm registry; test.sh puts it in the venv) runs on every
screen the script photographs; a serious or critical violation fails the run. A screenshot
of each is saved under --out (with --docs, the ones README.md shows are also written there,
small); any console error fails the run. Prints one JSON line of what it saw; exits non-zero
on failure.
"""

import argparse
import contextlib
import json
import re
import sys
import time
from pathlib import Path

from playwright.sync_api import expect, sync_playwright

# Chromium as the machine allows it: no sandbox as root, no GPU, no calls home.
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--disable-extensions",
    "--metrics-recording-only",
    "--no-default-browser-check",
]

PAGES = ["/", "/experiments/new", "/experiments", "/compare", "/frf", "/bookings", "/live/sim", "/account", "/help"]
STAFF_PAGES = ["/monitor", "/class", "/users", "/api-docs"]
# The help section each page's header link opens (web-ui/js/pages/help.js).
HELP = {"/": "rigs", "/experiments/new": "new", "/experiments": "results", "/compare": "compare", "/frf": "frf",
        "/bookings": "bookings", "/live/sim": "live", "/account": "account", "/monitor": "monitor", "/class": "class",
        "/users": "users", "/api-docs": "apidocs"}
# The screenshots README.md shows (docs/screenshots/), desktop and phone.
DOCS = ["01-login", "02-rigs", "04-new", "05-detail", "05b-video", "07-compare", "08b-tune", "08c-identify", "09-live", "12-bookings", "14-monitor",
        "15-class", "15b-users", "17-api", "18-help", "phone-rigs", "phone-experiments-new", "phone-live-sim",
        "phone-detail", "phone-monitor", "phone-class", "dark-live-sim"]


def axe_path():
    """axe-core's axe.min.js, where test.sh puts it (the venv's share/)."""
    p = Path(sys.prefix) / "share" / "axe-core" / "axe.min.js"
    if not p.exists():
        sys.exit(f"no {p}: run ./test.sh, which fetches axe-core from the npm registry")
    return p


class Console:
    """Console errors and page errors of every page; `expecting` allows one kind of line
    (the network error Chromium logs for a 4xx the step provokes on purpose)."""

    def __init__(self):
        self.errors = []
        self.allowed = []

    def watch(self, page):
        page.on("console", lambda m: self._console(page, m))
        page.on("pageerror", lambda e: self.errors.append(f"{page.url}: uncaught {e}"))

    def _console(self, page, msg):
        if msg.type != "error":
            return
        if any(re.search(a, msg.text) for a in self.allowed):
            return
        self.errors.append(f"{page.url}: {msg.text}")

    @contextlib.contextmanager
    def expecting(self, status):
        pattern = rf"Failed to load resource: the server responded with a status of {status}"
        self.allowed.append(pattern)
        try:
            yield
        finally:
            self.allowed.remove(pattern)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", required=True)
    ap.add_argument("--student", required=True, help="NAME:PASSWORD")
    ap.add_argument("--instructor", required=True, help="NAME:PASSWORD")
    ap.add_argument("--out", required=True)
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--docs", help="also write the screenshots README.md shows here, as small PNGs")
    a = ap.parse_args()
    axe = axe_path().read_text()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    student = a.student.split(":", 1)
    instructor = a.instructor.split(":", 1)
    console = Console()
    seen = {"screenshots": [], "axe": {}}

    def audit(page, name):
        """axe-core on the page as shown: every WCAG 2.x A/AA rule and best practice; the
        serious and critical violations fail the run, each named with its elements."""
        assert page.evaluate("() => typeof window.axe === 'object'"), "axe-core is not in the page"
        found = page.evaluate("""async () => {
            const r = await axe.run(document, { resultTypes: ['violations'] });
            return r.violations.map((v) => ({ id: v.id, impact: v.impact, help: v.help,
                nodes: v.nodes.slice(0, 5).map((n) => n.target.join(' ') + ': ' + n.failureSummary.replace(/\\s+/g, ' ').slice(0, 300)) }));
        }""")
        bad = [v for v in found if v["impact"] in ("serious", "critical")]
        seen["axe"][name] = [f"{v['impact']} {v['id']}" for v in found]
        assert not bad, f"axe-core on {name} ({page.url}): " + json.dumps(bad, indent=1, ensure_ascii=False)

    def shot(page, name, element=None):
        path = out / f"{name}.png"
        if element is not None:
            element.screenshot(path=str(path))
        else:
            page.screenshot(path=str(path), full_page=True)
        seen["screenshots"].append(path.name)
        audit(page, name)

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=a.chromium, headless=True, args=FLAGS)
        try:
            run(a, browser, out, student, instructor, console, seen, shot, axe)
        except Exception:
            # What the failing page showed, for the log and the test output.
            for c in browser.contexts:
                for pg in c.pages:
                    with contextlib.suppress(Exception):
                        pg.screenshot(path=str(out / "failure.png"), full_page=True)
                        print(f"failing page {pg.url}: {pg.locator('main').inner_text()[:2000]}", file=sys.stderr)
            print("console errors so far:\n" + "\n".join(console.errors), file=sys.stderr)
            raise
        browser.close()

    if a.docs:
        docs(out, Path(a.docs))
    seen["console_errors"] = console.errors
    print(json.dumps(seen, ensure_ascii=False))
    if console.errors:
        print("console errors:\n" + "\n".join(console.errors), file=sys.stderr)
        sys.exit(1)


def docs(out, dest):
    """The screenshots README.md shows, cut to 1 600 px tall and reduced to 128 colours (a
    tenth of the size; uPlot's and the text's colours survive it)."""
    from PIL import Image

    dest.mkdir(parents=True, exist_ok=True)
    for name in DOCS:
        im = Image.open(out / f"{name}.png").convert("RGB")
        if im.height > 1600:
            im = im.crop((0, 0, im.width, 1600))
        if im.width > 1280:
            im = im.resize((1280, round(im.height * 1280 / im.width)))
        im.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(dest / f"{name}.png", optimize=True)


def run(a, browser, out, student, instructor, console, seen, shot, axe):
    if True:

        def context(**kw):
            kw.setdefault("timezone_id", "UTC")
            ctx = browser.new_context(accept_downloads=True, **kw)
            # axe-core in every page before its own scripts (an init script is not subject to
            # the gateway's Content-Security-Policy, which refuses inline scripts).
            ctx.add_init_script(script=axe)
            ctx.set_default_timeout(30_000)
            return ctx

        def login(page, user, password, keyboard=False):
            with console.expecting(401):
                page.goto(a.base + "/")
                expect(page).to_have_url(re.compile(r"/login\?next=%2F$"))
                if keyboard:
                    # The form is usable without a mouse: the name field has the focus
                    # (wait for it: the page renders after the URL has changed).
                    expect(page.get_by_label("User name")).to_be_focused()
                    page.keyboard.type(user)
                    page.keyboard.press("Tab")
                    page.keyboard.type(password)
                    page.keyboard.press("Enter")
                else:
                    page.get_by_label("User name").fill(user)
                    page.get_by_label("Password").fill(password)
                    page.get_by_role("button", name="Log in").click()
                expect(page.locator("h1")).to_have_text("Rigs")

        def unlabelled(page):
            return page.evaluate(
                """() => [...document.querySelectorAll('input, select, textarea')].filter((el) =>
                    el.type !== 'hidden' && !el.closest('label') && !el.getAttribute('aria-label')
                    && !(el.id && document.querySelector(`label[for="${el.id}"]`))).map((el) => el.outerHTML)"""
            )

        # --- A student on a laptop --------------------------------------------------------
        ctx = context(viewport={"width": 1280, "height": 900})
        page = ctx.new_page()
        console.watch(page)
        with console.expecting(401):
            page.goto(a.base + "/")
            expect(page).to_have_url(re.compile(r"/login"))
            shot(page, "01-login")
            page.get_by_label("User name").fill(student[0])
            page.get_by_label("Password").fill("not the password")
            page.get_by_role("button", name="Log in").click()
            expect(page.locator("#err")).not_to_be_empty()
        login(page, *student, keyboard=True)
        rig_card = page.locator("section.card", has_text="sim")
        expect(rig_card).to_contain_text("walk-up")
        expect(rig_card).to_contain_text("Queue: empty")
        shot(page, "02-rigs")

        # New experiment: the server's refusal appears next to its field.
        page.get_by_role("link", name="New experiment").first.click()
        expect(page.locator("h1")).to_have_text("New experiment")
        expect(page.locator("#verdict")).to_contain_text("holds")
        expect(page.locator("#verdict")).to_contain_text("dB")
        with console.expecting(422):
            page.get_by_label("Payload (kg)").fill("5")
            expect(page.locator('[data-err="payload.mass_kg"]')).to_contain_text("0.3")
            expect(page.locator('[data-field="payload.mass_kg"]')).to_have_attribute("aria-invalid", "true")
            shot(page, "03-new-invalid")
            page.get_by_label("Payload (kg)").fill("0.3")
            expect(page.locator('[data-err="payload.mass_kg"]')).to_be_empty()
            expect(page.locator("#verdict")).to_contain_text("holds")
        assert page.locator("#preview canvas").count() >= 1
        assert not unlabelled(page), unlabelled(page)
        shot(page, "04-new")

        # The paper's experiment (IRC, Bezier 0.5 rad in 1 s, 0.3 kg), batch.
        page.get_by_role("button", name="Run").click()
        expect(page).to_have_url(re.compile(r"/experiments/\d+$"))
        irc_id = int(page.url.rsplit("/", 1)[1])
        expect(page.locator("#status")).to_contain_text("succeeded", timeout=60_000)
        expect(page.locator("#plots .uplot")).to_have_count(4)
        expect(page.locator("#metrics")).to_contain_text("Settling time")
        # Every plot's value axis reads as magnitudes: two or more distinct tick labels, not
        # a lone "0" (uPlot draws them on a canvas; its axes keep the labels it drew).
        ticks = page.evaluate("() => window.__charts.map((c) => [...new Set(c.axes[1]._values || [])])")
        assert all(len(t) >= 2 for t in ticks), f"detail plots' value ticks: {ticks}"
        seen["detail_ticks"] = ticks
        # Every download is offered: CSV, JSON and MCAP (for Foxglove Studio, PlotJuggler).
        expect(page.get_by_role("link", name="Download JSON")).to_have_attribute("href", re.compile(r"format=json$"))
        expect(page.get_by_role("link", name="Download MCAP")).to_have_attribute("href", re.compile(r"format=mcap$"))
        shot(page, "05-detail")
        with page.expect_download() as dl:
            page.get_by_role("link", name="Download CSV").click()
        csv = Path(dl.value.path()).read_text()
        lines = [l for l in csv.splitlines() if l and not l.startswith("#")]
        seen["csv_header"] = lines[0]
        seen["csv_rows"] = len(lines) - 1
        assert lines[0].startswith("t,seq,"), lines[0]
        assert len(lines) - 1 == 2500, len(lines)

        # Run again, with PD only.
        page.get_by_role("button", name="Run again").click()
        expect(page.locator("h1")).to_have_text("New experiment")
        expect(page.get_by_label("Payload (kg)")).to_have_value("0.3")
        page.get_by_label("Controller").select_option("pd")
        expect(page.locator("#verdict")).to_contain_text("Eq. (23)")
        page.get_by_role("button", name="Run").click()
        expect(page).to_have_url(re.compile(r"/experiments/\d+$"))
        pd_id = int(page.url.rsplit("/", 1)[1])
        assert pd_id != irc_id
        expect(page.locator("#status")).to_contain_text("succeeded", timeout=60_000)

        # Results, then compare the two runs (the paper's Figs. 7-9).
        page.get_by_role("link", name="Results").click()
        expect(page.locator("tbody tr")).to_have_count(2)
        page.get_by_label(f"Select experiment {irc_id}").check()
        page.get_by_label(f"Select experiment {pd_id}").check()
        shot(page, "06-results")
        page.get_by_role("button", name="Compare selected").click()
        expect(page).to_have_url(re.compile(rf"/compare\?ids={irc_id},{pd_id}$|/compare\?ids={pd_id},{irc_id}$"))
        expect(page.locator("#out .uplot")).to_have_count(5)
        expect(page.locator("#cmp-metrics thead th")).to_have_count(3)
        shot(page, "07-compare")

        page.get_by_role("link", name="Frequency response").click()
        expect(page.locator("#att")).to_contain_text("mode 1")
        expect(page.locator("#modes tr")).to_have_count(5)  # a header and the model's 4 modes
        # Each curve says its input and output.
        expect(page.locator("#bode .u-legend")).to_contain_text("input θm ref")
        expect(page.locator("#bode .u-legend")).to_contain_text("input θt ref")
        shot(page, "08-frf")
        # Tune: the map is drawn, the proposal named, and "use" puts it in the form.
        page.get_by_role("button", name="Tune").click()
        expect(page.locator("#tune-out")).to_contain_text("Proposal", timeout=60_000)
        expect(page.locator("#map")).to_be_visible()
        # What it optimised, the proposal beside your gains, and the map's legend.
        expect(page.locator("#tune-card")).to_contain_text("shortest worst-case settling time")
        expect(page.locator("#tune-out")).to_contain_text("Smallest damping ratio")
        expect(page.locator("#map-legend")).to_contain_text("the proposal")
        page.get_by_role("button", name="Use these gains").click()
        expect(page.get_by_label("Kc", exact=True)).not_to_have_value("0.7")
        seen["tuned_kc"] = float(page.get_by_label("Kc", exact=True).input_value())
        page.locator("#tune-card").scroll_into_view_if_needed()
        shot(page, "08b-tune")
        # Identify this arm: the experiment the gateway designs (quick, batch), its modes
        # with 95 % intervals beside the model's, the verdict, and a tune on the model.
        card = page.locator("#identify-card")
        card.get_by_label("Length").select_option("quick")
        expect(page.locator("#id-promise")).to_contain_text("quick: about 2 min")
        card.get_by_role("button", name="Design and run").click()
        expect(page.locator("#id-verdict")).to_contain_text("Reliable", timeout=90_000)
        expect(page.locator("#id-modes tbody tr")).to_have_count(3)
        ident_id = int(page.locator("#id-out a").first.get_attribute("href").rsplit("/", 1)[1])
        shot(page, "08c-identify", element=card)
        page.get_by_role("button", name="Tune on this model").click()
        expect(page.locator("#tune-out")).to_contain_text("identified model")
        expect(page.locator("#tune-out")).to_contain_text("Proposal", timeout=60_000)

        # Live: a realtime run, submitted from a second tab, moves the live plot.
        page.goto(a.base + "/live/sim")
        expect(page.locator("#conn")).to_have_text("● live")
        other = ctx.new_page()
        console.watch(other)
        other.goto(a.base + "/experiments/new")
        other.get_by_label("Pacing").select_option("realtime")
        other.get_by_label("Duration (s)").fill("30")
        expect(other.locator("#verdict")).to_contain_text("holds")
        other.get_by_role("button", name="Run").click()
        expect(other).to_have_url(re.compile(r"/experiments/\d+$"))
        rt_id = int(other.url.rsplit("/", 1)[1])
        page.wait_for_function("() => window.__live && window.__live.received > 250 && window.__live.drawnTick > 0")
        first = page.evaluate("() => window.__live.drawnTick")
        page.wait_for_function(f"() => window.__live.drawnTick > {first} + 100")
        # Every plot has a finite range: something was drawn, not an empty frame.
        page.wait_for_function("() => window.__live.yFinite === true")
        expect(page.locator("#p-angles .uplot")).to_have_count(1)
        # Time runs from the experiment's start, and every value axis has magnitudes.
        page.wait_for_function(f"() => window.__live.xlabel === 't since #{rt_id} started (s)'")
        page.wait_for_function(
            "() => window.__live.charts.every((c) => new Set(c.axes[1]._values || []).size >= 2)")
        x0 = page.evaluate("() => window.__live.charts[0].data[0][0]")
        assert 0 <= x0 < 0.5, f"the live plot starts at t = {x0} s, not at the run's start"
        # "10 s" spans 10 s from the first sample on.
        span = page.evaluate("() => { const x = window.__live.charts[0].scales.x; return x.max - x.min; }")
        assert abs(span - 10) < 0.05, f"the live window spans {span} s"
        # The run's progress and time left, here and on its own page.
        expect(page.locator("#run-bar")).to_be_visible()
        page.wait_for_function("() => window.__live.progress > 0")
        expect(page.locator("#run-left")).to_contain_text("s left")
        expect(page.locator("#run-text")).to_contain_text(f"#{rt_id}")
        expect(other.locator("#status progress")).to_be_visible()
        expect(other.locator("#status")).to_contain_text("s left")
        # A student is not shown the loop's overrun counter (instructors are, explained).
        expect(page.locator("#timing")).not_to_contain_text("overrun")
        seen["live_ticks"] = page.evaluate("() => window.__live.charts.map((c) => c.axes[1]._values)")
        # The camera beside the plots: its MJPEG stream shows the arm (640x480 frames), its
        # state in words; the viewer lowers the resolution and the stream follows.
        expect(page.locator("#cam-card")).to_be_visible()
        page.wait_for_function("() => { const i = document.querySelector('#cam'); return i && i.naturalWidth === 640; }")
        expect(page.locator("#cam-state")).to_contain_text("live")
        page.get_by_label("Video").select_option(index=1)
        page.wait_for_function("() => document.querySelector('#cam').naturalWidth === 320")
        page.get_by_label("Video").select_option(index=0)
        page.wait_for_function("() => document.querySelector('#cam').naturalWidth === 640")
        shot(page, "09-live")
        # The connection drops: the page says so and greys the plots, then reconnects.
        page.evaluate("() => window.__live.sock.ws.close()")
        expect(page.locator("#conn")).not_to_have_text("● live")
        expect(page.locator("#layout")).to_have_class(re.compile("stale"))
        shot(page, "10-live-dropped")
        expect(page.locator("#conn")).to_have_text("● live")
        expect(page.locator("#layout")).not_to_have_class(re.compile("stale"))
        # Zoomed out: the 60 s window draws the 50 Hz min/max stream (peaks kept).
        page.get_by_label("Window").select_option("wide")
        before = page.evaluate("() => window.__live.drawnTick")
        page.wait_for_function(f"() => window.__live.drawnTick > {before} + 250 && window.__live.yFinite === true")
        expect(page.locator("#p-angles .u-legend")).to_contain_text("max")
        shot(page, "10b-live-minmax")
        # E-stop from the keyboard (from the page, not inside the list just used: there
        # Escape closes the list).
        page.locator("h1").click()
        page.keyboard.press("Escape")
        expect(page.locator("#banner")).to_contain_text("E-stop sent")
        expect(page.locator("#state")).to_contain_text("fault", timeout=10_000)
        # The run's end: its outcome, a link to its result, and the word that the simulated
        # arm goes back to rest (why the drawing jumps).
        expect(page.locator("#run-text")).to_contain_text("See its result")
        expect(page.locator(f'#run-text a[href="/experiments/{rt_id}"]')).to_be_visible()
        expect(page.locator("#run-note")).to_contain_text("Reset to rest")
        expect(page.locator("#run-bar")).to_be_hidden()
        shot(page, "11-estop")
        seen["live_received"] = page.evaluate("() => window.__live.received")
        other.goto(a.base + f"/experiments/{rt_id}")
        expect(other.locator("#status")).to_contain_text(re.compile("aborted|failed"), timeout=30_000)
        seen["realtime_status"] = other.locator("#status .badge").inner_text()
        # Its video, kept with the record: played on the samples' time base, the plots'
        # cursor following the slider.
        expect(other.locator("#video-card")).to_be_visible(timeout=30_000)
        other.wait_for_function("() => window.__video && window.__video.frames > 5")
        other.locator("#scrub").fill("1.5")
        other.wait_for_function("() => window.__video.t >= 1.4 && window.__video.frame > 0")
        other.wait_for_function("() => document.querySelector('#video').naturalWidth === 640")
        expect(other.locator("#video-note")).to_contain_text("frames over")
        shot(other, "05b-video")
        other.close()

        # Bookings: a slot tomorrow at 10:00, seen in the week calendar, then extended.
        page.get_by_role("link", name="Bookings").click()
        expect(page.locator("#cal .day")).to_have_count(7)
        tomorrow, next_week = page.evaluate(
            """() => { const d = new Date(); d.setDate(d.getDate() + 1);
                       const p = (n) => String(n).padStart(2, '0');
                       return [`${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())}`, d.getDay() === 1]; }"""
        )
        page.get_by_label("Day").fill(tomorrow)
        page.get_by_label("From").fill("10:00")
        page.get_by_label("To").fill("10:30")
        page.get_by_role("button", name="Book", exact=True).click()
        expect(page.locator("#ok")).to_contain_text("Booked (#")
        if next_week:
            page.get_by_role("button", name="Next week").click()
        expect(page.locator("#cal .slot.mine")).to_have_count(1)
        expect(page.locator("#mine li")).to_have_count(1)
        page.locator("#mine button", has_text="+15 min").click()
        expect(page.locator("#mine li")).to_contain_text("10:45")
        assert not unlabelled(page), unlabelled(page)
        shot(page, "12-bookings")
        ctx.close()

        # --- The instructor's monitor --------------------------------------------------------
        ictx = context(viewport={"width": 1280, "height": 900})
        ipage = ictx.new_page()
        console.watch(ipage)
        login(ipage, *instructor)
        ipage.get_by_role("link", name="Monitor").click()
        card = ipage.locator("section[data-rig=sim]")
        expect(card.locator(".conn")).to_have_text("● live")
        expect(card.locator(".state")).to_contain_text("fault")
        # The mini-plot's "last 10 s" spans 10 s, ending now.
        ipage.wait_for_function("() => window.__monitor && window.__monitor.sim.chart.data[0].length > 5")
        mx = ipage.evaluate("() => { const x = window.__monitor.sim.chart.scales.x; return [x.min, x.max]; }")
        assert abs(mx[1]) < 1e-9 and abs(mx[0] + 10) < 1e-9, f"the monitor's mini-plot spans {mx}"
        expect(card.locator(".state abbr")).to_have_attribute("title", re.compile("overruns"))
        shot(ipage, "13-monitor-fault")
        card.get_by_role("button", name="Clear fault").click()
        expect(card.locator(".state")).not_to_contain_text("fault", timeout=10_000)
        card.get_by_label("Payload (kg)").fill("0.3")
        card.get_by_role("button", name="Set").click()
        expect(card.locator(".state")).to_contain_text("payload 0.30 kg", timeout=10_000)
        assert not unlabelled(ipage), unlabelled(ipage)
        shot(ipage, "14-monitor")
        # The class list: every account, read-only for an instructor (admins change it).
        ipage.get_by_role("link", name="Users").click()
        expect(ipage.locator("h1")).to_have_text("Users")
        table = ipage.locator("#users")
        expect(table.locator("tr", has_text=student[0])).to_contain_text("student")
        expect(table.locator("tr", has_text=instructor[0])).to_contain_text("instructor")
        expect(ipage.get_by_role("button", name="Add user")).to_have_count(0)
        shot(ipage, "15b-users")
        # The class's runs: the student's three succeeded runs this week, then by day, and
        # the CSV for grading holds exactly them.
        ipage.get_by_role("link", name="Class runs").click()
        expect(ipage.locator("h1")).to_have_text("Class runs")
        expect(ipage.locator("#runs tr.group")).to_have_count(1)
        expect(ipage.locator("#runs tr.group")).to_contain_text(f"{student[0]}: 3 runs")
        with ipage.expect_download() as dl:
            ipage.get_by_role("link", name="Download CSV").click()
        rows = Path(dl.value.path()).read_text().splitlines()
        assert rows[0].startswith("group,id,owner,created_at,rig,status,error,controller"), rows[0]
        assert sorted(int(r.split(",")[1]) for r in rows[1:]) == sorted([irc_id, pd_id, ident_id]), rows
        seen["class_csv_rows"] = len(rows) - 1
        ipage.get_by_label("Group by").select_option("day")
        ipage.get_by_label("Status").select_option("")
        ipage.get_by_role("button", name="Show").click()
        expect(ipage).to_have_url(re.compile(r"/class\?.*group=day"))
        # One group a day: the four runs are one day's, or two if the test ran across
        # midnight (UTC; seen in CI on 2026-12-23 at 23:59).
        groups = ipage.locator("#runs tr.group")
        expect(groups.first).to_contain_text(re.compile(r"^\d{4}-\d{2}-\d{2}: \d+ runs?"))
        texts = groups.all_inner_texts()
        counts = [int(re.search(r": (\d+) runs?", t).group(1)) for t in texts]
        assert sum(counts) == 4 and 1 <= len(counts) <= 2, texts
        assert not unlabelled(ipage), unlabelled(ipage)
        shot(ipage, "15-class")
        # Their own account, from their name at the top right.
        ipage.locator("#who a").click()
        expect(ipage.locator("h1")).to_have_text("Your account")
        assert not unlabelled(ipage), unlabelled(ipage)
        shot(ipage, "16-account")
        # The API for people, from the OpenAPI document.
        ipage.get_by_role("link", name="API").click()
        expect(ipage.locator("h1")).to_have_text("HTTP API")
        expect(ipage.locator("section.op", has_text="/api/v1/experiments/{id}/samples").first).to_contain_text("header")
        shot(ipage, "17-api")
        # Help for this page, from the header.
        ipage.locator("#help-link").click()
        expect(ipage).to_have_url(re.compile(r"/help#apidocs$"))
        expect(ipage.locator("section#apidocs")).to_be_focused()
        ipage.goto(a.base + "/help")
        shot(ipage, "18-help")
        ictx.close()

        # --- A phone, and the dark scheme ----------------------------------------------------
        # Every page a student has, then an instructor's, at 390 px and in the dark scheme:
        # no sideways scrolling, every field labelled, the header's help link opening that
        # page's section, and on the live view the e-stop on screen wherever it is scrolled.
        detail = f"/experiments/{irc_id}"
        name_of = lambda path: "detail" if path == detail else (path.strip("/").replace("/", "-") or "rigs")  # noqa: E731
        views = [("phone", {"viewport": {"width": 390, "height": 844}, "is_mobile": True, "has_touch": True}),
                 ("dark", {"viewport": {"width": 1280, "height": 900}, "color_scheme": "dark"})]
        for name, kw in views:
            widths = {}
            for who, paths in [(student, PAGES + [detail]), (instructor, STAFF_PAGES)]:
                c = context(**kw)
                pg = c.new_page()
                console.watch(pg)
                login(pg, *who)
                for path in paths:
                    pg.goto(a.base + path + (f"?ids={irc_id},{pd_id}" if path == "/compare" else ""))
                    expect(pg.locator("main h1")).not_to_have_text("Loading…")
                    if path == "/live/sim":
                        expect(pg.locator("#conn")).to_have_text("● live")
                    else:
                        pg.wait_for_load_state("networkidle")
                    if path == detail:
                        expect(pg.locator("#plots .uplot")).to_have_count(4)
                    widths[path] = pg.evaluate("() => document.documentElement.scrollWidth")
                    assert not unlabelled(pg), f"{path}: unlabelled fields {unlabelled(pg)}"
                    want = "/help" if path == "/help" else "/help#" + HELP.get(path, "detail")
                    assert pg.locator("#help-link").get_attribute("href") == want, (path, pg.locator("#help-link").get_attribute("href"))
                    if path == "/help":
                        for sid in set(HELP.values()) | {"detail"}:
                            expect(pg.locator(f"section#{sid}")).to_have_count(1)
                    if path == "/live/sim" and name == "phone":
                        # Scrolled to the bottom, the e-stop is still on screen, and the plots
                        # keep the phone's width.
                        pg.mouse.wheel(0, 5000)
                        pg.wait_for_function("() => window.scrollY > 0")
                        box = pg.locator("#estop").bounding_box()
                        assert box and 0 <= box["y"] and box["y"] + box["height"] <= 844, f"e-stop off screen: {box}"
                        plot = pg.locator("#p-angles").bounding_box()
                        assert plot and plot["width"] >= 330, f"live plot {plot}"
                        seen["phone_estop"] = box
                        pg.mouse.wheel(0, -5000)
                    shot(pg, f"{name}-{name_of(path)}")
                if name == "dark":
                    bg = pg.evaluate("() => getComputedStyle(document.body).backgroundColor")
                    r, g, b = [int(x) for x in re.findall(r"\d+", bg)[:3]]
                    assert r + g + b < 150, f"dark scheme background is {bg}"
                    seen["dark_background"] = bg
                c.close()
            if name == "phone":
                wide = {k: v for k, v in widths.items() if v > 390}
                assert not wide, f"sideways scrolling at 390 px: {wide}"
                seen["phone_widths"] = widths
        seen["experiments"] = {"irc": irc_id, "pd": pd_id, "realtime": rt_id, "identification": ident_id}


if __name__ == "__main__":
    t0 = time.monotonic()
    main()
    print(f"browser run: {time.monotonic() - t0:.1f} s", file=sys.stderr)
