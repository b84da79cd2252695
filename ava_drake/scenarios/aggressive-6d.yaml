base: independent-6d
name: aggressive-6d
description: >-
  An aggressive independent 6-D manoeuvre (beyond the paper's): a faster, wider circle while the
  platform rolls by 48 deg, so the pseudo-inverse asks quadrotors to tilt past their 55 deg joints
duration: 24.0                  # s
reference:
  position:
    center: [0.0, 0.0, 1.5]     # m
    amplitude: [1.5, 1.5, 0.3]  # m
    period: [7.0, 7.0, 5.0]     # s
    phase_deg: [90.0, 0.0, 0.0] # deg
  attitude_rpy_deg:
    center: [0.0, 0.0, 0.0]     # deg
    amplitude: [48.0, 20.0, 30.0]  # deg
    period: [6.0, 9.0, 11.0]    # s
  ramp_time: 4.0                # s
plant:
  joint_stops: true             # the default: the 55 deg ball joints stop the quadrotors (a couple on quadrotor and platform)
