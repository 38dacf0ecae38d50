"""Reading a scenario's tables: a validating reader, the settings declarations it reads, the scenario's keys.

Every key is checked: an unknown key, a wrong type or an out-of-range value is
a :class:`ScenarioError` whose one-line message names the key path, e.g.
``slave.masses_kg[1] must be > 0 (got -1)``. A table declared by a settings
dataclass (:mod:`bilateral.models.settings`) is read from its declaration alone
(:func:`read_settings`). Keys of a scenario's data are dotted paths with list
indices where needed, ``slave.masses_kg[1]`` (:func:`parse_key`, :func:`get_key`,
:func:`set_key`: the command line's overrides and the sweeps' variants).
"""

from __future__ import annotations

import math
import re

from bilateral.models.settings import REQUIRED, declared

MISSING = object()

class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the offending key."""

class UnknownKeyError(ScenarioError):
    """A key the scenario format does not have (a typo, or a key of another section)."""

class Table:
    def __init__(self, data, path):
        if not isinstance(data, dict):
            raise ScenarioError(f"{path or 'scenario'} must be a table")
        self.d, self.path, self.used = data, path, set()

    def key(self, k):
        return f"{self.path}.{k}" if self.path else k

    def has(self, k):
        return k in self.d

    def raw(self, k, default=MISSING):
        self.used.add(k)
        if k not in self.d:
            if default is MISSING:
                raise ScenarioError(f"{self.key(k)} is required")
            return default
        return self.d[k]

    def _num(self, v, where, gt=None, ge=None, le=None):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ScenarioError(f"{where} must be a number (got {show(v)})")
        v = float(v)
        if not math.isfinite(v):
            raise ScenarioError(f"{where} must be finite (got {v})")
        if gt is not None and not v > gt:
            raise ScenarioError(f"{where} must be > {gt:g} (got {v:g})")
        if ge is not None and not v >= ge:
            raise ScenarioError(f"{where} must be >= {ge:g} (got {v:g})")
        if le is not None and not v <= le:
            raise ScenarioError(f"{where} must be <= {le:g} (got {v:g})")
        return v

    def number(self, k, default=MISSING, gt=None, ge=None, le=None):
        v = self.raw(k, default)
        return v if v is default and default is not MISSING else self._num(v, self.key(k), gt, ge, le=le)

    def vector(self, k, default=MISSING, length=None, gt=None, ge=None, le=None):
        v = self.raw(k, default)
        if v is default and default is not MISSING:
            return default
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = [v] * (length or 1)
        if not isinstance(v, list):
            raise ScenarioError(f"{self.key(k)} must be a list of numbers (got {show(v)})")
        if length is not None and len(v) != length:
            raise ScenarioError(f"{self.key(k)} must have {length} values (got {len(v)})")
        return [self._num(x, f"{self.key(k)}[{i}]", gt, ge, le=le) for i, x in enumerate(v)]

    def string(self, k, default=MISSING, choices=None):
        v = self.raw(k, default)
        if not isinstance(v, str):
            raise ScenarioError(f"{self.key(k)} must be a string (got {show(v)})")
        if choices is not None and v not in choices:
            raise ScenarioError(f"{self.key(k)} must be one of {', '.join(map(repr, choices))} (got {v!r})")
        return v

    def table(self, k, required=False):
        v = self.raw(k, MISSING if required else {})
        if not isinstance(v, dict):
            raise ScenarioError(f"{self.key(k)} must be a table (got {show(v)})")
        return Table(v, self.key(k))

    def tables(self, k):
        v = self.raw(k, [])
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise ScenarioError(f"{self.key(k)} must be an array of tables ([[{self.key(k)}]])")
        return [Table(x, f"{self.key(k)}[{i}]") for i, x in enumerate(v)]

    def finish(self):
        unknown = [k for k in self.d if k not in self.used]
        if unknown:
            known = sorted(self.used)
            raise UnknownKeyError(f"unknown key {self.key(unknown[0])}" +
                                (f" (known here: {', '.join(known)})" if known else ""))

def show(v):
    s = repr(v)
    return (s[:40] + "…") if len(s) > 40 else s

def read_settings(settings_cls, t: Table, sizes: dict) -> dict:
    """The values of a settings dataclass (:mod:`bilateral.models.settings`) from table ``t``, validated."""
    kw: dict = {}
    for name, default, spec in declared(settings_cls):
        key = spec.key or name
        n = sizes[spec.size] if isinstance(spec.size, str) else spec.size
        d = MISSING if default is REQUIRED or spec.required else default
        if spec.whole:
            kw[name] = whole(t, key, d, spec.ge, spec.le)
            continue
        if spec.choices is not None:
            kw[name] = t.string(key, d, spec.choices or None)
            continue
        v = t.raw(key, d)
        if spec.initial and isinstance(v, str):
            if v != "initial":
                raise ScenarioError(f"{t.key(key)} must be \"initial\" or a list of {n} values (got {v!r})")
            kw[name] = v
        elif n is None:
            kw[name] = t.number(key, d, gt=spec.gt, ge=spec.ge, le=spec.le)
        else:
            fallback = d if d is MISSING else list(d) if isinstance(d, (list, tuple)) else [d] * n
            kw[name] = t.vector(key, fallback, length=n, gt=spec.gt, ge=spec.ge, le=spec.le)
    return kw

def whole(t: Table, key: str, default, ge=0, le=None) -> int:
    """A whole number in [ge, le] (le: below 2**63 when not given)."""
    v = t.raw(key, default)
    lo = 0 if ge is None else ge
    ok = isinstance(v, int) and not isinstance(v, bool) and lo <= v and (v < 2 ** 63 if le is None else v <= le)
    if not ok:
        span = f"[{lo:g}, 2**63)" if le is None else f"[{lo:g}, {le:g}]"
        raise ScenarioError(f"{t.key(key)} must be a whole number in {span} (got {show(v)})")
    return v

def built(t: Table, settings_cls, sizes: dict, build):
    """``build(**settings)`` of a table declared by ``settings_cls``; its ValueError names the table."""
    kw = read_settings(settings_cls, t, sizes)
    t.finish()
    try:
        return build(**kw)
    except ValueError as err:
        raise ScenarioError(f"{t.path}: {err}") from None

def copy_data(x):
    """A copy of nested tables and lists (what TOML gives), faster than ``copy.deepcopy``."""
    if isinstance(x, dict):
        return {k: copy_data(v) for k, v in x.items()}
    if isinstance(x, list):
        return [copy_data(v) for v in x]
    return x


# -- the keys of a scenario's data ------------------------------------------------------------

#: a TOML bare key (letters, digits, ``_`` and ``-``: ``controllers.pp-tdpa``, ``controllers.4ch``), then indices
_TOKEN = re.compile(r"([A-Za-z0-9_-]+)((?:\[\d+\])*)")


def parse_key(key: str) -> list:
    """``"a.b[1].c"`` → ``["a", "b", 1, "c"]``."""
    out = []
    for part in key.split("."):
        m = _TOKEN.fullmatch(part)
        if not m:
            raise ScenarioError(f"bad key {key!r}: {part!r} is not a name or name[index]")
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return out


def get_key(data, key: str):
    """The value at ``key`` in a scenario's data (:class:`ScenarioError` where there is none)."""
    node = data
    for tok in parse_key(key):
        try:
            node = node[tok]
        except (KeyError, IndexError, TypeError):
            raise ScenarioError(f"the scenario has no value at {key!r}") from None
    return node


def set_key(data, key: str, value) -> None:
    """Set ``key`` in a scenario's data; missing tables on the way are created (the scenario's validation judges
    the result)."""
    toks = parse_key(key)
    node = data
    for tok in toks[:-1]:
        if isinstance(node, dict) and isinstance(tok, str) and tok not in node:
            node[tok] = {}
        try:
            node = node[tok]
        except (KeyError, IndexError, TypeError):
            raise ScenarioError(f"the scenario has no value at {key!r}") from None
    last = toks[-1]
    if isinstance(node, list):
        if not isinstance(last, int) or last >= len(node):
            raise ScenarioError(f"the scenario has no value at {key!r}")
    elif not isinstance(node, dict):
        raise ScenarioError(f"cannot set {key!r}: its parent is not a table")
    node[last] = value
