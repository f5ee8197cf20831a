"""An LTI 1.3 platform (an LMS) made of the published `lti1p3platform` library, driving the
gateway as a tool the way a course does (server/tests/classes.rs runs it):

  registration -> an instructor's launch -> an assignment -> Deep Linking (the tool's signed
  answer checked by the platform) -> the roster by Names and Role Provisioning -> a student's
  launch of the placed link -> a run -> the score posted to the platform's gradebook (AGS,
  the tool's token checked by the platform) -> refusals (a bad signature, audience, expiry,
  replay, deployment; a student acting in another course).

The library signs the id_tokens, issues the service tokens against the tool's JWKS and checks
the tool's deep-linking answer; this file is only its web server (http.server) and a browser
(requests, following the forms). It prints one JSON object: what each step saw.

    python tests/lti/platform.py GATEWAY_URL ADMIN_TOKEN
"""

import html
import json
import re
import sys
import threading
import time
import typing as t
import urllib.parse
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import jwt
import requests
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import rsa
from lti1p3platform.ltiplatform import LTI1P3PlatformConfAbstract
from lti1p3platform.message_launch import LTIAdvantageMessageLaunchAbstract
from lti1p3platform.registration import Registration
from lti1p3platform.request import Request

GW, ADMIN = sys.argv[1].rstrip("/"), sys.argv[2]
CLIENT_ID, DEPLOYMENT = "rig-gateway-tool", "d1"
LEARNER = "http://purl.imsglobal.org/vocab/lis/v2/membership#Learner"
INSTRUCTOR = "http://purl.imsglobal.org/vocab/lis/v2/membership#Instructor"


def pem_pair():
    k = rsa.generate_private_key(public_exponent=65537, key_size=2048)
    priv = k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()).decode()
    pub = k.public_key().public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo).decode()
    return priv, pub


PRIV, PUB = pem_pair()
ROGUE_PRIV, _ = pem_pair()  # a key the platform never published


class Lms:
    """The platform's state: who is launching what, the members, the gradebook."""

    def __init__(self):
        self.base = ""
        self.launch: t.Dict[str, t.Any] = {}
        self.members = [
            {"user_id": "inst-1", "name": "Iris Instructor", "email": "iris@uni.example", "roles": [INSTRUCTOR], "status": "Active"},
            {"user_id": "stu-1", "name": "Ada Lovelace", "email": "ada@uni.example", "roles": [LEARNER], "status": "Active"},
            {"user_id": "stu-2", "name": "Bob Byte", "email": "bob@uni.example", "roles": [LEARNER], "status": "Active"},
            {"user_id": "stu-3", "name": "Gone Student", "email": "gone@uni.example", "roles": [LEARNER], "status": "Inactive"},
        ]
        self.lineitems: t.List[t.Dict[str, t.Any]] = []
        self.scores: t.List[t.Dict[str, t.Any]] = []
        self.placed: t.List[t.Dict[str, t.Any]] = []
        self.tokens_issued = 0
        self.service_refusals: t.List[str] = []


LMS = Lms()


def registration() -> Registration:
    return (
        Registration()
        .set_iss(LMS.base)
        .set_client_id(CLIENT_ID)
        .set_deployment_id(DEPLOYMENT)
        .set_launch_url(f"{GW}/api/v1/lti/launch")
        .set_deeplink_launch_url(f"{GW}/api/v1/lti/launch")
        .set_oidc_login_url(f"{GW}/api/v1/lti/login")
        .set_tool_key_set_url(f"{GW}/api/v1/lti/jwks")
        .set_platform_public_key(PUB)
        .set_platform_private_key(PRIV)
    )


class Platform(LTI1P3PlatformConfAbstract):
    def init_platform_config(self, **kwargs):
        pass

    def get_registration_by_params(self, **kwargs):
        return registration()


class Req(Request):
    def build_metadata(self, request):
        return request


class Launch(LTIAdvantageMessageLaunchAbstract):
    def render_launch_form(self, launch_data, **kwargs):
        return launch_data

    def prepare_launch(self, preflight_response):
        l = LMS.launch
        self.set_user_data(l["user"], l["roles"], l.get("name"), l.get("email"))
        self.set_launch_context_claim(l["context"], context_title=l.get("title"))
        self.set_resource_link_claim(l.get("link", "link-0"))
        if l.get("custom"):
            self.set_custom_parameters_claim(l["custom"])
        self.set_nrps(f"{LMS.base}/nrps/{l['context']}")
        self.set_ags(f"{LMS.base}/lineitems", l.get("lineitem"))
        if l.get("deep_link"):
            self.set_dl(f"{LMS.base}/dl-return", title="Flexible arm", accept_types={"ltiResourceLink"})


