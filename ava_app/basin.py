"""The recovery basin of the prototype with its joint stops on: the largest initial roll (and pitch) error
from which the TLC brings the platform back, found by bisection (issue 13, item 7).

Usage: python benchmarks/basin.py [--axis roll pitch] [--tol DEG] [--duration S] [--room]

Each trial flies ``large-attitude-error`` with the 179° yaw error replaced by an initial roll (or pitch)
error of a given size: the reference holds the level pose 1 m up, the initial position error is the
scenario's 0.99 m. A trial *recovers* if the run completes (no envelope exit, no floor) with the attitude
error below 1° and the position error below 0.1 m over its last second. Bisection on [0°, 179°] assumes
the outcome is monotone in the angle; the script checks that the angles on either side of the edge
give the outcomes bisection assumed, and prints the outcome past the edge (how the run ends).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from ava_drake.metrics import tracking_errors
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import SimResult, run_simulation

DURATION = 12.0  # s, a trial
ATT_OK_DEG = 1.0  # deg, attitude error over the last second of a recovered trial
POS_OK_M = 0.1  # m, position error over the last second


def trial(axis: str, angle_deg: float, duration: float = DURATION, room: bool = False) -> tuple[bool, SimResult]:
    """Fly one initial error of ``angle_deg`` about ``axis`` (roll or pitch); (recovered?, result).

    ``room``: the floor 1 km down and the position envelope 1 km wide, so only the attitude decides."""
    rpy = {"roll": [angle_deg, 0.0, 0.0], "pitch": [0.0, angle_deg, 0.0]}[axis]
    spec: dict = {"base": "large-attitude-error", "initial": {"rpy_deg": rpy}}
    if room:
        spec["envelope"] = {"ground_height": -1000.0, "max_position_error": 1000.0}
    sc = load_scenario(spec)
    r = run_simulation(load_assembly("prototype"), sc, duration=duration)
    if not r.ok:
        return False, r
    e_p, e_R = tracking_errors(r.log)
    last = r.log["t"] >= r.log["t"][-1] - 1.0
    return bool(e_R[last].max() < ATT_OK_DEG and e_p[last].max() < POS_OK_M), r


def _describe(r: SimResult) -> str:
    e_p, e_R = tracking_errors(r.log) if r.log else (np.array([math.nan]), np.array([math.nan]))
    tilt = r.summary.get("max_tilt_deg", math.nan)
    return (
        f"{r.status.name} at {r.sim_time:.2f} s; final errors {e_p[-1]:.3f} m, {e_R[-1]:.2f} deg; "
        f"max tilt {tilt:.1f} deg, stop contact {r.summary.get('stop_contact_s', 0.0):.2f} s"
    )


def edge(axis: str, tol: float = 1.0, duration: float = DURATION, room: bool = False) -> tuple[float, float]:
    """(largest recovering angle found, smallest failing angle found), deg, within ``tol``."""
    ok, _ = trial(axis, 0.0, duration, room)
    bad, _ = trial(axis, 179.0, duration, room)
    if not ok or bad:
        raise RuntimeError(f"{axis}: bisection needs 0 deg to recover and 179 deg to fail (got {ok}, {not bad})")
    lo, hi = 0.0, 179.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        good, _ = trial(axis, mid, duration, room)
        lo, hi = (mid, hi) if good else (lo, mid)
    return lo, hi


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--axis", nargs="+", choices=("roll", "pitch"), default=["roll", "pitch"])
    ap.add_argument("--tol", type=float, default=1.0, help="deg, bisection width (default 1)")
    ap.add_argument("--duration", type=float, default=DURATION, help=f"s, each trial (default {DURATION:g})")
    ap.add_argument("--room", action="store_true", help="floor 1 km down, envelope 1 km: the attitude alone decides")
    args = ap.parse_args(argv)
    for axis in args.axis:
        lo, hi = edge(axis, args.tol, args.duration, args.room)
        _, r_lo = trial(axis, lo, args.duration, args.room)
        _, r_hi = trial(axis, hi, args.duration, args.room)
        print(f"{axis}: recovers from {lo:.1f} deg, not from {hi:.1f} deg")
        print(f"  at {lo:.1f} deg: {_describe(r_lo)}")
        print(f"  at {hi:.1f} deg: {_describe(r_hi)}")
        for past in (min(179.0, hi + 10.0), 179.0):
            good, r = trial(axis, past, args.duration, args.room)
            print(f"  at {past:.1f} deg: {'recovers' if good else 'fails'}: {_describe(r)}")
    return 0
