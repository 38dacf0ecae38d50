"""Many variants of one scenario: parameter grids and Monte Carlo, resumable, local or on a cluster.

A sweep is a list of *variants* (values for some scenario keys), each run with
one or more controllers. Variants come from a grid (``--set KEY=V1,V2,...``, the
Cartesian product of all sets) and/or from Monte Carlo draws (``--monte-carlo N
--seed S --vary KEY=DIST``). Draw ``i`` uses its own generator seeded with
``(S, i)``, so a variant does not depend on chunking, worker count or machine:
local and distributed runs give identical results. Each draw also sets its
run's ``simulation.seed`` (:func:`run_seed`; sensor noise, network jitter and
losses), unless ``--vary`` names that key.

Keys are dotted paths into the scenario, with list indices where needed:
``slave.masses_kg``, ``slave.masses_kg[1]``, ``master.disturbance[1].amplitude``.
Distributions: ``uniform(a,b)``, ``normal(mean,std)``, ``scale(a,b)`` (the
scenario's own value times U(a, b), drawn per element), ``offset(a,b)`` (the
value plus U(a, b), per element).

The work is split into chunks; every finished chunk is written to
``OUT/chunks/`` at once, so an interrupted sweep started again with the same
arguments resumes with the missing chunks only. The results table
(``OUT/runs.csv``, and ``OUT/runs.parquet`` when pyarrow is installed) has one
row per run: the varied values and the per-phase metrics.

Variant ``i`` is computed on its own where it runs (:func:`variant`), and at
most two chunks per worker are queued, so a sweep of any size starts at once.
A variant that is not a valid scenario, or that a controller cannot be built
for, is an ``invalid`` row with its reason. The output folder is locked for
the sweep (a second sweep into it is refused), and Ctrl-C stops the workers at
once, keeping every finished chunk (:class:`SweepInterrupted`).
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import re
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from bilateral._files import LockBusy, atomic_path, file_lock
from bilateral.sim.plants import PlantError, require_plant
from bilateral.sim.result import RunStatus
from bilateral.studies.metrics import run_metrics
from bilateral.studies.pool import WorkerDied, run_dask, run_local
from bilateral.studies.reader import get_key, parse_key, set_key
from bilateral.studies.scenario import ScenarioError, UnknownKeyError, parse_scenario, read_scenario_data

DISTRIBUTIONS = ("uniform", "normal", "scale", "offset")


class SweepError(ScenarioError):
    """A sweep that cannot be run; the message says why."""


# -- specification ------------------------------------------------------------------------

def parse_value(text: str):
    t = text.strip()
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    for kind in (int, float):                    # a whole number stays one (simulation.seed=1,2)
        try:
            return kind(t)
        except ValueError:
            pass
    return t


def parse_set(arg: str):
    """``KEY=V1,V2,...`` → ``(key, [values])``."""
    if "=" not in arg:
        raise SweepError(f"--set needs KEY=V1,V2,... (got {arg!r})")
    key, values = arg.split("=", 1)
    parse_key(key)
    vals = [parse_value(v) for v in values.split(",") if v.strip()]
    if not vals:
        raise SweepError(f"--set {key}: no values")
    return key.strip(), vals


def parse_vary(arg: str):
    """``KEY=dist(a,b)`` → ``(key, dist, (a, b))``."""
    m = re.fullmatch(r"\s*([^=]+?)\s*=\s*([a-z_]+)\s*\(\s*([^,()]+)\s*,\s*([^,()]+)\s*\)\s*", arg)
    if not m:
        raise SweepError(f"--vary needs KEY=DIST(a,b) with DIST one of {', '.join(DISTRIBUTIONS)} (got {arg!r})")
    key, dist, a, b = m.groups()
    parse_key(key)
    if dist not in DISTRIBUTIONS:
        raise SweepError(f"--vary {key}: unknown distribution {dist!r} (choose from {', '.join(DISTRIBUTIONS)})")
    try:
        a, b = float(a), float(b)
    except ValueError:
        raise SweepError(f"--vary {key}: the parameters of {dist} must be numbers") from None
    if dist == "normal" and b < 0 or dist != "normal" and b < a:
        raise SweepError(f"--vary {key}: {dist}({a:g},{b:g}) is empty or has a negative spread")
    return key.strip(), dist, (a, b)


@dataclass(frozen=True)
class SweepSpec:
    """What to run: the scenario, controllers, grid, Monte Carlo draws."""

    scenario: str
    controllers: tuple
    grid: tuple = ()             #: ((key, (values...)), ...)
    monte_carlo: int = 0
    seed: int = 0
    vary: tuple = ()             #: ((key, dist, (a, b)), ...)
    chunk_size: int = 20

    def to_json(self) -> dict:
        return json.loads(json.dumps(asdict(self)))


def draw(value, dist, params, rng):
    """One draw of ``dist`` for a scenario value (a number or a list of numbers)."""
    a, b = params
    base = np.asarray(value, dtype=float)
    if dist == "uniform":
        x = rng.uniform(a, b, base.shape)
    elif dist == "normal":
        x = rng.normal(a, b, base.shape)
    elif dist == "scale":
        x = base * rng.uniform(a, b, base.shape)
    else:
        x = base + rng.uniform(a, b, base.shape)
    return x.tolist() if isinstance(value, list) else float(x)


def grid_points(spec: SweepSpec) -> int:
    """Number of grid points (1 without a grid)."""
    return math.prod(len(vals) for _, vals in spec.grid) if spec.grid else 1


def variant_count(spec: SweepSpec) -> int:
    """Number of variants: grid points × Monte Carlo draws (each grid point once without draws)."""
    return grid_points(spec) * max(1, spec.monte_carlo)


def grid_point(spec: SweepSpec, g: int) -> dict:
    """The ``{key: value}`` of grid point ``g`` (the Cartesian product in the order of ``itertools.product``)."""
    point = {}
    for key, vals in reversed(spec.grid):
        g, j = divmod(g, len(vals))
        point[key] = vals[j]
    return dict(reversed(list(point.items())))


def variant(spec: SweepSpec, base: dict, index: int) -> dict:
    """Variant ``index`` of ``spec`` as ``{key: value}``, computed on its own: grid point ``index // N``,
    Monte Carlo draw ``index % N`` from a generator seeded with ``(seed, draw)``."""
    n = max(1, spec.monte_carlo)
    g, i = divmod(index, n)
    var = grid_point(spec, g)
    if spec.monte_carlo <= 0:
        return var
    data = with_values(base, var)
    rng = np.random.default_rng([spec.seed, i])
    for key, dist, params in spec.vary:
        try:
            base_value = get_key(data, key)
        except SweepError:
            base_value = 0.0             # uniform/normal of a key the file leaves at its default
        var[key] = draw(base_value, dist, params, rng)
    if not any(key == RUN_SEED_KEY for key, _, _ in spec.vary):
        var[RUN_SEED_KEY] = run_seed(spec.seed, i)
    return var


#: the key of a run's own random numbers (sensor noise, network jitter and losses); every Monte Carlo draw sets it
RUN_SEED_KEY = "simulation.seed"


def run_seed(seed: int, draw_index: int) -> int:
    """The ``simulation.seed`` of Monte Carlo draw ``draw_index``: a function of the sweep's seed and the draw
    alone (never of chunking or workers), drawn from its own stream so that the varied values stay as they were."""
    return int(np.random.SeedSequence([seed, draw_index, 1]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def _numeric(value) -> bool:
    """A number or a non-empty list of numbers (booleans excluded): what a distribution can act on."""
    if isinstance(value, list):
        return bool(value) and all(_numeric(v) and not isinstance(v, list) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _flat(prefix, value):
    if isinstance(value, list):
        return {f"{prefix}[{i}]": v for i, v in enumerate(value)}
    return {prefix: value}


def with_values(base: dict, var: dict) -> dict:
    """``base`` with the values of ``var`` set, copying only the tables and lists on the way to each key.

    ``base`` is left unchanged; the parts of it no key touches are shared.
    """
    data = dict(base)
    copied = {id(data)}
    for key, value in var.items():
        node = data
        for tok in parse_key(key)[:-1]:
            try:
                child = node[tok]
            except (KeyError, IndexError, TypeError):
                break                               # set_key reports it (or creates the table)
            if isinstance(child, (dict, list)) and id(child) not in copied:
                child = dict(child) if isinstance(child, dict) else list(child)
                copied.add(id(child))
                node[tok] = child
            node = child
        set_key(data, key, value)
    return data


def run_chunk(args) -> list[dict]:
    """Run one chunk (variant indices ``first … last − 1``) for every controller; one row per run.

    A variant that is not a valid scenario, a controller that cannot be built
    for it and a run too large to make are recorded as ``invalid`` rows with
    the one-line reason; the chunk goes on.
    """
    from bilateral.sim.engine import simulate
    from bilateral.sim.options import SimulationError
    from bilateral.sim.plants import PlantError
    base, source, controllers, (first, last), spec, engine = args
    rows = []
    for index in range(first, last):
        var = variant(spec, base, index)
        values = {}
        for k, v in var.items():
            values.update(_flat(k, v))

        def row(name, **outcome):          # columns: variant, controller, the varied values, the outcome
            return {"variant": index, "controller": name, **values, **outcome}
        try:
            sc = parse_scenario(with_values(base, var), source, copy=False)    # a fresh dict, never changed
        except ScenarioError as err:       # e.g. a draw that made a mass negative: record it, go on
            rows.extend(row(name, status=RunStatus.INVALID, stop_reason=str(err)) for name in controllers)
            continue
        for name in controllers:
            try:
                res = simulate(sc.system, sc.controller(name), sc.options, engine=engine,
                               plant_settings=sc.plant_settings)
            except (ScenarioError, SimulationError, PlantError) as err:
                rows.append(row(name, status=RunStatus.INVALID, stop_reason=str(err)))
                continue
            metrics = {}
            for phase, m in run_metrics(res, sc.phases).items():
                for mk, mv in m.items():
                    metrics.update(_flat(f"{phase}.{mk}", mv))     # per-joint lists: one column per joint
            rows.append(row(name, status=res.metadata["status"], stop_reason=res.stop_reason or "",
                            plant=res.metadata["plant"], **metrics))
    return rows


# -- running --------------------------------------------------------------------------------

@dataclass
class SweepOutcome:
    rows: list = field(default_factory=list)
    table: Path | None = None
    parquet: Path | None = None
    mat: Path | None = None
    figures: list = field(default_factory=list)
    resumed_chunks: int = 0
    ran_chunks: int = 0


def _write_rows(path: Path, rows: list[dict]):
    cols = list(dict.fromkeys(k for r in rows for k in r))
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:    # a chunk file exists only once complete
        w = csv.writer(fh)
        w.writerow(cols)
        w.writerows([["" if v is None else v for v in map(r.get, cols)] for r in rows])


def _read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return [{k: _cell(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def _cell(v):
    """A table cell as written by :func:`_write_rows`: empty → None, then an integer, a float, or the text."""
    if v == "":
        return None
    digits = v[1:] if v[:1] == "-" else v
    if digits.isascii() and digits.isdigit():
        return int(v)
    try:
        return float(v)
    except ValueError:
        return v


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep; the message says what was kept and how to resume."""


