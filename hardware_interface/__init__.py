"""The CAN bus to the PX4 sub-aircraft ("Swarmlink", python-can + cantools).

- ``ids``: frame IDs, message types and enums (``swarmlink.dbc`` holds the wire format);
- ``errors``: the codec's errors (``ProtocolError`` and its subclasses);
- ``messages``: the decoded messages (``Setpoint``, ``ArmMode``, ``AttTelem``, ``RateTelem``, ``Heartbeat``);
- ``codec``: the DBC-backed ``Codec`` (validation; NED/FRD on the wire, converted only here);
- ``link``: link state, rolling counters (``CounterTracker``) and rejects by reason (``RejectCounter``);
- ``dbc``: the per-assembly DBC for standard CAN tools (``ava can dbc``);
- ``can_timing``: generic CAN frame timing and bus load; ``schedule``: Swarmlink's traffic and its load
  (``ava can busload``);
- ``bridge``: the central side as a Drake system (``CanBridge``);
- ``node``: an emulated PX4 quadrotor behind a bus node (``NodeEmulator``);
- ``bus``: opening a python-can bus, the simulation clock, the fault injector (``FaultyBus``);
- ``bench``: the codec's throughput and the bus latencies (``ava bench``).
"""
