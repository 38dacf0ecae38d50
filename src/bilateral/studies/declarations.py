"""Declarations of the scenario keys that belong to no model class: the file's own, ``[system]``, a robot's common
keys, a contact of eq. (3), a profile's pieces, ``[network]``, ``[controllers]`` and its ``[controllers.model]``,
``[[phases]]``.

Like every other key (:mod:`bilateral.models.settings`) each is a :func:`~bilateral.models.settings.setting` with
its default, bounds, unit and description; the scenario reader reads the plain ones through these declarations
(:func:`~bilateral.studies.reader.read_settings`) and the key reference (:mod:`bilateral.studies.keys`, the
documentation's) is generated from them.
"""

from __future__ import annotations

from dataclasses import dataclass

from bilateral.control.base import NULL_SPACE_KD, NULL_SPACE_KP
from bilateral.models.interaction import ANCHORS, CONTACT_SIGNS
from bilateral.models.network import PLACEMENTS
from bilateral.models.settings import REQUIRED, setting

#: bounds of a robot's initial state: the largest initial joint angle, degrees (ten turns), and joint speed, deg/s
MAX_ANGLE_DEG = 3600.0
MAX_SPEED_DEG_S = 36_000.0


@dataclass(frozen=True)
class FileSettings:
    """The scenario file's own keys (top level)."""

    name: str = setting("", text=True, doc="the scenario's name (default: the file's stem), used in output folders")
    description: str = setting("", text=True, doc="one line on what the scenario is")


@dataclass(frozen=True)
class SystemSettings:
    """``[system]``: the scalings of the tasks (6) and the sign of the contact force in (1)."""

    alpha: float = setting(1.0, gt=0, doc="position scaling α of (6): x_m − α x_s → 0")
    beta: float = setting(1.0, gt=0, doc="force scaling β of (6): f_h + β f_e → 0")
    contact_sign: str = setting("paper", choices=tuple(CONTACT_SIGNS),
                                doc='"+Jᵀf" on the left of (1) as printed ("paper") or f as the force applied to the '
                                    'robot ("applied"; NOTES item 3)')


@dataclass(frozen=True)
class RobotSettings:
    """``[master]`` and ``[slave]``: the keys of every robot, beside its model's own."""

    model: str = setting("planar2link", text=True,
                         doc="the robot model, a name of bilateral.models.robots.ROBOT_MODELS (planar2link, urdf)")
    initial_joint_angles_deg: float = setting(REQUIRED, size="n", ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, unit="deg",
                                              doc="q(0), one per joint")
    initial_joint_speeds_deg_s: float = setting(0.0, size="n", ge=-MAX_SPEED_DEG_S, le=MAX_SPEED_DEG_S,
                                                unit="deg/s", doc="q̇(0), one per joint")


@dataclass(frozen=True)
class ControllerModelSettings:
    """``[<robot>.controller_model]``: the robot the controller believes in (model error), as the robot model's own
    keys, each replacing the plant's value, and"""

    mass_scale: float = setting(1.0, gt=0, doc="a factor on every mass (a model with masses_kg; a URDF robot's own "
                                               "key scales its links' inertias too)")


@dataclass(frozen=True)
class ContactSettings:
    """``[operator]`` and ``[environment]``: the contact of eq. (3), f = f^r − B ẋ − K (x − x⁰)."""

    damping_Ns_m: float = setting(REQUIRED, ge=0, unit="N·s/m", doc="B = b I")
    stiffness_N_m: float = setting(REQUIRED, ge=0, unit="N/m", doc="K = k I (0 with b = 0 and f^r = 0: no contact)")
    anchor: str = setting("initial", choices=ANCHORS,
                          doc="the spring's rest point x⁰: the robot's initial end-effector position or the origin "
                              "(the literal eq. (3); NOTES item 1)")


@dataclass(frozen=True)
class PieceSettings:
    """``[[<robot>.disturbance]]``, ``[[operator.exogenous_force]]``, ``[[environment.exogenous_force]]``: one piece
    of a profile, holding on (start_s, next start] (a robot's disturbance has one value per joint, a force one per
    task axis)."""

    start_s: float = setting(REQUIRED, ge=0, unit="s", doc="where the piece starts (0 for the first, increasing)")
    kind: str = setting("constant", choices=("constant", "sinusoid"),
                        doc="constant: value; sinusoid: offset + amplitude · sin(ω t + φ)")
    value: float = setting(REQUIRED, size="k", doc="a constant piece's value")
    offset: float = setting(0.0, size="k", doc="a sinusoid's offset")
    amplitude: float = setting(REQUIRED, size="k", doc="a sinusoid's amplitude")
    frequency_hz: float = setting(REQUIRED, size="k", ge=0, unit="Hz", doc="a sinusoid's frequency (or the next)")
    angular_frequency_rad_s: float = setting(REQUIRED, size="k", ge=0, unit="rad/s",
                                             doc="a sinusoid's ω (or frequency_hz, not both)")
    phase_deg: float = setting(0.0, size="k", unit="deg", doc="a sinusoid's phase φ")


@dataclass(frozen=True)
class NetworkSettings:
    """``[network]``: where the controller runs; its two channels are ``[network.measurements]`` and
    ``[network.commands]``."""

    placement: str = setting("none", choices=PLACEMENTS,
                             doc="none (no network), or the site of a centralised controller (master, slave); a "
                                 "site-local law's halves run at both")


@dataclass(frozen=True)
class ControllerListSettings:
    """``[controllers]``: which controllers a run uses (read as a list of names; each controller's gains are in
    ``[controllers.<name>]``)."""

    run: str = setting("", text=True, doc="the controllers to run, a list of registered names (default: the "
                                          "centralised four of the paper)")


@dataclass(frozen=True)
class ControllersSettings:
    """``[controllers]``: the null-space task of a redundant robot, for every controller."""

    null_space_kp: float = setting(NULL_SPACE_KP, ge=0, key="null_space_kp_1_s2", unit="1/s²",
                                   doc="a redundant robot's null-space stiffness towards its initial posture")
    null_space_kd: float = setting(NULL_SPACE_KD, ge=0, key="null_space_kd_1_s", unit="1/s",
                                   doc="a redundant robot's null-space damping")


@dataclass(frozen=True)
class ContactModelSettings:
    """``[controllers.model]``: the impedances of (3) the controllers assume (model error; default: the true
    ones)."""

    operator_damping_Ns_m: float = setting(REQUIRED, gt=0, unit="N·s/m", doc="the operator's B the controllers assume")
    operator_stiffness_N_m: float = setting(REQUIRED, gt=0, unit="N/m", doc="the operator's K the controllers assume")
    environment_damping_Ns_m: float = setting(REQUIRED, gt=0, unit="N·s/m",
                                              doc="the environment's B the controllers assume")
    environment_stiffness_N_m: float = setting(REQUIRED, gt=0, unit="N/m",
                                               doc="the environment's K the controllers assume")


@dataclass(frozen=True)
class PhaseSettings:
    """``[[phases]]``: a stretch of the run whose metrics are reported apart (default: the whole run)."""

    name: str = setting(REQUIRED, text=True, doc="its name (distinct)")
    start_s: float = setting(REQUIRED, ge=0, unit="s", doc="it holds on (start_s, end_s] (from 0: [0, end_s])")
    end_s: float = setting(REQUIRED, gt=0, unit="s", doc="its end, at most simulation.duration_s")