def prepare(spec: SweepSpec, out_dir):
    """Validate the spec against its scenario and return ``(base data, source, chunks, out path)``.

    ``chunks`` are ``(first, last)`` ranges of variant indices; no variant is
    made here (they are made one by one where they run). The keys of the spec
    must be keys of the scenario (a typo is an error); a grid value or a draw
    that makes an invalid scenario becomes an ``invalid`` row, unless every
    grid point is invalid.
    """
    if spec.seed < 0:
        raise SweepError(f"--seed must be >= 0 (got {spec.seed})")
    if spec.chunk_size < 1 or spec.monte_carlo < 0:
        raise SweepError("--chunk-size must be >= 1 and --monte-carlo >= 0")
    base, source = read_scenario_data(spec.scenario)
    first = parse_scenario(copy.deepcopy(base), source)        # the base scenario itself must be valid
    plants = {first.options.plant} | {str(v) for k, values in spec.grid if k == "simulation.plant" for v in values}
    for name in sorted(plants):
        try:
            require_plant(name)                        # every run needs it: refused before the first
        except PlantError as err:
            raise SweepError(str(err)) from None
    if spec.monte_carlo and not spec.vary:
        raise SweepError("--monte-carlo needs at least one --vary KEY=DIST(a,b)")
    if spec.vary and not spec.monte_carlo:
        raise SweepError("--vary needs --monte-carlo N")
    for key, dist, _ in spec.vary:
        try:
            value = get_key(base, key)
        except ScenarioError:
            if dist in ("scale", "offset"):      # these act on the scenario's own value
                raise
            _known_key(base, source, key)       # a key the file leaves at its default: it must exist
            continue
        if not _numeric(value):
            raise SweepError(f"--vary {key}: {dist} draws numbers, but the scenario's value there is "
                             f"{_short(value)}")
    _first_valid_grid_point(spec, base, source)
    return base, source, Chunks(variant_count(spec), spec.chunk_size), Path(out_dir)


