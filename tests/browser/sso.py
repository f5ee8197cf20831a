"""Single sign-on in a real browser: Debian's Chromium (Playwright for Python, no browser
download) signs in to the gateway through an OpenID provider from PyPI (oidc-provider-mock,
started by server/tests/classes.rs). The login page offers the provider and no password
form (the gateway's config turned it off); the provider's own form is filled as a user does;
the dashboard comes back signed in with the role the provider's `groups` claim gives. Then the
instructor makes a course on the Courses page, adds the student and places an assignment; the
student runs it from the assignment's page and sees the score; the instructor sees the class's.

    python tests/browser/sso.py --base URL --chromium /usr/bin/chromium --out DIR --user ada --user prof

Prints one JSON line: for each user, who the dashboard says is signed in.
"""

import argparse
import json
from pathlib import Path

from playwright.sync_api import expect, sync_playwright

FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--disable-default-apps", "--disable-extensions"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", required=True)
    ap.add_argument("--chromium", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--user", action="append", required=True)
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    seen = {}
    errors = []
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=a.chromium, args=FLAGS)

        def sign_in(user):
            ctx = b.new_context(viewport={"width": 1100, "height": 800})
            page = ctx.new_page()
            # Errors of the gateway's pages count (not the provider's, which loads its CSS from
            # a CDN this machine cannot reach); the 401 of "who am I" before signing in is the
            # dashboard finding out, not an error.
            before = {"signed_in": False}

            def console(m, page=page, before=before):
                if m.type != "error" or not page.url.startswith(a.base):
                    return
                if not before["signed_in"] and "status of 401" in m.text:
                    return
                errors.append(f"{page.url}: {m.text}")

            page.on("console", console)
            page.on("pageerror", lambda e, page=page: errors.append(f"{page.url}: uncaught {e}"))
            page.goto(f"{a.base}/")
            expect(page).to_have_url(f"{a.base}/login?next=%2F")
            sso = page.get_by_role("link", name="Sign in with University login")
            expect(sso).to_be_visible()
            seen.setdefault("password_form", page.locator("input[name=password]").count())
            page.screenshot(path=str(out / "sso-login.png"))
            sso.click()
            # The provider's own page: the subject to sign in as.
            page.wait_for_selector("input[name=sub]")
            page.fill("input[name=sub]", user)
            page.get_by_role("button", name="Authorize").click()
            page.wait_for_url(f"{a.base}/")
            before["signed_in"] = True
            who = page.locator("#who a")
            expect(who).to_contain_text(user)
            seen[user] = who.inner_text()
            return ctx, page

        student, teacher = a.user
        ctx, _ = sign_in(student)
        ctx.close()
        # The instructor makes a course, puts the student in it and places an assignment.
        tctx, t = sign_in(teacher)
        t.get_by_role("link", name="Courses").click()
        t.fill("input[name=title]", "Control Systems 2")
        t.fill("input[name=rigs]", "sim")
        t.fill("input[name=max_slot]", "30")
        t.fill("input[name=per_week]", "2")
        t.get_by_role("button", name="Make the course").click()
        t.wait_for_url(f"{a.base}/courses/*")
        seen["course"] = int(t.url.rsplit("/", 1)[1])
        expect(t.locator("main")).to_contain_text("slots up to 30 min, 2 slots a week")
        t.fill("#add input[name=name]", student)
        t.get_by_role("button", name="Add", exact=True).click()
        expect(t.locator("#mlist")).to_contain_text(student)
        form = t.locator("#assign")
        form.locator("input[name=title]").fill("Tip positioning, 0.1 kg")
        form.locator("textarea[name=instructions]").fill("Tune Kc: settle within 4 s with under 25 % overshoot.")
        rows = form.locator(".crit")
        rows.nth(0).locator("input[name=max]").fill("25")
        rows.nth(1).locator("input[name=max]").fill("4")
        t.screenshot(path=str(out / "course-instructor.png"), full_page=True)
        t.get_by_role("button", name="Place the assignment").click()
        t.wait_for_url(f"{a.base}/assignments/*")
        seen["assignment"] = int(t.url.rsplit("/", 1)[1])
        # The student finds it from the Courses page and runs it with a gain of their own.
        sctx, s = sign_in(student)
        s.get_by_role("link", name="Courses").click()
        s.get_by_role("link", name="Control Systems 2").click()
        s.get_by_role("link", name="Tip positioning, 0.1 kg").click()
        s.fill("input[name=kc]", "1.0")
        s.get_by_role("button", name="Run it").click()
        expect(s.locator("#mine")).to_contain_text("/ 100.0", timeout=60_000)
        seen["student_score"] = s.locator("#best").inner_text()
        s.screenshot(path=str(out / "assignment-student.png"), full_page=True)
        # The instructor sees the class's best.
        t.reload()
        expect(t.locator("#class")).to_contain_text(student)
        seen["class_row"] = t.locator("#class tbody tr").first.inner_text()
        t.screenshot(path=str(out / "assignment-instructor.png"), full_page=True)
        for c in (sctx, tctx):
            c.close()
        b.close()
    seen["console_errors"] = errors
    print(json.dumps(seen))


if __name__ == "__main__":
    main()
