base: large-attitude-error
name: large-attitude-error-roll
description: >-
  As Figure 5 but the 179 deg error is in roll (platform starts upside down). With the joint stops
  every allowed thrust points down, so the AVA falls and crashes 1 m below (the README's recovery
  basin: roll errors up to 62.9 deg recover)
initial:
  rpy_deg: [179.0, 0.0, 0.0]    # deg
