"""The CAN bus to the PX4 sub-aircraft ("Swarmlink", python-can + cantools).

- ``protocol``: the DBC-backed codec (29-bit IDs, NED/FRD on the wire, validation, counters);
- ``bridge``: the central side as a Drake system (``CanBridge``);
- ``node``: an emulated PX4 quadrotor behind a bus node (``NodeEmulator``);
- ``bus``: opening a python-can bus, the simulation clock, the fault injector (``FaultyBus``);
- ``busload``: frame timing and the bus load of this protocol's schedule.

``plant="can"`` is wired by ``diagrams.can_plant``; ``ava can ...`` lives in ``ava_app``.
"""
