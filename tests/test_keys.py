"""The key reference (bilateral.studies.keys) is the reader's: every key the scenario reader consumes is in it,
and every key in it has a description."""

import pytest

from bilateral.studies import reader
from bilateral.studies.keys import known_keys, reference_rows, reference_rst, section_of, undocumented
from bilateral.studies.scenario import parse_scenario, read_scenario_data, set_key, shipped_scenarios

#: overrides that open the sections no shipped scenario has, on top of the paper's
EVERY_SECTION = {
    "master.controller_model": {"mass_scale": 1.1},
    "slave.controller_model": {"masses_kg": [4.0, 2.0]},
    "controllers.model": {"operator_stiffness_N_m": 1400.0, "environment_damping_Ns_m": 40.0},
    "controllers.null_space_kp_1_s2": 20.0,
    "network": {"placement": "master", "measurements": {"delay_s": 0.002}, "commands": {"delay_s": 0.002}},
    "simulation.mode": "sampled",
    "teleop": {"watchdog_s": 0.01},
    "master.sensors": {"force_noise_N": 0.1},
    "slave.actuator": {"torque_limit_Nm": [200.0, 200.0]},
}


def consumed(monkeypatch, data) -> set:
    """``(table path, key)`` of every key the reader looked up while parsing ``data``."""
    seen = set()
    raw = reader.Table.raw

    def spy(self, k, default=reader.MISSING):
        seen.add((self.path, k))
        return raw(self, k, default)
    monkeypatch.setattr(reader.Table, "raw", spy)
    parse_scenario(data, "<dict>")
    monkeypatch.setattr(reader.Table, "raw", raw)
    return seen


def unreferenced(seen) -> list:
    known = known_keys()
    return sorted(f"{path}.{k}" if path else k for path, k in seen if k not in known.get(section_of(path), ()))


def test_every_key_the_reader_consumes_is_in_the_reference(monkeypatch):
    cases = [read_scenario_data(n)[0] for n in shipped_scenarios()]
    every, _ = read_scenario_data("paper")
    for k, v in EVERY_SECTION.items():
        set_key(every, k, v)
    cases.append(every)
    seen = set()
    for data in cases:
        seen |= consumed(monkeypatch, data)
    sections = {section_of(p) for p, _ in seen}
    for s in ("<robot>.controller_model", "controllers.model", "network.<channel>", "teleop", "mujoco",
              "<robot>.disturbance[]", "<contact>.exogenous_force[]", "phases[]", "controllers.<name>", "<robot>.sensors",
              "<robot>.actuator"):
        assert s in sections, s                        # the check looked at every section
    assert len(seen) > 150
    assert unreferenced(seen) == []


def test_a_key_missing_from_the_reference_is_caught():
    """The check can fail: a key the reader would read with no declaration is named."""
    assert unreferenced({("controllers.proposed", "k_PD"), ("slave.sensors", "no_such_key"),
                         ("network.commands", "delay_s")}) == ["slave.sensors.no_such_key"]


def test_every_key_in_the_reference_has_a_description():
    assert undocumented() == []
    rows = reference_rows()
    assert len(rows) > 250 and all(r["doc"] for r in rows)


@pytest.mark.parametrize("path, pattern", [("slave.disturbance[2]", "<robot>.disturbance[]"),
                                           ("controllers.4ch-tdpa", "controllers.<name>"),
                                           ("network.commands", "network.<channel>"),
                                           ("operator.exogenous_force[0]", "<contact>.exogenous_force[]"),
                                           ("", ""), ("phases[3]", "phases[]")])
def test_table_paths_map_to_their_sections(path, pattern):
    assert section_of(path) == pattern


def test_the_reference_page_lists_every_key():
    text = reference_rst()
    for r in reference_rows():
        assert f"``{r['key']}``" in text
    assert "[controllers.<name>]" in text and "``k_PD``" in text
