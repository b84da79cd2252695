# Four quadrotors on the vertices of a regular tetrahedron around the payload's COM: a space frame
# (edge 1.41 m) that keeps full 6-DoF control, with margin, after losing any one of them.
# A planar square cannot: after a corner is lost the COM lies on the edge of the remaining triangle
# (see configs/assemblies/quad4-ft.yaml and ava_drake.limits.control_margin). Rotor-wash interaction
# between the upper and lower vehicles is not modelled.
base: prototype
name: tetra4
description: Four F450 quadrotors at the vertices of a tetrahedron (tolerates losing any one)
payload:
  mass: 2.5                         # kg, assumed: platform plus a 1 m cube-diagonal space frame
  inertia: [0.30, 0.30, 0.30]       # kg m^2, assumed
  # Assumed: the prototype's gear would stand above the two lower quadrotors (joints 0.5 m below the payload
  # COM); this frame's feet reach 0.3 m below them (past an F450's rotor plane and legs), under its corners.
  landing_gear:
    feet:                           # m, payload frame F2, from the payload COM
      - [0.5, 0.5, -0.8]
      - [-0.5, 0.5, -0.8]
      - [-0.5, -0.5, -0.8]
      - [0.5, -0.5, -0.8]
sub_aircraft_defaults:
  # Designed to tolerate losing any one vehicle: with the prototype's 20 % torque reserve the three left cannot
  # carry it (control margin after a loss below 0); 15 % keeps that margin positive (ava faults).
  torque_reserve: 0.15
sub_aircraft:
  - {name: t1, node_id: 1, position: [0.5, 0.5, 0.5]}      # m, payload frame
  - {name: t2, node_id: 2, position: [-0.5, 0.5, -0.5]}    # m
  - {name: t3, node_id: 3, position: [-0.5, -0.5, 0.5]}    # m
  - {name: t4, node_id: 4, position: [0.5, -0.5, -0.5]}    # m
