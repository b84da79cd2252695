base: hover
name: sub-failure
description: >-
  Hover 1.5 m up; sub-aircraft node 3's motors stop at 4 s and the controller side learns it 0.1 s
  later (a lost heartbeat/telemetry). With reallocation the lost quadrotor leaves N; where the rest
  keep a control margin (tetra4, hex6) 6-DoF control remains; with n = 3 the safe mode engages but
  no allocation can hold the platform (see ava faults).
duration: 14.0                  # s
reference:
  position: {center: [0.0, 0.0, 1.5]}         # m
  attitude_rpy_deg: {center: [0.0, 0.0, 0.0]} # deg
initial:
  position: [0.0, 0.0, 1.5]     # m
  rpy_deg: [0.0, 0.0, 0.0]      # deg
failures:
  - {node: 3, time: 4.0, detection_delay: 0.1}  # node ID, s, s
plant:
  joint_stops: true             # the default: the ball joints stop the quadrotors at their cones (a lost vehicle hangs at its stop)
reallocate: true
envelope:
  max_position_error: 6.0       # m
