# Four quadrotors built to survive losing one: after a corner of a square is lost, its two
# neighbours must carry half the weight each (the diagonal one carries nothing), so the
# vehicles need thrust margin: assumed stronger motors, 4 x 13 N = 52 N per quadrotor.
base: quad4.yaml                   # relative to this file
name: quad4-ft
description: quad4 with 52 N quadrotors (fault-tolerant to one loss)
sub_aircraft_defaults:
  thrust_max: 52.0                  # N, assumed: 4 motors x 13 N (a 4S/12-inch class)
