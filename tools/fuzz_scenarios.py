"""Fuzz campaign over the shipped scenarios: seeded mutations, each accepted or refused with one clear line.

    python tools/fuzz_scenarios.py [--cases 10000] [--runs 300] [--seed 1] [--scenario NAME ...]

Each case takes one shipped scenario (as parsed TOML) and applies one mutation:
a key deleted, an unknown key added, a value replaced by a huge, tiny, zero,
negative, NaN or infinite number, by a value of the wrong type, a list made
shorter or longer, pieces or phases reordered or duplicated. The reader must
then either accept the scenario (and build every controller it names) or refuse
it with a :class:`~bilateral.studies.scenario.ScenarioError` whose message is
one line and names a key of the mutated path. Anything else is a crash.

``--runs N`` then runs N of the accepted cases end to end (every controller of
``controllers.run``, default engine): each run must complete with finite
values or stop with a time and a cause, within ``--timeout`` seconds.

The test suite runs a bounded number of cases of the same mutator
(``tests/test_robustness.py``).
"""

from __future__ import annotations

import argparse
import copy
import math
import signal
import sys
import time
import traceback
from collections import Counter

import numpy as np

#: replacement values of a number: extreme, degenerate, non-finite, wrong type
NUMBERS = (1e308, -1e308, 1e200, 1e12, 1e-12, 1e-308, 5e-324, 0.0, -0.0, -1.0, math.nan, math.inf, -math.inf)
WRONG_TYPES = ("x", "", True, [1.0, 2.0], {}, [])
UNKNOWN = "not_a_key"


def _paths(node, path=()):
    """Every (path, value) below ``node``: table entries and list elements, depth first."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append((path + (k,), v))
            out.extend(_paths(v, path + (k,)))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append((path + (i,), v))
            out.extend(_paths(v, path + (i,)))
    return out


def _tables(node, path=()):
    return [(path, node)] + [(p, v) for p, v in _paths(node, path) if isinstance(v, dict)] \
        if isinstance(node, dict) else []


def _get(data, path):
    for p in path:
        data = data[p]
    return data


def key_text(path) -> str:
    """``("master", "disturbance", 1, "value")`` → ``master.disturbance[1].value``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


def mutate(data: dict, rng: np.random.Generator):
    """One mutation of (a deep copy of) ``data``: ``(new data, path, what was done)``."""
    data = copy.deepcopy(data)
    paths = _paths(data)
    kind = rng.choice(["delete", "unknown", "number", "type", "length", "order", "number", "number"])
    if kind == "unknown":
        tables = _tables(data)
        path, table = tables[rng.integers(len(tables))]
        table[UNKNOWN] = 1.0
        return data, path + (UNKNOWN,), "unknown key"
    if kind == "delete":
        keyed = [p for p, _ in paths if isinstance(p[-1], str)]
        path = keyed[rng.integers(len(keyed))]
        del _get(data, path[:-1])[path[-1]]
        return data, path, "deleted"
    if kind == "number":
        numeric = [p for p, v in paths if isinstance(v, (int, float)) and not isinstance(v, bool)]
        path = numeric[rng.integers(len(numeric))]
        value = NUMBERS[rng.integers(len(NUMBERS))]
        _get(data, path[:-1])[path[-1]] = value
        return data, path, f"number {value!r}"
    if kind == "type":
        path, _ = paths[rng.integers(len(paths))]
        value = WRONG_TYPES[rng.integers(len(WRONG_TYPES))]
        _get(data, path[:-1])[path[-1]] = copy.deepcopy(value)
        return data, path, f"value {value!r}"
    lists = [(p, v) for p, v in paths if isinstance(v, list) and v]
    if kind == "order":
        lists = [(p, v) for p, v in lists if all(isinstance(x, dict) for x in v)] or lists
    if not lists:
        return data, (), "unchanged"
    path, lst = lists[rng.integers(len(lists))]
    if kind == "length":
        if rng.random() < 0.5:
            lst.pop(int(rng.integers(len(lst))))
            return data, path, "shorter"
        lst.append(copy.deepcopy(lst[-1]))
        return data, path, "longer"
    if len(lst) > 1 and rng.random() < 0.6:
        i, j = rng.choice(len(lst), 2, replace=False)
        lst[i], lst[j] = lst[j], lst[i]
        return data, path, "swapped"
    lst.insert(int(rng.integers(len(lst))), copy.deepcopy(lst[int(rng.integers(len(lst)))]))
    return data, path, "duplicated"


def names_the_key(message: str, path) -> bool:
    """True when ``message`` names the mutated key, a table on its path, or a key of the same table."""
    words = [p for p in path if isinstance(p, str)]
    return any(w in message for w in words) or not words


class Case:
    def __init__(self, scenario, index, path, what, outcome, message=""):
        self.scenario, self.index, self.path, self.what = scenario, index, path, what
        self.outcome, self.message = outcome, message

    def __str__(self):
        return f"{self.scenario} #{self.index} {key_text(self.path)} {self.what}: {self.outcome} {self.message}"


