"""Scenario validation: every mistake is one line naming the key path."""

import copy

import numpy as np
import pytest

from bilateral.studies.scenario import (
    ScenarioError,
    load_scenario,
    parse_scenario,
    read_scenario_data,
    shipped_scenarios,
)


@pytest.fixture
def data():
    d, _ = read_scenario_data("paper")
    return copy.deepcopy(d)


def test_paper_scenario_carries_tables_1_to_3(paper):
    s = paper.system
    assert s.master.masses_kg == (2.0, 1.0) and s.slave.masses_kg == (4.6, 2.3)
    assert (s.alpha, s.beta, s.contact_sign) == (1.0, 0.5, "paper")
    assert s.operator.damping_Ns_m == 120 and s.operator.stiffness_N_m == 1500
    assert s.environment.damping_Ns_m == 50 and s.environment.stiffness_N_m == 1000
    np.testing.assert_allclose(np.degrees(s.q_s0), [60, -55])
    np.testing.assert_allclose(s.disturbance_slave.value(3.0), [20 - 10 * np.sin(6), 20 + 10 * np.sin(6)])
    np.testing.assert_allclose(s.operator.exogenous_force.value(0.25), [15 - 20 * np.cos(np.pi / 2), 10 - 20])
    np.testing.assert_allclose(s.anchor_h, s.master.h(s.q_m0))     # NOTES item 1 default
    assert [p.name for p in paper.phases] == ["disturbance-free", "time-varying", "constant"]
    assert paper.run == ("proposed", "mdob", "wdob", "baseline")
    assert paper.controller("proposed").params.gains == (40.0, 400.0, 20.0)
    assert "paper" in shipped_scenarios()


def test_every_notes_default_is_a_visible_key(data):
    assert data["operator"]["anchor"] == "initial" and data["environment"]["anchor"] == "initial"
    assert data["system"]["contact_sign"] == "paper"
    assert data["simulation"]["mode"] == "continuous"
    assert data["simulation"]["exogenous_force_rate"] == "analytic"
    assert data["controllers"]["wdob"]["nominal_masses_master_kg"] == "initial"
    assert data["controllers"]["mdob"]["nominal_masses_F_kg"] == "initial"
    assert data["controllers"]["proposed"]["initial_estimate_master_Nm"] == [0.0, 0.0]


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["slave"].__setitem__("masses_kg", [4.6, -1.0]), "slave.masses_kg[1] must be > 0 (got -1)"),
    (lambda d: d["master"].__setitem__("mass_kg", 3), "unknown key master.mass_kg"),
    (lambda d: d["simulation"].__setitem__("duration_s", "6"), "simulation.duration_s must be a number"),
    (lambda d: d["simulation"].__setitem__("mode", "fast"), "simulation.mode must be one of"),
    (lambda d: d["system"].__setitem__("beta", 0), "system.beta must be > 0 (got 0)"),
    (lambda d: d["master"].__setitem__("initial_joint_angles_deg", [60.0]),
     "master.initial_joint_angles_deg must have 2 values (got 1)"),
    (lambda d: d["master"]["disturbance"][1].__setitem__("start_s", 0.0),
     "master.disturbance[1].start_s must be > the previous piece's start"),
    (lambda d: d["operator"]["exogenous_force"][0].__setitem__("amplitude", [1.0, True]),
     "operator.exogenous_force[0].amplitude[1] must be a number"),
    (lambda d: d["controllers"].__setitem__("run", ["proposed", "pid"]), "controllers.run[1] must be one of"),
    (lambda d: d["controllers"]["wdob"].__setitem__("nominal_masses_master_kg", "unit"),
     "controllers.wdob.nominal_masses_master_kg must be \"initial\" or a list"),
    (lambda d: d["controllers"]["proposed"].__setitem__("k_F", -20.0), "controllers.proposed.k_F must be > 0"),
    (lambda d: d["phases"][2].__setitem__("end_s", 7.0), "phases[2].end_s must be in (4, duration_s = 6]"),
    (lambda d: d["operator"].__setitem__("anchor", "base"), "operator.anchor must be one of"),
    (lambda d: d.pop("slave"), "slave is required"),
    (lambda d: d["simulation"].__setitem__("output_rate_hz", 7.3), "whole number of ticks"),
    (lambda d: d["simulation"].__setitem__("duration_s", float("inf")), "simulation.duration_s must be finite"),
    (lambda d: d["slave"].__setitem__("initial_joint_angles_deg", [60.0, 0.0]),
     "slave.initial_joint_angles_deg is a singular pose"),
    (lambda d: d.setdefault("teleop", {}).__setitem__("realtime_priority", 150),
     "teleop.realtime_priority must be a whole number in [0, 99] (got 150)"),
    (lambda d: d.setdefault("mujoco", {}).__setitem__("wall_axis", 5),
     "mujoco.wall_axis must be a task axis of the slave, 0 to 1 (got 5)"),
    (lambda d: d.setdefault("mujoco", {}).__setitem__("wall_axis", 0.5), "mujoco.wall_axis must be a whole number"),
    (lambda d: d.setdefault("teleop", {}).__setitem__("cpu", 0.5), "teleop.cpu must be a whole number"),
])
def test_mistakes_name_the_key(data, edit, message):
    edit(data)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data)
    text = str(err.value)
    assert message in text
    assert "\n" not in text


def test_overrides_and_file_errors(tmp_path):
    s = load_scenario("paper", {"simulation.mode": "sampled", "simulation.rate_hz": 2000.0,
                                "operator.anchor": "origin"})
    assert s.options.mode == "sampled" and s.options.rate_hz == 2000.0
    np.testing.assert_array_equal(s.system.anchor_h, [0.0, 0.0])
    with pytest.raises(ScenarioError, match="no scenario file"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[simulation\nduration_s = 1")
    with pytest.raises(ScenarioError, match="invalid TOML"):
        load_scenario(bad)


def test_explicit_nominal_masses_are_used(data):
    data["controllers"]["wdob"]["nominal_masses_master_kg"] = [1.5, 2.5]
    data["controllers"]["mdob"]["nominal_masses_X_kg"] = [3.0, 4.0]
    sc = parse_scenario(data)
    np.testing.assert_array_equal(sc.controller("wdob").params.mn_m, [1.5, 2.5])
    np.testing.assert_array_equal(sc.controller("mdob").params.m_n[:2], [3.0, 4.0])
