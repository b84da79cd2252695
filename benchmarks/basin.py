"""The recovery basin with the joint stops on, by bisection: ``ava_app.basin`` (its docstring says how).

Usage: python benchmarks/basin.py [--axis roll pitch] [--tol DEG] [--duration S] [--room]
"""

from ava_app.basin import main

if __name__ == "__main__":
    raise SystemExit(main())