class Chunks:
    """The chunks of ``total`` variants, ``size`` per chunk: chunk i is the index range ``(first, last)``.

    Computed on demand, so that a sweep of a billion variants starts at once.
    """

    def __init__(self, total: int, size: int):
        self.total, self.size = total, size

    def __len__(self) -> int:
        return -(-self.total // self.size)

    def __getitem__(self, i: int) -> tuple[int, int]:
        if not 0 <= i < len(self):
            raise IndexError(i)
        return i * self.size, min((i + 1) * self.size, self.total)


def _known_key(base: dict, source: str, key: str) -> None:
    """Raise :class:`SweepError` when ``key`` is not a key of the scenario format (a typo)."""
    try:
        parse_scenario(with_values(base, {key: 1.0}), source)
    except UnknownKeyError as err:
        raise SweepError(str(err)) from None
    except ScenarioError:                   # known, only this value does not fit: the draws decide
        pass


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:40] + "…"


def _first_valid_grid_point(spec: SweepSpec, base: dict, source: str) -> None:
    """Raise :class:`SweepError` for a key the scenario format does not have, or when no grid point is valid."""
    first_error = None
    for g in range(grid_points(spec)):
        try:
            parse_scenario(with_values(base, grid_point(spec, g)), source)
            return
        except UnknownKeyError as err:
            raise SweepError(str(err)) from None
        except ScenarioError as err:
            first_error = first_error or err
    raise SweepError(f"no grid point is a valid scenario: {first_error}")


