name: flight-hover
description: A first flight - rest on the gear, climb to 1 m, hover 4 s, land, rest (hardware bring-up)
# ground 1 s + climb 2 s + hover 4 s + return 1 s + descend 2.704 s + landed 1.0 s (FlightPlan.phases)
duration: 11.704                # s
reference:
  flight_plan:
    inner: hover                # the built-in hover's reference: level at (0, 0, 1) m
    # the AVA COM at rest on the prototype's gear (as flight-independent-6d: 0.15 m less 2.0 mm of sink)
    rest_position: [0.0, 0.0, 0.148]  # m, world ENU
    rest_yaw_deg: 0.0           # deg
    wait_time: 1.0              # s on the ground: the central asks the nodes to arm at 0.5 s, they answer in ~15 ms
    climb_time: 2.0             # s, 0.852 m up: a quintic peaking at 1.875 x 0.852 / 2 = 0.80 m/s
    track_time: 4.0             # s of hover at (0, 0, 1) m
    return_time: 1.0            # s, to the hover point above the landing spot (already there: a hold)
    hover_height: 1.0           # m
    # down 0.852 m at 0.5 m/s with 1 s smooth blends at both ends: 0.852 / 0.5 + 1 = 2.704 s
    landing_speed: 0.5          # m/s (PX4's MPC_LAND_SPEED is 0.7 m/s)
    descent_blend_time: 1.0     # s
initial:
  position: [0.0, 0.0, 0.148]   # m: at rest on the gear
  rpy_deg: [0.0, 0.0, 0.0]      # deg
envelope:
  ground_contact: true          # the floor carries the gear (ava_drake.systems.ground)
  ground_height: 0.0            # m
