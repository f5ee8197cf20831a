"""Samples as numpy arrays: the JSON export of an experiment turned into one float column
per signal (SI units: s, rad, N m, V; a signal a rig does not measure is NaN)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import numpy.typing as npt

#: The signals of a sample, in export order.
SIGNALS = ("theta_t_ref", "theta_m_ref", "theta_m", "theta_t", "theta_t_est", "gamma_c", "voltage")
#: The digital twin's signals (records of a real rig).
TWIN_SIGNALS = ("theta_m", "theta_t", "theta_t_est", "gamma_c", "voltage")

FloatArray = npt.NDArray[np.float64]


@dataclass
class Samples:
    """An experiment's samples: ``t``, ``seq``, ``flags`` and one array per signal.

    ``samples["theta_m"]`` or ``samples.theta_m`` give a signal; ``twin`` holds the digital
    twin's prediction at each sample (``twin["theta_m"]``), empty if the record has none;
    ``metadata`` is the export's header (gains, trajectory, payload, plant, metrics...).
    """

    t: FloatArray
    seq: npt.NDArray[np.int64]
    flags: npt.NDArray[np.int64]
    signals: dict[str, FloatArray]
    twin: dict[str, FloatArray] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def __getitem__(self, name: str) -> FloatArray:
        if name == "t":
            return self.t
        return self.signals[name]

    def __getattr__(self, name: str) -> FloatArray:
        signals = self.__dict__.get("signals", {})
        if name in signals:
            return signals[name]  # type: ignore[no-any-return]
        raise AttributeError(name)

    def to_pandas(self) -> Any:
        """A DataFrame indexed by ``t``: the signals, ``seq``, ``flags`` and ``twin_*``
        columns (needs pandas: ``pip install rig-gateway-client[pandas]``)."""
        import pandas as pd  # an optional dependency

        cols: dict[str, Any] = {"seq": self.seq, **self.signals, "flags": self.flags}
        cols.update({f"twin_{k}": v for k, v in self.twin.items()})
        df = pd.DataFrame(cols, index=pd.Index(self.t, name="t"))
        df.attrs["metadata"] = self.metadata
        return df


def _column(rows: list[Mapping[str, Any]], key: str) -> FloatArray:
    return np.array([np.nan if r.get(key) is None else r[key] for r in rows], dtype=np.float64)


def from_export(doc: Mapping[str, Any]) -> Samples:
    """Samples from the JSON export (``GET /api/v1/experiments/{id}/samples?format=json``)."""
    rows: list[Mapping[str, Any]] = doc.get("samples", [])
    twin_rows = [r.get("twin") or {} for r in rows]
    has_twin = any(twin_rows)
    return Samples(
        t=_column(rows, "t"),
        seq=np.array([r["seq"] for r in rows], dtype=np.int64),
        flags=np.array([r.get("flags", 0) for r in rows], dtype=np.int64),
        signals={k: _column(rows, k) for k in SIGNALS},
        twin={k: _column(twin_rows, k) for k in TWIN_SIGNALS} if has_twin else {},
        metadata=dict(doc.get("metadata", {})),
    )
