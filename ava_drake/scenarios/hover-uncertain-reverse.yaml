base: hover
name: hover-uncertain-reverse
description: >-
  A held-out uncertainty case (issue #15), defined after both MPCs and all weights were fixed and
  tuned on nothing: the model wrong the other way (the controllers believe the platform heavier and
  stiffer than it is), the unknown block elsewhere, 1.5x hover-uncertain's wind and 2x its sensor noise.
duration: 30.0                  # s
plant:
  added_mass: 0.3               # kg: a block the controller does not know
  added_mass_offset: [-0.08, 0.10, 0.02]  # m, payload frame
  added_inertia: [0.0015, 0.0015, 0.0015]  # kg m^2, about its own COM
controller_model:
  payload_mass_scale: 1.2       # the controller's platform mass is 20 % high
  payload_inertia_scale: 1.3    # its platform inertia 30 % high
  com_offset: [-0.015, 0.02, 0.0]  # m: it places the joints 2.5 cm off relative to the COM
disturbance:
  force_bound: 4.5              # N, wind on the platform (1.5x hover-uncertain)
  torque_bound: 0.45            # N m
  sub_bound: 2.25               # rad/s^2 on each quadrotor
  bias_fraction: 0.5
  seed: 31
noise:
  position: 0.02                # m, 1-sigma (2x hover-uncertain)
  velocity: 0.04                # m/s
  attitude_deg: 0.6             # deg
  angular_velocity: 0.02        # rad/s
  period: 1/128                 # s
  seed: 32
