"""The client against a real gateway: RIG_GATEWAY_URL and RIG_GATEWAY_TOKEN (an admin's),
and RIG_GATEWAY_TEST_STUDENT / RIG_GATEWAY_TEST_PASSWORD for the password login. The
gateway's own test suite starts the binary and runs this file (server/tests/tools.rs).

    python -m unittest discover -s clients/python/tests -v
"""

from __future__ import annotations

import os
import tempfile
import unittest

import numpy as np

from rig_gateway import Client, ExperimentFailed, ProblemError, Samples


class ClientTest(unittest.TestCase):
    c: Client

    @classmethod
    def setUpClass(cls) -> None:
        if not os.environ.get("RIG_GATEWAY_URL"):
            raise unittest.SkipTest("RIG_GATEWAY_URL is not set: no gateway to test against")
        cls.c = Client()

    def test_run_waits_with_progress_and_loads_samples(self) -> None:
        seen: list[float] = []
        e = self.c.run(rig="sim", duration_s=2.0, pacing="realtime",
                       progress=lambda x: seen.append(float(x["progress"])))
        self.assertEqual(e["status"], "succeeded")
        self.assertGreaterEqual(len(seen), 2, "progress is reported while it runs")
        self.assertEqual(seen, sorted(seen))
        self.assertEqual(seen[-1], 1.0)
        s = self.c.samples(e["id"])
        self.assertIsInstance(s, Samples)
        self.assertEqual(len(s), e["sample_count"])
        self.assertEqual(len(s), 1000)
        np.testing.assert_array_equal(s.seq, np.arange(1000))
        np.testing.assert_allclose(s.t, np.arange(1000) * 0.002, atol=1e-9)
        self.assertTrue(np.all(np.isfinite(s.theta_m)) and np.all(np.isfinite(s["gamma_c"])))
        self.assertAlmostEqual(float(np.max(s.theta_t_ref)), 0.5, places=6)
        self.assertEqual(s.metadata["duration_s"], 2.0)
        self.assertEqual(s.twin, {}, "a simulated rig's record has no twin")

        df = self.c.dataframe(e["id"])
        self.assertEqual(len(df), 1000)
        self.assertEqual(df.index.name, "t")
        self.assertIn("theta_t_est", df.columns)
        self.assertAlmostEqual(float(df["theta_m"].iloc[-1]), float(s.theta_m[-1]))

    def test_problems_name_the_field_and_the_range(self) -> None:
        with self.assertRaises(ProblemError) as cm:
            self.c.submit(rig="sim", duration_s=1000)
        p = cm.exception
        self.assertEqual((p.status, p.kind, p.field), (422, "validation", "duration_s"))
        self.assertIn("600", p.detail)
        with self.assertRaises(ProblemError) as cm:
            self.c.experiment(987654)
        self.assertEqual((cm.exception.status, cm.exception.kind), (404, "not-found"))
        with self.assertRaises(ProblemError) as cm:
            Client(token="rgw_not_a_token").rigs()
        self.assertEqual(cm.exception.status, 401)

    def test_a_failed_run_raises_with_its_error(self) -> None:
        a = self.c.submit(rig="sim", duration_s=30, pacing="realtime")
        self.c.cancel(a["id"])
        with self.assertRaises(ExperimentFailed) as cm:
            self.c.wait(a["id"], timeout=60)
        self.assertEqual(cm.exception.experiment["status"], "cancelled")
        self.assertEqual(self.c.wait(a["id"], check=False)["status"], "cancelled")

    def test_live_stream_has_every_sample_of_a_run(self) -> None:
        it = self.c.stream(rig="sim")
        first = next(it)  # subscribed: the idle arm's samples flow
        self.assertIn("tick", first)
        a = self.c.submit(rig="sim", duration_s=1.0, pacing="realtime")
        seqs = []
        for s in it:
            if s.get("experiment") == a["id"]:
                seqs.append(s["seq"])
                if s["seq"] == 499:
                    break
        it.close()
        self.assertEqual(seqs, list(range(500)))
        self.assertEqual(self.c.wait(a["id"])["status"], "succeeded")

    def test_download_mcap_and_csv(self) -> None:
        e = self.c.run(rig="sim", duration_s=0.2)
        with tempfile.TemporaryDirectory() as d:
            n = self.c.download(e["id"], os.path.join(d, "x.mcap"), format="mcap")
            with open(os.path.join(d, "x.mcap"), "rb") as f:
                self.assertEqual(f.read(8), b"\x89MCAP0\r\n")
            self.assertEqual(os.path.getsize(os.path.join(d, "x.mcap")), n)
            self.c.download(e["id"], os.path.join(d, "x.csv"))
            with open(os.path.join(d, "x.csv")) as f:
                lines = [line for line in f if not line.startswith("#")]
            self.assertEqual(len(lines), 1 + 100)

    def test_password_login(self) -> None:
        user, password = os.environ.get("RIG_GATEWAY_TEST_STUDENT"), os.environ.get("RIG_GATEWAY_TEST_PASSWORD")
        if not user or not password:
            self.skipTest("no student account given")
        c = Client(token="")
        with self.assertRaises(ProblemError) as cm:
            c.login(user, "wrong")
        self.assertEqual(cm.exception.status, 401)
        me = c.login(user, password)
        self.assertEqual((me["name"], me["role"]), (user, "student"))
        self.assertEqual(c.me()["via"], "session")
        e = c.run(rig="sim", duration_s=0.1)
        self.assertEqual(e["owner"], user)


if __name__ == "__main__":
    unittest.main()