def check_case(name: str, base: dict, source: str, index: int, seed: int):
    """Mutate ``base`` (case ``index`` of seed ``seed``) and judge the reader: a :class:`Case` and the scenario
    (None unless accepted)."""
    from bilateral.studies.scenario import ScenarioError, parse_scenario
    rng = np.random.default_rng([seed, index, sum(map(ord, name))])
    data, path, what = mutate(base, rng)
    try:
        sc = parse_scenario(data, source)
        for ctl in sc.run:
            sc.controller(ctl)
    except ScenarioError as err:
        msg = str(err)
        if "\n" in msg or not msg:
            return Case(name, index, path, what, "bad message", repr(msg)), None
        if not names_the_key(msg, path):
            return Case(name, index, path, what, "key not named", msg), None
        return Case(name, index, path, what, "refused", msg), None
    except Exception as err:        # a crash: anything but the user-error class
        tb = traceback.format_exception(type(err), err, err.__traceback__)
        return Case(name, index, path, what, "crash", f"{type(err).__name__}: {err} | {tb[-2].strip()}"), None
    return Case(name, index, path, what, "accepted"), sc


def run_case(sc, timeout: float):
    """Run every controller of an accepted scenario: ``(outcome, detail)`` with outcome in completed, stopped,
    nan (non-finite values in a run reported complete), crash, hang."""
    from bilateral.sim.engine import simulate
    from bilateral.sim.options import SimulationError
    from bilateral.studies.metrics import run_metrics
    from bilateral.studies.scenario import ScenarioError

    class Hang(BaseException):            # not an Exception: no handler on the way swallows it
        pass

    def alarm(*_):
        raise Hang
    old = signal.signal(signal.SIGALRM, alarm) if hasattr(signal, "SIGALRM") else None
    outcome = "completed"
    try:
        for name in sc.run:
            if old is not None:
                signal.alarm(int(math.ceil(timeout)))
            try:
                # a progress callback makes the compiled loop return to Python 20 times a run: the alarm can fire
                res = simulate(sc.system, sc.controller(name), sc.options, notify=lambda _: None,
                               progress=lambda _: None)
            except (ScenarioError, SimulationError) as err:
                return "refused", f"{name}: {err}"
            finally:
                if old is not None:
                    signal.alarm(0)
            run_metrics(res, sc.phases)            # what the command line prints: no warning from inside either
            values = np.concatenate([v.ravel() for v in res.signals.values()])
            if res.completed and not np.all(np.isfinite(values)):
                return "nan", name
            if not res.completed:
                if not res.stop_reason:
                    return "nan", f"{name}: stopped without a reason"
                outcome = "stopped"
    except Hang:
        return "hang", f"more than {timeout:g} s"
    except Exception as err:            # a RuntimeWarning (made an error by the campaign) counts as a crash
        return "crash", f"{type(err).__name__}: {err}"
    finally:
        if old is not None:
            signal.signal(signal.SIGALRM, old)
    return outcome, ""


def campaign(cases: int, runs: int, seed: int, names, timeout: float, out=sys.stdout) -> dict:
    """Run ``cases`` mutations (round-robin over the scenarios ``names``) and ``runs`` of the accepted ones;
    print the counts and the first defects found; numpy warnings count as defects."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)   # a numpy warning from inside the math is a defect too
        return _campaign(cases, runs, seed, names, timeout, out)


def _campaign(cases, runs, seed, names, timeout, out) -> dict:
    from bilateral.studies.scenario import read_scenario_data
    bases = {n: read_scenario_data(n) for n in names}
    counts: Counter = Counter()
    bad = []
    accepted = []
    t0 = time.perf_counter()
    for i in range(cases):
        name = names[i % len(names)]
        data, source = bases[name]
        case, sc = check_case(name, data, source, i, seed)
        counts[case.outcome] += 1
        if case.outcome not in ("accepted", "refused"):
            bad.append(case)
        elif sc is not None and len(accepted) < runs:
            accepted.append((case, sc))
    t_parse = time.perf_counter() - t0
    print(f"{cases} cases of {', '.join(names)} (seed {seed}) in {t_parse:.1f} s: "
          + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())), file=out)
    for c in bad[:20]:
        print(f"  {c}", file=out)
    run_counts: Counter = Counter()
    run_bad = []
    t0 = time.perf_counter()
    for case, sc in accepted:
        outcome, detail = run_case(sc, timeout)
        run_counts[outcome] += 1
        if outcome in ("nan", "crash", "hang"):
            run_bad.append(f"{case}: {outcome} {detail}")
    if accepted:
        print(f"{len(accepted)} accepted cases run end to end in {time.perf_counter() - t0:.1f} s: "
              + ", ".join(f"{k} {v}" for k, v in sorted(run_counts.items())), file=out)
    for line in run_bad[:20]:
        print(f"  {line}", file=out)
    return {"cases": counts, "runs": run_counts, "bad": bad, "run_bad": run_bad}


def main(argv=None) -> int:
    from bilateral.studies.scenario import shipped_scenarios
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10000)
    ap.add_argument("--runs", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds per run before it counts as a hang")
    ap.add_argument("--scenario", action="append", help="shipped scenario (default: all)")
    args = ap.parse_args(argv)
    names = args.scenario or shipped_scenarios()
    res = campaign(args.cases, args.runs, args.seed, names, args.timeout)
    return 1 if res["bad"] or res["run_bad"] else 0


if __name__ == "__main__":
    sys.exit(main())