def platform() -> Platform:
    p = Platform()
    p.get_registration()
    return p


class Handler(BaseHTTPRequestHandler):
    def log_message(self, *a):
        pass

    def send(self, code, body, ctype="application/json"):
        data = body.encode() if isinstance(body, str) else json.dumps(body).encode()
        self.send_response(code)
        self.send_header("content-type", ctype)
        self.send_header("content-length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def form(self):
        n = int(self.headers.get("content-length", "0"))
        return dict(urllib.parse.parse_qsl(self.rfile.read(n).decode()))

    def bearer_ok(self, scope):
        auth = self.headers.get("authorization", "")
        try:
            ok = auth.startswith("Bearer ") and platform().validate_token(auth[7:], allowed_scopes=[scope])
        except Exception as e:  # the library raises on a bad token
            ok = False
            LMS.service_refusals.append(str(e))
        if not ok:
            self.send(401, {"error": "invalid token"})
        return ok

    def do_GET(self):
        u = urllib.parse.urlparse(self.path)
        q = dict(urllib.parse.parse_qsl(u.query))
        if u.path == "/jwks":
            return self.send(200, platform().get_jwks())
        if u.path == "/auth":
            # The tool's authentication request: the library checks it and signs the launch.
            l = Launch(Req({"method": "GET", "get_data": q, "form_data": {}}), platform())
            try:
                data = l.lti_launch()
            except Exception as e:
                return self.send(400, {"error": repr(e)})
            page = (
                f'<form method="post" action="{html.escape(data["launch_url"])}">'
                f'<input type="hidden" name="id_token" value="{data["id_token"]}">'
                f'<input type="hidden" name="state" value="{html.escape(data["state"])}"></form>'
            )
            return self.send(200, page, "text/html")
        if u.path.startswith("/nrps/"):
            if not self.bearer_ok("https://purl.imsglobal.org/spec/lti-nrps/scope/contextmembership.readonly"):
                return
            return self.send(200, {"id": self.path, "context": {"id": u.path[6:]}, "members": LMS.members},
                             "application/vnd.ims.lti-nrps.v2.membershipcontainer+json")
        return self.send(404, {"error": "no such path"})

    def do_POST(self):
        u = urllib.parse.urlparse(self.path)
        if u.path == "/token":
            try:
                tok = platform().get_access_token(self.form())
            except Exception as e:
                LMS.service_refusals.append(repr(e))
                return self.send(400, {"error": "invalid_client", "error_description": repr(e)})
            LMS.tokens_issued += 1
            return self.send(200, tok)
        if u.path == "/dl-return":
            # The tool's signed answer, checked by the library against the tool's JWKS.
            items = platform().validate_deeplinking_resp(self.form())
            for it in items:
                li = it.get("lineItem")
                if li:
                    LMS.lineitems.append({"id": f"{LMS.base}/lineitems/{len(LMS.lineitems) + 1}", **li})
                LMS.placed.append({**it, "lineitem": LMS.lineitems[-1]["id"] if li else None})
            return self.send(200, {"placed": len(items)})
        m = re.fullmatch(r"/lineitems/(\d+)/scores", u.path)
        if m:
            if not self.bearer_ok("https://purl.imsglobal.org/spec/lti-ags/scope/score"):
                return
            n = int(self.headers.get("content-length", "0"))
            body = json.loads(self.rfile.read(n))
            LMS.scores.append({"lineitem": int(m.group(1)), "content_type": self.headers.get("content-type"), **body})
            return self.send(200, {})
        return self.send(404, {"error": "no such path"})


def browser():
    s = requests.Session()
    return s


def login(s, login_hint="x", deployment=DEPLOYMENT, iss=None):
    """The platform's third-party-initiated login; returns the tool's answer."""
    q = {"iss": iss or LMS.base, "login_hint": login_hint, "target_link_uri": f"{GW}/api/v1/lti/launch",
         "lti_message_hint": "m", "client_id": CLIENT_ID, "lti_deployment_id": deployment}
    return s.get(f"{GW}/api/v1/lti/login", params=q, allow_redirects=False)


def form_fields(page):
    action = re.search(r'action="([^"]+)"', page).group(1)
    fields = dict(re.findall(r'name="([^"]+)" value="([^"]*)"', page))
    return html.unescape(action), {k: html.unescape(v) for k, v in fields.items()}


def launch(s, who, **kw):
    """A whole launch in the browser `s` as `who`; returns (status, location, id_token, state)."""
    LMS.launch = {**who, **kw}
    r = login(s, who["user"])
    assert r.status_code == 302, (r.status_code, r.text)
    r = s.get(r.headers["location"])
    assert r.status_code == 200, r.text
    action, f = form_fields(r.text)
    r = s.post(action, data=f, allow_redirects=False)
    return r.status_code, r.headers.get("location"), f["id_token"], f["state"], r


def api(s, method, path, **kw):
    h = {"origin": GW}
    return s.request(method, f"{GW}{path}", headers=h, **kw)


def crafted(s, who, change):
    """A fresh login whose launch carries an id_token the test made (changed by `change`)."""
    LMS.launch = who
    r = login(s, who["user"])
    q = dict(urllib.parse.parse_qsl(urllib.parse.urlparse(r.headers["location"]).query))
    now = int(time.time())
    claims = {
        "iss": LMS.base, "aud": CLIENT_ID, "sub": who["user"], "iat": now, "exp": now + 300, "nonce": q["nonce"],
        "https://purl.imsglobal.org/spec/lti/claim/message_type": "LtiResourceLinkRequest",
        "https://purl.imsglobal.org/spec/lti/claim/version": "1.3.0",
        "https://purl.imsglobal.org/spec/lti/claim/deployment_id": DEPLOYMENT,
        "https://purl.imsglobal.org/spec/lti/claim/roles": who["roles"],
        "https://purl.imsglobal.org/spec/lti/claim/context": {"id": who["context"]},
    }
    key = change(claims) or PRIV
    token = jwt.encode(claims, key, algorithm="RS256")
    r = s.post(f"{GW}/api/v1/lti/launch", data={"id_token": token, "state": q["state"]}, allow_redirects=False)
    return r.status_code, r.json().get("detail", "") if r.headers.get("content-type", "").startswith("application/problem") else r.text


def main():
    srv = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    LMS.base = f"http://127.0.0.1:{srv.server_address[1]}"
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    out: t.Dict[str, t.Any] = {}
    admin = {"authorization": f"Bearer {ADMIN}"}

    # Registration, as the admin pastes the LMS's values.
    reg = {"name": "Test Moodle", "issuer": LMS.base, "client_id": CLIENT_ID, "deployments": [DEPLOYMENT],
           "auth_login_url": f"{LMS.base}/auth", "auth_token_url": f"{LMS.base}/token", "jwks_url": f"{LMS.base}/jwks"}
    r = requests.post(f"{GW}/api/v1/lti/platforms", json=reg, headers=admin)
    out["register"] = r.status_code
    out["tool"] = requests.get(f"{GW}/api/v1/lti/tool", headers=admin).json()

    iris = {"user": "inst-1", "roles": [INSTRUCTOR], "name": "Iris Instructor", "email": "iris@uni.example",
            "context": "ctl-2", "title": "Control Systems 2"}
    inst = browser()
    code, loc, _, _, _ = launch(inst, iris)
    out["instructor_launch"] = [code, loc]
    course = int(loc.rsplit("/", 1)[1])
    out["course"] = course
    me = api(inst, "GET", "/api/v1/auth/me").json()
    out["instructor_me"] = [me["name"], me["role"]]

    # The instructor's assignment: the paper's tip positioning with 0.1 kg, graded on metrics.
    a = {"title": "Tip positioning, 0.1 kg", "instructions": "Tune the IRC gain so the tip settles.",
         "task": {"rig": "sim", "payload": {"mass_kg": 0.1}, "duration_s": 3.0},
         "criteria": [{"metric": "overshoot_pct", "max": 50.0, "points": 60},
                      {"metric": "settling_time_s", "max": 0.01, "points": 40}]}
    r = api(inst, "POST", f"/api/v1/courses/{course}/assignments", json=a)
    out["assignment_create"] = r.status_code
    aid = r.json().get("id")
    out["assignment"] = aid

    # Deep Linking: the LMS asks the tool for content; the instructor picks the assignment.
    code, loc, _, _, _ = launch(inst, iris, deep_link=True)
    out["deep_link_launch"] = [code, loc]
    page = inst.get(f"{GW}{loc}").text
    action, f = form_fields(page)
    assert f["assignment"] == str(aid), f
    r = api(inst, "POST", action, data=f)
    back, f = form_fields(r.text)
    out["deep_link_csp"] = r.headers.get("content-security-policy")
    r = inst.post(back, data=f)
    out["deep_link_return"] = r.status_code
    out["placed"] = LMS.placed

    # The roster from the LMS (Names and Role Provisioning).
    r = api(inst, "POST", f"/api/v1/courses/{course}/roster/sync")
    out["roster"] = [r.status_code, r.json()]
    out["members"] = api(inst, "GET", f"/api/v1/courses/{course}/members").json()

    # Ada launches the placed link and makes a run for the assignment.
    ada_who = {"user": "stu-1", "roles": [LEARNER], "name": "Ada Lovelace", "email": "ada@uni.example",
               "context": "ctl-2", "title": "Control Systems 2"}
    ada = browser()
    placed = LMS.placed[0]
    code, loc, ada_token, ada_state, _ = launch(ada, ada_who, custom=placed["custom"], lineitem=placed["lineitem"])
    out["student_launch"] = [code, loc]
    out["student_me"] = api(ada, "GET", "/api/v1/auth/me").json()["name"]
    r = api(ada, "POST", f"/api/v1/assignments/{aid}/runs", json={"payload": {"mass_kg": 0.0}})
    out["fixed_field"] = [r.status_code, r.json().get("detail")]
    r = api(ada, "POST", f"/api/v1/assignments/{aid}/runs", json={"trajectory": {"kind": "bezier", "target_rad": 0.1}})
    out["easier_trajectory"] = [r.status_code, r.json().get("detail")]
    r = api(ada, "POST", f"/api/v1/assignments/{aid}/runs", json={"seed": 3})
    out["run"] = r.status_code
    run = r.json()["id"]
    out["run_id"] = run
    deadline = time.time() + 120
    while time.time() < deadline and not LMS.scores:
        time.sleep(0.2)
    out["scores"] = LMS.scores
    out["student_view"] = api(ada, "GET", f"/api/v1/assignments/{aid}").json()
    out["class_scores"] = api(inst, "GET", f"/api/v1/assignments/{aid}/scores").json()
    # The course's instructor reads the run made for it, not the student's other runs.
    out["instructor_reads_run"] = api(inst, "GET", f"/api/v1/experiments/{run}").status_code
    r = api(ada, "POST", "/api/v1/experiments", json={"rig": "sim", "duration_s": 0.5})
    out["instructor_reads_private"] = api(inst, "GET", f"/api/v1/experiments/{r.json()['id']}").status_code
    out["instructor_deletes_run"] = api(inst, "DELETE", f"/api/v1/experiments/{run}").status_code
    out["student_reads_scores"] = api(ada, "GET", f"/api/v1/assignments/{aid}/scores").status_code

    # Refusals.
    other = browser()
    ref: t.Dict[str, t.Any] = {}
    ref["replayed_same_state"] = ada.post(f"{GW}/api/v1/lti/launch", data={"id_token": ada_token, "state": ada_state},
                                          allow_redirects=False).status_code

    def replay(c):
        return None

    def bad_sig(c):
        return ROGUE_PRIV

    def bad_aud(c):
        c["aud"] = "another-tool"

    def expired(c):
        c["iat"], c["exp"] = c["iat"] - 900, c["iat"] - 600

    def bad_dep(c):
        c["https://purl.imsglobal.org/spec/lti/claim/deployment_id"] = "d-unknown"

    def other_nonce(c):
        c["nonce"] = "not-the-login-nonce"

    for name, ch in [("wrong_signature", bad_sig), ("wrong_audience", bad_aud), ("expired", expired),
                     ("unknown_deployment", bad_dep), ("replayed_other_nonce", other_nonce)]:
        ref[name] = crafted(other, ada_who, ch)
    ref["good_crafted"] = crafted(other, ada_who, replay)[0]
    r = login(other, "x", iss="http://127.0.0.1:1")
    ref["unknown_issuer"] = [r.status_code, r.json().get("detail")]
    r = login(other, "x", deployment="d-nope")
    ref["unknown_deployment_login"] = r.status_code

    # Another course (another context), and Ada acting in it.
    code, loc, _, _, _ = launch(inst, {**iris, "context": "ctl-9", "title": "Other course"})
    other_course = int(loc.rsplit("/", 1)[1])
    r = api(inst, "POST", f"/api/v1/courses/{other_course}/assignments", json={**a, "title": "Other"})
    other_aid = r.json()["id"]
    ref["cross_course_read"] = api(ada, "GET", f"/api/v1/courses/{other_course}").status_code
    ref["cross_course_run"] = api(ada, "POST", f"/api/v1/assignments/{other_aid}/runs", json={}).status_code
    ref["cross_course_members"] = api(ada, "GET", f"/api/v1/courses/{other_course}/members").status_code
    ref["student_places_assignment"] = api(ada, "POST", f"/api/v1/courses/{course}/assignments", json=a).status_code
    out["refusals"] = ref
    out["tokens_issued"] = LMS.tokens_issued
    out["service_refusals"] = LMS.service_refusals
    print(json.dumps(out))


if __name__ == "__main__":
    main()