@contextmanager
def _locked(out: Path):
    """Hold ``OUT/.sweep.lock`` for the sweep; a second sweep into the same folder is refused at once."""
    out.mkdir(parents=True, exist_ok=True)
    try:
        with file_lock(out / ".sweep.lock", wait=False, holder=f"process {os.getpid()}"):
            yield
    except LockBusy as busy:
        raise SweepError(f"{out} is in use by another sweep ({str(busy) or 'another process'}); "
                         f"wait for it to end or use another --out") from None


def _run_local(todo, make_args, n: int, finished) -> None:
    """Chunks ``todo`` on ``n`` worker processes (:func:`~bilateral.studies.pool.run_local`); a worker that dies
    ends the sweep with one line."""
    try:
        run_local(run_chunk, todo, make_args, n, finished)
    except WorkerDied as died:
        raise SweepError(f"a worker process died while running chunk {died.index} (a crash in compiled code, or "
                         f"out of memory?); the finished chunks are kept: run the same command again "
                         f"to resume") from None


def run_sweep(spec: SweepSpec, out_dir, *, workers=None, client=None, progress=None,
              figures=True, engine="auto", formats=()) -> SweepOutcome:
    """Run (or resume) a sweep locally on ``workers`` processes, or on a Dask ``client``.

    The output folder is locked for the sweep. Ctrl-C stops it promptly with
    :class:`SweepInterrupted`; every finished chunk is kept, and the same call
    again resumes with the missing ones.
    """
    from bilateral.studies.records import check_formats
    formats = check_formats(formats, tables=True)      # before any run
    base, source, chunks, out = prepare(spec, out_dir)
    with _locked(out):
        manifest = out / "sweep.json"
        if manifest.exists():
            try:
                old = json.loads(manifest.read_text())
            except (OSError, ValueError):
                old = None
            if old != spec.to_json():
                raise SweepError(f"{out} holds a different sweep (see {manifest}); use another --out or remove it")
        (out / "chunks").mkdir(exist_ok=True)
        with atomic_path(manifest) as tmp:
            tmp.write_text(json.dumps(spec.to_json(), indent=2))
        return _run(spec, base, source, chunks, out, workers, client, progress, figures, engine, formats)


