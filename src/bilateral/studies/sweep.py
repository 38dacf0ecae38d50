"""Many variants of one scenario: parameter grids and Monte Carlo, resumable, local or on a cluster.

A sweep is a list of *variants* (values for some scenario keys), each run with
one or more controllers. Variants come from a grid (``--set KEY=V1,V2,...``, the
Cartesian product of all sets) and/or from Monte Carlo draws (``--monte-carlo N
--seed S --vary KEY=DIST``). Draw ``i`` uses its own generator seeded with
``(S, i)``, so a variant does not depend on chunking, worker count or machine:
local and distributed runs give identical results.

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
"""

from __future__ import annotations

import copy
import csv
import itertools
import json
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from bilateral.studies.metrics import run_metrics
from bilateral.studies.scenario import ScenarioError, parse_scenario, read_scenario_data

DISTRIBUTIONS = ("uniform", "normal", "scale", "offset")
_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


class SweepError(ValueError):
    """A sweep that cannot be run; the message says why."""


# -- keys -----------------------------------------------------------------------------

def parse_key(key: str) -> list:
    """``"a.b[1].c"`` → ``["a", "b", 1, "c"]``."""
    out = []
    for part in key.split("."):
        m = _TOKEN.fullmatch(part)
        if not m:
            raise SweepError(f"bad key {key!r}: {part!r} is not a name or name[index]")
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return out


def get_key(data, key):
    node = data
    for tok in parse_key(key):
        try:
            node = node[tok]
        except (KeyError, IndexError, TypeError):
            raise SweepError(f"the scenario has no value at {key!r}") from None
    return node


def set_key(data, key, value):
    """Set a key; missing tables on the way are created (the scenario's validation judges the result)."""
    toks = parse_key(key)
    node = data
    for tok in toks[:-1]:
        if isinstance(node, dict) and isinstance(tok, str) and tok not in node:
            node[tok] = {}
        try:
            node = node[tok]
        except (KeyError, IndexError, TypeError):
            raise SweepError(f"the scenario has no value at {key!r}") from None
    last = toks[-1]
    if isinstance(node, list):
        if not isinstance(last, int) or last >= len(node):
            raise SweepError(f"the scenario has no value at {key!r}")
    elif not isinstance(node, dict):
        raise SweepError(f"cannot set {key!r}: its parent is not a table")
    node[last] = value


# -- specification ------------------------------------------------------------------------

def parse_value(text: str):
    t = text.strip()
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    try:
        return float(t)
    except ValueError:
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


def variants(spec: SweepSpec, base: dict) -> list[dict]:
    """All variants of ``spec``: ``{key: value}`` dicts (grid × Monte Carlo draws)."""
    grid = [dict(zip([k for k, _ in spec.grid], combo))
            for combo in itertools.product(*[vals for _, vals in spec.grid])] if spec.grid else [{}]
    if spec.monte_carlo <= 0:
        return grid
    out = []
    for g in grid:
        data = copy.deepcopy(base)
        for k, v in g.items():
            set_key(data, k, v)
        for i in range(spec.monte_carlo):
            rng = np.random.default_rng([spec.seed, i])
            var = dict(g)
            for key, dist, params in spec.vary:
                try:
                    base_value = get_key(data, key)
                except SweepError:
                    base_value = 0.0             # uniform/normal of a key the file leaves at its default
                var[key] = draw(base_value, dist, params, rng)
            out.append(var)
    return out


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
    """Run one chunk of ``(variant index, variant)`` for every controller; one row per run."""
    base, source, controllers, items, engine = args
    from bilateral.sim.engine import simulate
    rows = []
    for index, var in items:
        data = with_values(base, var)
        try:
            sc = parse_scenario(data, source)
        except ScenarioError as err:       # e.g. a draw that made a mass negative: record it, go on
            for name in controllers:
                row = {"variant": index, "controller": name}
                for k, v in var.items():
                    row.update(_flat(k, v))
                rows.append(dict(row, status="invalid", stop_reason=str(err)))
            continue
        for name in controllers:
            res = simulate(sc.system, sc.controller(name), sc.options, engine=engine)
            row = {"variant": index, "controller": name}
            for k, v in var.items():
                row.update(_flat(k, v))
            row["status"] = res.metadata["status"]
            row["stop_reason"] = res.stop_reason or ""
            for phase, metrics in run_metrics(res, sc.phases).items():
                for mk, mv in metrics.items():
                    row[f"{phase}.{mk}"] = mv
            rows.append(row)
    return rows


# -- running --------------------------------------------------------------------------------

