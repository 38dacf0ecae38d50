"""The two-site loop: a teleoperator's master and slave sites, each with its device, exchanging packets.

==========================  =====================================================================================
``settings``                the ``[teleop]`` table
``packets``                 the packet layout, declared once, and the functions that write and check it
``tick``                    one site's tick, written once (Python, or compiled by ``native``)
``site``                    a site: its device, transport, clock, events and log around the tick
``devices``                 the device protocol; a simulated robot (the project's plant, sensors and actuators)
``mujoco_device``           a robot on MuJoCo as a device
``transport``               the transports (a protocol and a registry): Zenoh, UDP, in-process
``native``                  the tick and the simulated device compiled, with the C kernels
``build``                   a scenario's sites: devices, the controller's tick, what they hold before tick 0
``lockstep``                both sites in one process on a virtual clock
``process``                 one site as a real-time process: handshake, deadlines, signals, status
``merge``, ``recording``    the site logs, and their merge into the simulator's trajectory format
``liveness``                on one host, a peer's death seen within a tick
==========================  =====================================================================================
"""
