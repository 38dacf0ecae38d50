"""The host liveness witness (bilateral.realtime.liveness): a killed process is seen dead, a normal end is not."""

import subprocess
import sys
import time

import pytest

from bilateral.realtime import liveness

pytestmark = pytest.mark.skipif(bool(liveness.available()), reason=liveness.available() or "available")

HOLDER = """
import sys, time
from bilateral.realtime import liveness
a = liveness.Alive(sys.argv[1], "slave")
print("held", flush=True)
if sys.argv[2] == "end":
    time.sleep(0.2)
    a.close()
    print("ended", flush=True)
time.sleep(60)
"""


def _holder(key, how):
    p = subprocess.Popen([sys.executable, "-c", HOLDER, key, how], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def _watch_until(watch, seconds):
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        if watch.died():
            return time.monotonic()
        time.sleep(1e-4)
    return None


def test_a_killed_holder_is_seen_dead_within_a_millisecond_or_two(tmp_path):
    key = liveness.key_of("test-kill", str(tmp_path))
    p = _holder(key, "kill")
    watch = liveness.PeerWatch(key, "slave")
    try:
        assert not watch.died() and not watch.died()        # held: alive
        t_kill = time.monotonic()
        p.kill()
        seen = _watch_until(watch, 5.0)
        assert seen is not None and seen - t_kill < 0.05, "the death was not seen"
        assert watch.died()                                 # it stays dead
    finally:
        p.kill()
        p.wait()
        watch.close()


def test_a_normal_end_is_no_death_and_a_stale_file_is_none_either(tmp_path):
    key = liveness.key_of("test-end", str(tmp_path))
    p = _holder(key, "end")
    watch = liveness.PeerWatch(key, "slave")
    try:
        assert not watch.died()
        assert p.stdout.readline().strip() == "ended"
        assert _watch_until(watch, 0.3) is None            # ended with the flag: not a death
    finally:
        p.kill()
        p.wait()
        watch.close()
    # a file left by a killed process, before this watch saw it held: no death of this run's peer
    key2 = liveness.key_of("test-stale", str(tmp_path))
    p = _holder(key2, "kill")
    p.kill()
    p.wait()
    stale = liveness.PeerWatch(key2, "slave")
    try:
        assert _watch_until(stale, 0.2) is None
    finally:
        stale.close()
        liveness._path(key2, "slave").unlink(missing_ok=True)