@dataclass
class SweepOutcome:
    rows: list = field(default_factory=list)
    table: Path | None = None
    parquet: Path | None = None
    figures: list = field(default_factory=list)
    resumed_chunks: int = 0
    ran_chunks: int = 0


def _write_rows(path: Path, rows: list[dict]):
    cols = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")      # unique: concurrent writers never clash
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    os.replace(tmp, path)       # a chunk file exists only once complete


def _read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return [{k: _cell(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def _cell(v):
    if v == "":
        return None
    try:
        return int(v) if re.fullmatch(r"-?\d+", v) else float(v)
    except ValueError:
        return v


def prepare(spec: SweepSpec, out_dir):
    """Validate the spec against its scenario and return ``(base data, source, chunks, out path)``."""
    base, source = read_scenario_data(spec.scenario)
    parse_scenario(copy.deepcopy(base), source)        # the base scenario itself must be valid
    for key, dist, _ in spec.vary:
        if dist in ("scale", "offset"):
            get_key(base, key)           # these act on the scenario's own value
    if spec.monte_carlo and not spec.vary:
        raise SweepError("--monte-carlo needs at least one --vary KEY=DIST(a,b)")
    if spec.vary and not spec.monte_carlo:
        raise SweepError("--vary needs --monte-carlo N")
    var = variants(spec, base)
    first = copy.deepcopy(base)
    for k, v in var[0].items():
        set_key(first, k, v)
    try:
        parse_scenario(first, source)
    except ScenarioError as err:
        raise SweepError(f"the first variant is not a valid scenario: {err}") from None
    items = list(enumerate(var))
    chunks = [items[i:i + spec.chunk_size] for i in range(0, len(items), spec.chunk_size)]
    out = Path(out_dir)
    manifest = out / "sweep.json"
    if manifest.exists():
        old = json.loads(manifest.read_text())
        if old != spec.to_json():
            raise SweepError(f"{out} holds a different sweep (see {manifest}); use another --out or remove it")
    out.mkdir(parents=True, exist_ok=True)
    (out / "chunks").mkdir(exist_ok=True)
    manifest.write_text(json.dumps(spec.to_json(), indent=2))
    return base, source, chunks, out


def run_sweep(spec: SweepSpec, out_dir, *, workers=None, client=None, progress=None,
              figures=True, engine="auto") -> SweepOutcome:
    """Run (or resume) a sweep locally on ``workers`` processes, or on a Dask ``client``."""
    base, source, chunks, out = prepare(spec, out_dir)
    outcome = SweepOutcome()
    todo = []
    for i, chunk in enumerate(chunks):
        if (out / "chunks" / f"chunk_{i:05d}.csv").exists():
            outcome.resumed_chunks += 1
        else:
            todo.append(i)
    total_runs = sum(len(c) for c in chunks) * len(spec.controllers)
    done_runs = sum(len(chunks[i]) for i in range(len(chunks)) if i not in todo) * len(spec.controllers)
    if progress:
        progress(done_runs, total_runs)
    args = {i: (base, source, spec.controllers, chunks[i], engine) for i in todo}

    def finished(i, rows):
        nonlocal done_runs
        _write_rows(out / "chunks" / f"chunk_{i:05d}.csv", rows)
        outcome.ran_chunks += 1
        done_runs += len(rows)
        if progress:
            progress(done_runs, total_runs)

    if todo and client is not None:
        from dask.distributed import as_completed
        futures = {client.submit(run_chunk, args[i], pure=False): i for i in todo}
        for fut in as_completed(futures):
            finished(futures[fut], fut.result())
    elif todo:
        n = workers or os.cpu_count() or 1
        if n == 1 or len(todo) == 1:
            for i in todo:
                finished(i, run_chunk(args[i]))
        else:
            from concurrent.futures import ProcessPoolExecutor
            from concurrent.futures import as_completed as done_
            with ProcessPoolExecutor(min(n, len(todo))) as ex:
                futs = {ex.submit(run_chunk, args[i]): i for i in todo}
                for fut in done_(futs):
                    finished(futs[fut], fut.result())
    rows = []
    for i in range(len(chunks)):
        rows.extend(_read_rows(out / "chunks" / f"chunk_{i:05d}.csv"))
    rows.sort(key=lambda r: (r["variant"], spec.controllers.index(r["controller"])))
    outcome.rows = rows
    outcome.table = out / "runs.csv"
    _write_rows(outcome.table, rows)
    try:
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq
        pq.write_table(pacsv.read_csv(outcome.table), out / "runs.parquet")
        outcome.parquet = out / "runs.parquet"
    except ImportError:
        pass
    if figures and rows:
        from bilateral.studies.plots import plot_sweep
        outcome.figures = plot_sweep(rows, spec, out)
    return outcome
