name: flight-independent-6d
description: A whole flight - rest on the gear, climb, track independent-6d for one circle, return, land, rest
# ground 2 s + climb 4 s + track 16 s + return 5 s + descend 2.704 s + landed 2.0 s (FlightPlan.phases)
duration: 31.7                  # s
reference:
  flight_plan:
    inner: independent-6d       # the built-in scenario's reference (Figure 9), tracked from its own time 0
    # The AVA COM at rest on the prototype's gear: its feet 0.15 m below the COM (assemblies/prototype.yaml)
    # sink m_t g / (3 k) = 6.24 x 9.81 / (3 x 10000) = 2.0 mm into the floor: 0.15 - 0.002 = 0.148 m.
    rest_position: [0.0, 0.0, 0.148]  # m, world ENU
    rest_yaw_deg: 0.0           # deg
    wait_time: 2.0              # s, on the ground: time for pre-arm checks and arming (the brief's 2 s)
    climb_time: 4.0             # s, to independent-6d's start (0, 0, 1.5) m: 1.35 m, peak 0.63 m/s
    track_time: 16.0            # s, one circle (period 16 s), its first 4 s the inner reference's own ramp
    # Return to 1 m above the take-off spot in 5 s: from the circle's end (1.0, 0.0, 1.38) m moving 0.39 m/s,
    # the quintic peaks near 0.5 m/s (measured on the plan) - as gentle as the tracking itself.
    return_time: 5.0            # s
    hover_height: 1.0           # m, world z of the hover point above the landing spot
    # Down 0.852 m at 0.5 m/s with 1 s smooth blends at both ends: 0.852 / 0.5 + 1 = 2.704 s.
    landing_speed: 0.5          # m/s (FlightPlan's limit; PX4's MPC_LAND_SPEED is 0.7 m/s)
    descent_blend_time: 1.0     # s
initial:
  position: [0.0, 0.0, 0.148]   # m: at rest on the gear (the plan's rest pose)
  rpy_deg: [0.0, 0.0, 0.0]      # deg
envelope:
  ground_contact: true          # the floor carries the gear (ava_drake.systems.ground)
  ground_height: 0.0            # m
