"""The reference of every scenario key, generated from the settings declarations.

Each section of a scenario file is listed with the declarations that define its keys (:data:`SECTIONS` and
:func:`sections`): the model classes' own (a robot model's, a controller's, the sensors', the network's, the
real loop's, MuJoCo's) and those of :mod:`bilateral.studies.declarations`. :func:`reference_rows` flattens them
into one row per key (its default, bounds, unit and description) and :func:`reference_rst` writes the
documentation's page from them, so the page cannot drift from what the reader reads: the test suite parses
scenarios with every section and checks that each key the reader consumed is one of these rows, and that each
row has a description.
"""

from __future__ import annotations

import math
import re
from dataclasses import MISSING as NO_DEFAULT
from dataclasses import dataclass

from bilateral.models.settings import REQUIRED, declared


@dataclass(frozen=True)
class Section:
    """One table of a scenario file: its path pattern, what it is, and the declarations of its keys."""

    path: str                #: "simulation", "<robot>.sensors", "controllers.<name>", "phases[]" …
    doc: str
    declarations: tuple      #: (label, settings dataclass); label "" for the section's own keys


#: how the patterns of :attr:`Section.path` name the tables of a file
PATTERNS = {"<robot>": ("master", "slave"), "<contact>": ("operator", "environment"),
            "<channel>": ("measurements", "commands")}

#: what a declared size means
SIZES = {"n": "one per joint", "n_m": "one per master joint", "n_s": "one per slave joint", "r": "one per task axis",
         "2r": "two per task axis", "k": "one per component (joints for a disturbance, task axes for a force)"}


def sections() -> list[Section]:
    """Every section, with the registered robot models and controllers as they are now."""
    from bilateral.control import CONTROLLERS
    from bilateral.models.actuators import ActuatorSettings
    from bilateral.models.network import ChannelSettings
    from bilateral.models.robots import ROBOT_MODELS
    from bilateral.models.sensors import SensorSettings
    from bilateral.realtime.settings import TeleopSettings
    from bilateral.sim.options import SimulationOptions
    from bilateral.sim.plants.mujoco import MujocoSettings
    from bilateral.studies import declarations as d
    models = tuple((f'model = "{name}"', cls.settings) for name, cls in ROBOT_MODELS.items())
    laws = tuple((f"[controllers.{name}]", cls.settings) for name, cls in CONTROLLERS.items())
    return [
        Section("", "the file's own keys, at its top", (("", d.FileSettings),)),
        Section("simulation", "how the run is simulated: mode, rate, integrator, stop conditions, work bounds",
                (("", SimulationOptions),)),
        Section("system", "the task scalings of (6) and the contact sign of (1)", (("", d.SystemSettings),)),
        Section("<robot>", "the master's and the slave's robot: its model and initial state, and the model's own "
                           "keys", (("", d.RobotSettings), *models)),
        Section("<robot>.disturbance[]", "the disturbance torque d(t) of (1), piece by piece", (("", d.PieceSettings),)),
        Section("<robot>.sensors", "the robot's sensors (ideal by default)", (("", SensorSettings),)),
        Section("<robot>.actuator", "the robot's actuators and joint friction (ideal by default)",
                (("", ActuatorSettings),)),
        Section("<robot>.controller_model", "the robot the controllers believe in (model error): the model's keys, "
                                            "each replacing the plant's value", (("", d.ControllerModelSettings),
                                                                                  *models)),
        Section("<contact>", "the operator's and the environment's contact of (3)", (("", d.ContactSettings),)),
        Section("<contact>.exogenous_force[]", "the exogenous force f^r(t) of (3), piece by piece",
                (("", d.PieceSettings),)),
        Section("network", "the network between the sites (none by default)", (("", d.NetworkSettings),)),
        Section("network.<channel>", "each direction's channel: delay, jitter, loss", (("", ChannelSettings),)),
        Section("controllers", "the controllers a run uses, and every controller's common keys",
                (("", d.ControllerListSettings), ("", d.ControllersSettings))),
        Section("controllers.model", "the contact impedances the controllers assume (model error)",
                (("", d.ContactModelSettings),)),
        Section("controllers.<name>", "each registered controller's gains", laws),
        Section("phases[]", "the stretches whose metrics are reported apart", (("", d.PhaseSettings),)),
        Section("teleop", "the real two-site loop of bilateral teleop", (("", TeleopSettings),)),
        Section("mujoco", "MuJoCo as the plant (simulation.plant = \"mujoco\") or as a device", (("", MujocoSettings),)),
    ]


