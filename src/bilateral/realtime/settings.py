"""The ``[teleop]`` table of a scenario: how the two sites of ``bilateral teleop`` run (every key optional)."""

from __future__ import annotations

from dataclasses import dataclass

from bilateral.models.settings import setting
from bilateral.realtime.transport import TRANSPORTS

SITES = ("master", "slave")


@dataclass(frozen=True)
class TeleopSettings:
    """Keys of a scenario's ``[teleop]`` table (every one optional)."""

    transport: str = setting("zenoh", choices=tuple(TRANSPORTS),
                             doc="a transport of bilateral.realtime.transport.TRANSPORTS: zenoh, udp, or inprocess "
                                 "(both sites in one process, lock-step)")
    watchdog_s: float = setting(0.005, gt=0, le=10.0, unit="s", doc="no valid packet for this long: the safe state")
    safe_damping_Nms_rad: float = setting(5.0, ge=0, unit="N·m·s/rad",
                                          doc="D of the safe state's τ = G(q) + σ Jᵀ f − D q̇")
    resync_ticks: int = setting(50, ge=1, le=1_000_000, whole=True, unit="ticks",
                                  doc="ticks of the re-synchronisation handshake (no watchdog expiry) before the ramp")
    reengage_torque_rate_Nm_s: float = setting(500.0, gt=0, unit="N·m/s",
                                               doc="slew bound of the re-engagement ramp (a torque step ≤ this / rate)")
    start: str = setting("engaged", choices=("engaged", "ramp"),
                         doc="at tick 0: the controller's torques at once (as the simulator), or ramped from the hold")
    controller_wait_fraction: float = setting(0.35, ge=0, le=0.9, unit="ticks",
                                              doc="how long in a tick the controller site waits for the remote "
                                                  "site's measurement of that tick")
    remote_wait_fraction: float = setting(0.0, ge=0, le=0.9, unit="ticks",
                                          doc="how long in a tick the remote site waits for the command computed "
                                              "from its measurement of that tick (0: it applies the newest command "
                                              "it has, one tick later, and keeps its tick short)")
    start_delay_s: float = setting(0.3, gt=0, le=60.0, unit="s",
                                   doc="tick 0 this long after the master first hears the slave")
    connect_timeout_s: float = setting(20.0, gt=0, le=3600.0, unit="s",
                                       doc="give up when the peer is not heard for this long")
    max_packet_age_s: float = setting(0.5, ge=0.001, le=60.0, unit="s",
                                      doc="a packet older than the youngest one seen by more than this is stale "
                                          "(dropped): the limit follows the link's delay")
    key_file: str = setting("", text=True,
                            doc="the sites' shared key (hex, owner-readable only; `bilateral teleop-key FILE`): every "
                                "packet of a run carries a tag from a session key derived from it and both sites' "
                                "nonces (bilateral.realtime.auth); `bilateral teleop` makes a fresh one when none is "
                                "given; a site process (--site) refuses to run without one")
    master_endpoint: str = setting("tcp/127.0.0.1:7447", text=True, doc="Zenoh: where the master site listens")
    slave_endpoint: str = setting("tcp/127.0.0.1:7448", text=True, doc="Zenoh: where the slave site listens")
    zenoh_connect_to_slave: str = setting("", text=True,
                                          doc="Zenoh: where the master connects (\"\": slave_endpoint; a link "
                                              "emulator's, e.g. tcp/127.0.0.1:47401: bilateral link --tcp)")
    zenoh_connect_to_master: str = setting("", text=True,
                                           doc="Zenoh: where the slave connects (\"\": master_endpoint; a link "
                                               "emulator's: bilateral link --tcp)")
    multicast_scouting: str = setting("off", choices=("off", "on"), doc="Zenoh multicast scouting")
    zenoh_config: str = setting("", text=True,
                                doc="Zenoh: a JSON5 file of Zenoh's own configuration this site's session starts "
                                    "from (TLS certificates with tls/ endpoints, mutual TLS, access control); the "
                                    "mode, endpoints and scouting are then set from the keys above")
    master_udp: str = setting("127.0.0.1:47001", text=True, doc="UDP: the master site's host:port")
    slave_udp: str = setting("127.0.0.1:47002", text=True, doc="UDP: the slave site's host:port")
    udp_to_slave: str = setting("", text=True, doc="UDP: where the master sends (\"\": slave_udp; a link emulator's "
                                                   "address to route through it: bilateral link)")
    udp_to_master: str = setting("", text=True, doc="UDP: where the slave sends (\"\": master_udp; a link emulator's "
                                                    "address: bilateral link)")
    same_clock: str = setting("auto", choices=("auto", "yes", "no"),
                              doc="both sites read one monotonic clock (auto: yes when both addresses are loopback); "
                                  "else the slave estimates the offset from the packets' time stamps")
    host_liveness: str = setting("auto", choices=("auto", "yes", "no"),
                                 doc="both sites on one host: each sees the other's process die within a tick "
                                     "(a robust mutex in shared memory, bilateral.realtime.liveness; auto: yes "
                                     "when both addresses are loopback and the host has them)")
    overrun_ticks: int = setting(10, ge=1, le=1_000_000, whole=True, unit="ticks",
                                   doc="a site this many ticks behind its deadlines enters the safe state")
    max_joint_speed_rad_s: float = setting(50.0, gt=0, unit="rad/s",
                                           doc="a faster joint reading puts the site in its safe state (runaway)")
    safe_force_bound_N: float = setting(100.0, ge=0, le=1e6, unit="N",
                                        doc="the hold compensates the contact force reading within ± this (each "
                                            "component): a hold cannot push harder than this whatever the reading")
    max_torque_Nm: float = setting(1000.0, gt=0, le=1e6, unit="N·m",
                                   doc="the largest torque per joint a site writes while engaged or ramping (the "
                                       "device's limits where lower; set it to the device's rating): a controller "
                                       "diverging between its runaway checks cannot command more")
    safe_torque_Nm: float = setting(300.0, gt=0, le=1e6, unit="N·m",
                                    doc="the largest torque per joint of the safe state, damping and the ramp's "
                                        "hold (the device's limits where lower)")
    hold_speed_rad_s: float = setting(5.0, gt=0, unit="rad/s",
                                      doc="the hold did not hold: a joint faster than this in the safe state (or in "
                                          "damping) escalates it, escalate_after_s after it began")
    hold_drift_rad: float = setting(0.2, gt=0, le=100.0, unit="rad",
                                    doc="the hold did not hold: a joint this far from where the site began to hold "
                                        "(or to damp) escalates, safe → damping (τ = −D q̇) → brake (zero torque)")
    escalate_after_s: float = setting(0.02, ge=0, le=60.0, unit="s",
                                      doc="each step of the escalation is given this long before the next is taken "
                                          "for speed or drift")
    max_joint_travel_rad: float = setting(6.283185307179586, gt=0, le=1000.0, unit="rad",
                                          doc="the workspace: a joint this far from its reading at tick 0 puts the "
                                              "site in its safe state (and escalates from there), in every mode")
    reengage_speed_rad_s: float = setting(0.5, gt=0, unit="rad/s",
                                          doc="a site re-engages only when every joint is slower than this")
    max_reengagements: int = setting(20, ge=0, le=1_000_000, whole=True,
                                     doc="re-engagements a site makes at most; the next time it would, it gives up "
                                         "(holds, says so and ends the run)")
    cpu: int = setting(-1, ge=-1, whole=True, doc="the CPU a site process keeps to (−1: the master the first, the slave the "
                                         "last of those allowed)")
    realtime_priority: int = setting(10, ge=0, le=99, whole=True,
                                       doc="SCHED_FIFO priority (1-99) of each site's loop thread (Linux; needs root or "
                                           "CAP_SYS_NICE, else the site says so and runs as usual; 0: the normal "
                                           "scheduler)")
    fault_drop_fraction: float = setting(0.0, ge=0, le=1.0, doc="fault injection: drop this fraction of the packets a site "
                                         "sends (0 in real use)")
    fault_spike_at_s: float = setting(-1.0, doc="fault injection: a delay spike starts at this run time (−1: none)")
    fault_spike_s: float = setting(0.0, ge=0, le=3600.0, unit="s", doc="fault injection: the spike's length (packets held)")
    status_interval_s: float = setting(1.0, gt=0, unit="s", doc="the live status line's period")
    log_flush_s: float = setting(1.0, gt=0, unit="s", doc="a site flushes its log at least this often")