_CHUNK_NAME = re.compile(r"chunk_(\d+)\.csv")


def _chunk_file(out: Path, i: int) -> Path:
    return out / "chunks" / f"chunk_{i:05d}.csv"


def _run(spec, base, source, chunks, out, workers, client, progress, figures, engine, formats=()) -> SweepOutcome:
    outcome = SweepOutcome()
    done = {int(m.group(1)) for m in map(_CHUNK_NAME.fullmatch, os.listdir(out / "chunks"))
            if m and int(m.group(1)) < len(chunks)}
    n_todo = len(chunks) - len(done)
    todo = (i for i in range(len(chunks)) if i not in done)        # lazily: a huge sweep starts at once
    outcome.resumed_chunks = len(done)
    n_ctl = len(spec.controllers)
    total_runs = variant_count(spec) * n_ctl
    done_runs = sum(chunks[i][1] - chunks[i][0] for i in done) * n_ctl
    if progress:
        progress(done_runs, total_runs)

    def make_args(i):
        return base, source, spec.controllers, chunks[i], spec, engine

    def finished(i, rows):
        nonlocal done_runs
        _write_rows(_chunk_file(out, i), rows)
        outcome.ran_chunks += 1
        done_runs += len(rows)
        if progress:
            progress(done_runs, total_runs)

    try:
        if n_todo and client is not None:
            run_dask(client, run_chunk, todo, make_args, finished)
        elif n_todo:
            n = min(workers or os.cpu_count() or 1, n_todo)
            if n == 1:
                for i in todo:
                    finished(i, run_chunk(make_args(i)))
            else:
                _run_local(todo, make_args, n, finished)
    except KeyboardInterrupt:
        kept = outcome.resumed_chunks + outcome.ran_chunks
        raise SweepInterrupted(f"interrupted: {kept} of {len(chunks)} chunks are done and kept in {out / 'chunks'}; "
                               f"run the same command again to resume") from None
    rows = []
    for i in range(len(chunks)):
        rows.extend(_read_rows(_chunk_file(out, i)))
    rows.sort(key=lambda r: (r["variant"], spec.controllers.index(r["controller"])))
    outcome.rows = rows
    outcome.table = out / "runs.csv"
    _write_rows(outcome.table, rows)
    from bilateral.studies.records import table_formats
    try:                                  # Parquet where pyarrow is there (asked for or not)
        outcome.parquet = table_formats(outcome.table, ("parquet",))[0]
    except ImportError:
        if "parquet" in formats:
            raise
    if "mat" in formats:
        outcome.mat = table_formats(outcome.table, ("mat",))[0]
    if figures and rows:
        from bilateral.studies.plots import plot_sweep
        outcome.figures = plot_sweep(rows, spec, out)
    return outcome
