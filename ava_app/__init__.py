"""The application on top of the stack: the studies (compare, campaign, bench, SIL) and the ``ava`` CLI.

Nothing below imports it (the layer contract in ``pyproject.toml``, checked by ``tests/test_layers.py``):
``ava_drake`` (the model) ← ``mpc``, ``hardware_interface`` ← ``diagrams`` ← ``ava_app``.
"""
