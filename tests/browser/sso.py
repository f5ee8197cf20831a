"""Single sign-on in a real browser: Debian's Chromium (Playwright for Python, no browser
download) signs in to the gateway through an OpenID provider from PyPI (oidc-provider-mock,
started by server/tests/classes.rs). The login page offers the provider and no password
form (the gateway's config turned it off); the provider's own form is filled as a user does;
the dashboard comes back signed in with the role the provider's `groups` claim gives.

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
        for user in a.user:
            ctx = b.new_context(viewport={"width": 1100, "height": 700})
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
            page.screenshot(path=str(out / f"sso-{user}.png"))
            ctx.close()
        b.close()
    seen["console_errors"] = errors
    print(json.dumps(seen))


if __name__ == "__main__":
    main()
