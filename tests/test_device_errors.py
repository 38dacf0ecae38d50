"""A device from outside the project (``--device MODULE:FACTORY``) that fails or answers garbage: one line naming
the site, the method and what was wrong (a DeviceError), never a traceback; the site's logs and ``timing.json``
stay whole (the process test is in ``tests/test_teleop_processes.py``)."""

import numpy as np
import pytest

from bilateral.realtime.devices import CheckedDevice, DeviceError, DeviceLimits, Reading


class Fake:
    """A two-joint device whose answers the test sets."""

    def __init__(self, n=2, r=2, limits=(10.0, 10.0)):
        self.n, self.r, self.limits = n, r, DeviceLimits(np.array(limits))
        self.reading = Reading(0.0, np.zeros(2), np.zeros(2), np.zeros(2))
        self.applied = np.zeros(2)
        self.fail = None

    def read(self):
        if self.fail == "read":
            raise RuntimeError("encoder lost")
        return self.reading

    def write(self, tau):
        if self.fail == "write":
            raise OSError("bus off")
        return self.applied

    def enable(self):
        if self.fail == "enable":
            raise PermissionError("motor driver refused")

    def disable(self):
        if self.fail == "disable":
            raise TimeoutError("no answer")


def one_line(err) -> str:
    text = str(err.value)
    assert "\n" not in text and "the slave's device (Fake)" in text
    return text


def test_a_good_device_passes_through_unchanged():
    d = Fake()
    d.reading = Reading(1.5, np.array([0.1, 0.2]), np.array([0.3, 0.4]), np.array([5.0, 6.0]), None, np.ones(2))
    c = CheckedDevice(d, "slave", 2, 2)
    rd = c.read()
    assert rd.time_s == 1.5 and np.array_equal(rd.q, [0.1, 0.2]) and np.array_equal(rd.paired, [1.0, 1.0])
    assert rd.force_rate is None and np.array_equal(c.write(np.ones(2)), [0.0, 0.0])
    assert np.array_equal(c.limits.torque_Nm, [10.0, 10.0]) and not hasattr(c, "brake")


@pytest.mark.parametrize("method", ["read", "write", "enable", "disable"])
def test_a_device_method_that_raises_is_named_with_its_error(method):
    d = Fake()
    d.fail = method
    c = CheckedDevice(d, "slave", 2, 2)
    with pytest.raises(DeviceError) as err:
        getattr(c, method)(*([np.zeros(2)] if method == "write" else []))
    text = one_line(err)
    assert f"{method}() raised" in text and type_of(method) in text


def type_of(method):
    return {"read": "RuntimeError: encoder lost", "write": "OSError: bus off",
            "enable": "PermissionError: motor driver refused", "disable": "TimeoutError: no answer"}[method]


@pytest.mark.parametrize("reading, says", [
    (None, "read() returned NoneType None (expected a Reading"),
    ((0.0, np.zeros(2), np.zeros(2), np.zeros(2)), "read() returned tuple"),
    (Reading(0.0, np.zeros(3), np.zeros(2), np.zeros(2)), "read() gave q of shape (3,) (expected 2 numbers)"),
    (Reading(0.0, np.zeros(2), None, np.zeros(2)), "read() gave qd of None"),
    (Reading(0.0, np.zeros(2), np.zeros(2), "ten newtons"), "read() gave force of"),
    (Reading("noon", np.zeros(2), np.zeros(2), np.zeros(2)), "read() gave time_s = 'noon'"),
    (Reading(0.0, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(5)), "read() gave force_rate of shape (5,)"),
])
def test_a_reading_of_the_wrong_kind_or_shape_is_refused_in_one_line(reading, says):
    d = Fake()
    d.reading = reading
    with pytest.raises(DeviceError) as err:
        CheckedDevice(d, "slave", 2, 2).read()
    assert says in one_line(err)


@pytest.mark.parametrize("applied, says", [(None, "write() gave the torque applied of None"),
                                           (np.zeros(3), "write() gave the torque applied of shape (3,)")])
def test_a_write_that_answers_garbage_is_refused_in_one_line(applied, says):
    d = Fake()
    d.applied = applied
    with pytest.raises(DeviceError) as err:
        CheckedDevice(d, "slave", 2, 2).write(np.zeros(2))
    assert says in one_line(err)


@pytest.mark.parametrize("make, says", [
    (lambda: Fake(n=3), "has n = 3 joints and r = 2 force components; the scenario's slave has 2 and 2"),
    (lambda: Fake(limits=(10.0, -1.0)), "limits.torque_Nm must be 2 non-negative numbers"),
    (lambda: Fake(limits=(10.0,)), "limits.torque_Nm must be 2 non-negative numbers"),
    (lambda: Fake(limits=(np.nan, 1.0)), "limits.torque_Nm must be 2 non-negative numbers"),
])
def test_a_device_of_the_wrong_size_or_limits_is_refused_before_the_run(make, says):
    with pytest.raises(DeviceError) as err:
        CheckedDevice(make(), "slave", 2, 2)
    assert says in one_line(err)


def test_an_object_that_is_no_device_says_what_it_lacks():
    with pytest.raises(DeviceError, match=r"the slave's device \(str\) has no 'n'"):
        CheckedDevice("/home/user", "slave", 2, 2)