def _default(default, spec) -> str:
    if default is REQUIRED or default is NO_DEFAULT or spec.required:
        return "required"
    if isinstance(default, str):
        return f'"{default}"'
    if isinstance(default, bool):
        return str(default).lower()
    if isinstance(default, float) and math.isinf(default):
        return "inf" if default > 0 else "-inf"
    if isinstance(default, (list, tuple)):
        return "[" + ", ".join(_default(x, spec) for x in default) + "]"
    if default is None:
        return "none"
    return f"{default:g}" if isinstance(default, (int, float)) else str(default)


def _bounds(spec) -> str:
    out = []
    if spec.choices:
        return " | ".join(f'"{c}"' for c in spec.choices)
    if spec.choices is not None:
        return "a string"
    if spec.gt is not None:
        out.append(f"> {spec.gt:g}")
    if spec.ge is not None:
        out.append(f"≥ {spec.ge:g}")
    if spec.le is not None:
        out.append(f"≤ {spec.le:g}")
    if spec.whole:
        out.append("whole")
    if spec.initial:
        out.append('or "initial"')
    return ", ".join(out)


def reference_rows() -> list[dict]:
    """One row per key of every section: section, key, size, default, bounds, unit, doc, declared by."""
    rows = []
    for sec in sections():
        for label, cls in sec.declarations:
            for name, default, spec in declared(cls):
                rows.append({"section": sec.path, "where": label, "key": spec.key or name,
                             "size": SIZES.get(spec.size, str(spec.size)) if spec.size is not None else "",
                             "default": _default(default, spec), "bounds": _bounds(spec), "unit": spec.unit,
                             "doc": spec.doc, "declared_by": f"{cls.__module__}.{cls.__qualname__}"})
    return rows


def undocumented() -> list[str]:
    """Every declared key without a description (``section.key (class)``): the key reference needs one each."""
    return [f"{r['section']}.{r['key']} ({r['declared_by']})" for r in reference_rows() if not r["doc"].strip()]


def section_of(path: str) -> str:
    """The pattern of a table's path as the reader names it: ``slave.disturbance[2]`` → ``<robot>.disturbance[]``,
    ``controllers.pp`` → ``controllers.<name>``."""
    from bilateral.control import CONTROLLERS
    parts = re.sub(r"\[\d+\]", "[]", path).split(".") if path else []
    for i, p in enumerate(parts):
        bare = p.removesuffix("[]")
        for pattern, names in PATTERNS.items():
            if bare in names and (pattern != "<channel>" or (i == 1 and parts[0] == "network")):
                parts[i] = pattern + p[len(bare):]
        if i == 1 and parts[0] == "controllers" and bare in CONTROLLERS:
            parts[i] = "<name>"
    return ".".join(parts)


def known_keys() -> dict:
    """``{section pattern: {key, …}}`` of the reference (a section path that is a sub-table counts as its
    parent's key too)."""
    out: dict = {}
    for r in reference_rows():
        out.setdefault(r["section"], set()).add(r["key"])
    from bilateral.control import CONTROLLERS
    names = {**PATTERNS, "<name>": tuple(CONTROLLERS)}
    for sec in sections():
        if sec.path:
            parent, _, last = sec.path.rpartition(".")
            last = last.removesuffix("[]")
            out.setdefault(parent, set()).update(names.get(last, (last,)))
    return out


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("*", "\\*") if text else "–"


def reference_rst() -> str:
    """The key reference as reStructuredText: one section per table, one list-table row per key."""
    lines = []
    rows = reference_rows()
    for sec in sections():
        title = f"[{sec.path}]" if sec.path else "top level"
        lines += [title, "-" * len(title), "", sec.doc[0].upper() + sec.doc[1:] + ".", ""]
        for pattern, names in PATTERNS.items():
            if pattern in sec.path:
                lines += [f"``{pattern}`` is {' or '.join(f'``{n}``' for n in names)}.", ""]
        if "<name>" in sec.path:
            lines += ["``<name>`` is a registered controller.", ""]
        mine = [r for r in rows if r["section"] == sec.path]
        for label in dict.fromkeys(r["where"] for r in mine):
            if label:
                lines += [f"**{label}**", ""]
            lines += [".. list-table::", "   :header-rows: 1", "   :widths: 22 14 12 16 36", "",
                      "   * - key", "     - default", "     - unit", "     - allowed", "     - meaning"]
            for r in (r for r in mine if r["where"] == label):
                size = f" ({r['size']})" if r["size"] else ""
                lines += [f"   * - ``{r['key']}``", f"     - ``{r['default']}``", f"     - {_cell(r['unit'])}",
                          f"     - {_cell(r['bounds'])}", f"     - {_cell(r['doc'] + size)}"]
            lines.append("")
    return "\n".join(lines)

