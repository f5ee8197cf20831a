"""rig-gateway's Python client: submit experiments to the flexible-arm lab rig, wait for
them, load their samples into numpy or pandas, and stream live samples.

    >>> from rig_gateway import Client
    >>> c = Client("http://127.0.0.1:8080", token="rgw_...")
    >>> e = c.run(rig="sim", payload={"mass_kg": 0.3}, progress=True)
    >>> s = c.samples(e["id"])
    >>> s.theta_m.max(), e["metrics"]["overshoot_pct"]
"""

from .client import TERMINAL, Client
from .errors import ExperimentFailed, ProblemError, RigGatewayError, WaitTimeout
from .samples import SIGNALS, TWIN_SIGNALS, Samples, from_export

__all__ = [
    "Client",
    "ExperimentFailed",
    "ProblemError",
    "RigGatewayError",
    "Samples",
    "SIGNALS",
    "TERMINAL",
    "TWIN_SIGNALS",
    "WaitTimeout",
    "from_export",
]
__version__ = "0.1.0"
