"""The result of one simulation run: time, named signals, scenario and metadata."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from bilateral._files import atomic_path

TRAJECTORY_FILE = "trajectory.csv"
META_FILE = "result.json"
#: the formats a run's trajectory can also be written in, beside the CSV (``Result.save(..., formats=...)``)
FORMATS = ("parquet", "mat", "mcap", "rerun")


class RunStatus(StrEnum):
    """How a run ended (``metadata["status"]``; a string, as ``result.json`` holds it)."""

    COMPLETED = "completed"     #: every row (tick) was computed
    STOPPED = "stopped"         #: it stopped early: ``metadata["stop_reason"]`` says when and why
    INVALID = "invalid"         #: it could not be made (a sweep's variant that is not a valid scenario)


@dataclass
class Result:
    """Time series of one run.

    ``signals`` maps a signal name (``q_m``, ``x_s``, ``tau_m``, ``e_P``, ``d_hat_m``, ...)
    to an array of shape (T, k); ``t`` has shape (T,). ``metadata`` holds the mode,
    integration step, control rate, package version, controller, and the run's
    status (``"completed"`` or ``"stopped"``) with the reason of an early stop.
    """

    t: np.ndarray
    signals: dict
    scenario: dict | None = None
    metadata: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"no signal {name!r}; signals are {', '.join(self.signals)}") from None

    @property
    def status(self) -> RunStatus:
        return RunStatus(self.metadata.get("status", "stopped"))

    @property
    def completed(self) -> bool:
        return self.metadata.get("status") == RunStatus.COMPLETED

    @property
    def stop_reason(self) -> str | None:
        return self.metadata.get("stop_reason")

    def columns(self) -> list[str]:
        """CSV column names: ``t`` then ``<signal>_<i>`` (1-based)."""
        return ["t"] + [f"{k}_{i + 1}" for k, v in self.signals.items() for i in range(v.shape[1])]

    def table(self) -> np.ndarray:
        """All signals side by side, (T, 1 + Σk), in :meth:`columns` order."""
        return np.column_stack([self.t] + list(self.signals.values()))

    def to_pandas(self):
        """The trajectory as a ``pandas.DataFrame`` indexed by time (columns as in ``trajectory.csv``)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Result.to_pandas needs pandas (pip install pandas)") from None
        return pd.DataFrame(self.table()[:, 1:], index=pd.Index(self.t, name="t"), columns=self.columns()[1:])

    def save(self, directory, formats=(), robots=None) -> Path:
        """Write ``trajectory.csv`` and ``result.json`` into ``directory``, and the trajectory also in each of
        ``formats`` (:data:`FORMATS`): ``trajectory.parquet`` (the CSV's columns, the metadata in the file's
        key-value metadata; needs pyarrow: ``bilateral[records]``), ``trajectory.mat`` (MATLAB: ``t`` and one
        T × k matrix per signal, ``columns`` and the metadata as JSON text; scipy writes it) and ``run.mcap``
        (an MCAP recording for Foxglove and the MCAP tools: :mod:`bilateral.sim.mcap_record`; ``bilateral[viz]``;
        ``robots``, (master, slave), draw the arms in its scene) and ``run.rrd`` (a rerun recording:
        :mod:`bilateral.sim.rerun_record`; ``bilateral[viz]``; the same scene).

        Each file is written to a temporary name and then renamed: a run killed
        while writing leaves the previous file or none, never a truncated one.
        ``result.json`` is replaced last, so a folder whose ``result.json`` is
        new also holds the matching trajectory.
        """
        formats = check_formats(formats)
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        with atomic_path(d / TRAJECTORY_FILE) as tmp:
            np.savetxt(tmp, self.table(), delimiter=",", header=",".join(self.columns()), comments="", fmt="%.17g")
        meta = {"metadata": self.metadata, "scenario": self.scenario,
                "signals": {k: int(v.shape[1]) for k, v in self.signals.items()}}
        text = json.dumps(meta, indent=2, default=_jsonable)
        if "parquet" in formats:
            write_parquet(d / "trajectory.parquet", self.columns(), self.table(), {"bilateral": text})
        if "mat" in formats:
            from scipy.io import savemat
            with atomic_path(d / "trajectory.mat") as tmp:
                savemat(tmp, {"t": self.t.reshape(-1, 1), **{k: np.asarray(v) for k, v in self.signals.items()},
                              "columns": np.array(self.columns(), dtype=object), "metadata_json": text},
                        do_compression=True, oned_as="column")
        if "mcap" in formats:
            from bilateral.sim.mcap_record import write_mcap
            write_mcap(self, d / "run.mcap", robots)
        if "rerun" in formats:
            from bilateral.sim.rerun_record import write_rerun
            write_rerun(self, d / "run.rrd", robots)
        with atomic_path(d / META_FILE) as tmp:
            tmp.write_text(text)
        return d

    @classmethod
    def load(cls, directory) -> Result:
        """Read a result written by :meth:`save`."""
        d = Path(directory)
        meta = json.loads((d / META_FILE).read_text())
        data = np.loadtxt(d / TRAJECTORY_FILE, delimiter=",", skiprows=1, ndmin=2)
        signals, col = {}, 1
        for name, k in meta["signals"].items():
            signals[name] = data[:, col:col + k]
            col += k
        return cls(data[:, 0], signals, meta.get("scenario"), meta.get("metadata", {}))


def check_formats(formats, allowed=FORMATS, what: str = "run") -> tuple:
    """``formats`` without repeats, each one of ``allowed``, with the extras they need importable (checked before
    anything is computed: a missing extra loses nothing)."""
    out = tuple(dict.fromkeys(formats or ()))
    for f in out:
        if f not in allowed:
            raise ValueError(f"unknown format {f!r} for a {what}; choose from {', '.join(allowed)} (the CSV is "
                             "always written)")
    if "parquet" in out:
        require_pyarrow()
    if "mcap" in out:
        from bilateral.sim.mcap_record import require_mcap
        require_mcap()
    if "rerun" in out:
        from bilateral.sim.rerun_record import require_rerun
        require_rerun()
    return out


def require_pyarrow():
    """pyarrow, or a one-line error naming the extra that brings it."""
    try:
        import pyarrow
    except ImportError:
        raise ImportError('Parquet needs pyarrow (pip install "bilateral[records]")') from None
    return pyarrow


def write_parquet(path: Path, columns, table: np.ndarray, metadata: dict | None = None) -> Path:
    """A numeric table as Parquet (one float64 column per name; ``metadata``: the file's key-value metadata)."""
    pa = require_pyarrow()
    import pyarrow.parquet as pq
    t = pa.table({c: table[:, i] for i, c in enumerate(columns)})
    if metadata:
        t = t.replace_schema_metadata({k.encode(): v.encode() for k, v in metadata.items()})
    with atomic_path(path) as tmp:
        pq.write_table(t, tmp)
    return path


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot store {type(o).__name__} in result.json")
