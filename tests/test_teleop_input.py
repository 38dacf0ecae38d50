"""Bad input to ``bilateral teleop`` (and the sweep's --set): one line, exit 2, nothing started."""

import pytest

from bilateral.cli import main
from bilateral.studies.sweep import parse_value

LOCKSTEP = ["teleop", "paper", "--transport", "inprocess", "--duration", "0.01"]


def run(argv):
    """``bilateral ARGV``'s exit status (argparse's refusals exit; the rest return)."""
    try:
        return main(argv)
    except SystemExit as stop:
        return stop.code


@pytest.mark.parametrize("args, says", [
    (["--duration", "inf"], "must be a finite number > 0, got inf"),
    (["--duration", "1e12"], "--duration must be at most 86400 s"),
    (["--watchdog-s", "inf"], "must be a finite number > 0, got inf"),
    (["--watchdog-s", "1e9"], "teleop.watchdog_s must be finite and > 0, <= 10 (got 1e+09)"),
    (["--set", "teleop.fault_drop_fraction=1.5"], "teleop.fault_drop_fraction must be <= 1 (got 1.5)"),
    (["--set", "teleop.start_delay_s=1e9"], "teleop.start_delay_s must be <= 60"),
    (["--set", "teleop.resync_ticks=2.5"], "teleop.resync_ticks must be a whole number"),
    (["--set", "teleop.overrun_ticks=0.5"], "teleop.overrun_ticks must be a whole number"),
    (["--set", "teleop.controller_wait_fraction=1e6"], "teleop.controller_wait_fraction must be <= 0.9"),
    (["--set", "teleop.max_packet_age_s=1e-9"], "teleop.max_packet_age_s must be >= 0.001"),
    (["--set", "teleop.cpu=0.5"], "teleop.cpu must be a whole number"),
    (["--watchdog-s", "0.0005"], "teleop.watchdog_s must be at least 2 ticks (2 ms at 1000 Hz; got 0.5 ms)"),
    (["--set", "teleop.watchdog_s=0.002", "--rate-hz", "500"], "at least 2 ticks (4 ms at 500 Hz; got 2 ms)"),
    (["--set", "teleop.safe_torque_Nm=0"], "teleop.safe_torque_Nm must be > 0"),
    (["--set", "teleop.max_reengagements=2.5"], "teleop.max_reengagements must be a whole number"),
])
def test_a_bad_teleop_setting_is_one_line_and_exit_2(args, says, capsys, tmp_path):
    base = LOCKSTEP if args[0] != "--duration" else LOCKSTEP[:4]
    code = run(base + args + ["--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err and says in err[-1] and "Traceback" not in "\n".join(err), err[-3:]
    assert not (tmp_path / "out" / "proposed").exists()


def test_zenoh_endpoints_with_another_transport_are_refused(capsys, tmp_path):
    code = run(["teleop", "paper", "--transport", "udp", "--duration", "0.1", "--master-endpoint", "tcp/1.2.3.4:5",
                 "--out", str(tmp_path)])
    assert code == 2 and "--master-endpoint and --slave-endpoint are Zenoh's" in capsys.readouterr().err


def test_a_udp_port_beyond_65535_is_refused_before_a_socket_is_opened():
    from bilateral.realtime.transport import TransportError, UdpTransport
    with pytest.raises(TransportError, match="port of 1-65535"):
        UdpTransport("127.0.0.1:70000", "127.0.0.1:47002")


def test_sweep_values_that_are_whole_numbers_stay_whole():
    assert parse_value("1") == 1 and isinstance(parse_value("1"), int)
    assert parse_value("2.5") == 2.5 and parse_value("1e3") == 1000.0 and parse_value("true") is True
    assert parse_value("abc") == "abc"


def test_a_cache_bound_that_is_not_a_number_falls_back_to_the_default(monkeypatch):
    from bilateral.sim import cache
    for raw in ("nan", "inf", "-inf", "x"):
        monkeypatch.setenv("BILATERAL_CACHE_MAX_MB", raw)
        assert cache.max_bytes() == int(cache.DEFAULT_MAX_MB * 1e6)
    monkeypatch.setenv("BILATERAL_CACHE_MAX_MB", "50")
    assert cache.max_bytes() == 50_000_000


@pytest.mark.parametrize("over, says", [
    ({"network": {"measurements": {"delay_s": 1e308}}}, "network.measurements.delay_s must be <= 3600"),
    ({"network": {"commands": {"jitter_bound_s": 1e300}}}, "network.commands.jitter_bound_s must be <= 3600"),
    ({"network": {"measurements": {"on_loss": "zero"}}}, 'network.measurements.on_loss = "zero" would hand'),
    ({"slave.initial_joint_angles_deg": [60.0, 1e308]}, "initial_joint_angles_deg[1] must be <= 3600"),
    ({"master.sensors": {"encoder_counts": 5e-324}}, "encoder_counts must be whole numbers of counts per turn"),
    ({"master.sensors": {"encoder_counts": 1000.5}}, "encoder_counts must be whole numbers of counts per turn"),
])
def test_scenario_values_no_run_can_use_are_refused_naming_the_key(over, says):
    from bilateral.studies.scenario import ScenarioError, load_scenario
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper", over)
    assert says in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_zero_on_loss_stays_allowed_for_commands():
    from bilateral.studies.scenario import load_scenario
    sc = load_scenario("paper", {"simulation.mode": "sampled",
                                 "network": {"placement": "master", "commands": {"on_loss": "zero"}}})
    assert sc.realism.network.commands.on_loss == "zero"


def test_a_sweep_whose_variants_are_not_valid_scenarios_says_so_and_exits_1(capsys, tmp_path):
    code = run(["sweep", "paper-realistic", "--vary", "simulation.seed=uniform(0,100)", "--monte-carlo", "3",
                "--controller", "proposed", "--no-figures", "--out", str(tmp_path / "sw")])
    out, err = capsys.readouterr()
    assert code == 1 and "3 not run: their variant is not a valid scenario" in out
    assert err.strip().splitlines()[-1].startswith("bilateral: error: 3 of 3 variants are not valid scenarios (the "
                                                   "first, variant 0: simulation.seed must be a whole number")
    assert (tmp_path / "sw" / "runs.csv").exists()                   # what was computed is kept
