"""A quad-X's motors and PX4's control allocation for them (``control_allocator``, PX4 v1.14).

What this follows, read in PX4's tree (``src/modules/control_allocator``):

- ``ActuatorEffectivenessRotors::computeEffectivenessMatrix``: rotor i at ``p_i`` (FRD, m) with thrust
  axis ``a = (0, 0, −1)`` gives the moment ``ct (p_i × a) − ct km_i a`` and the force ``ct a``; ``km_i``
  (m, the yaw moment per newton of thrust) is positive for a counter-clockwise rotor.
- ``ControlAllocationPseudoInverse``: the mix is the pseudo-inverse of that matrix, normalised
  (``updateControlAllocationMatrixScale``): roll and pitch columns by ``sqrt(max(|roll|², |pitch|²) / (m/2))``,
  yaw by its largest entry, thrust by the mean norm of the rows' thrust part; entries below 1e-3 set to 0.
  So a normalised roll torque of 1 asks ±1/√2 of full thrust from each motor of a quad-X, yaw 1 asks ±1, and
  a collective thrust of 1 asks every motor for full thrust.
- ``ControlAllocationSequentialDesaturation`` (``MC_AIRMODE``): with airmode off (0, PX4's default) roll and pitch
  are mixed with the thrust, the thrust may only be *reduced* to make room, then roll and then pitch are
  reduced, and yaw is mixed last, reduced to fit within limits raised by 15 % of the range, after which the
  thrust may again only be reduced; airmode 1 (roll/pitch) lets the thrust move both ways before yaw; airmode 2
  mixes everything and lets the thrust move both ways, then reduces yaw. Each desaturation along a vector
  takes the gain that removes the saturation, then half the gain that remains (PX4's "take the middle").
  The result is clipped to the actuator range.
- ``FunctionMotors::updateValues``: PX4's thrust model ``rel_thrust = f x² + (1 − f) x`` (``THR_MDL_FAC`` = f) is
  inverted to give the motor command x from the relative thrust the allocation asks for.

Units: the control setpoint is PX4's, FRD: normalised roll, pitch, yaw torques and the thrust along −z as a
fraction of the four motors' full thrust (negative up). Actuators are relative thrusts in [0, 1]. Float64
throughout (PX4 computes in float32; the hand-derived cases of PX4's own test file agree to 1e-12).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .jit import jitable

ROLL, PITCH, YAW, THRUST_X, THRUST_Y, THRUST_Z = range(6)
AIRMODES = {"disabled": 0, "roll_pitch": 1, "roll_pitch_yaw": 2}  # MC_AIRMODE 0, 1, 2
_WEAK = 0.2  # computeDesaturationGain: actuators of weaker effectiveness along a vector are not used to desaturate
YAW_HEADROOM = 0.15  # mixYaw: the upper limit raised by 15 % of the range while yaw is desaturated


def quad_x_geometry(arm_length: float, km: float) -> tuple[np.ndarray, np.ndarray]:
    """PX4's quad-X rotor order (``CA_ROTOR0..3``), FRD: positions [4, 3] (m) and moment coefficients (4, m).

    Rotor 0 front right and 1 rear left spin counter-clockwise (km > 0); 2 front left and 3 rear right clockwise.
    ``arm_length``: m, from the centre to each rotor, the arms at 45° to the x axis; ``km``: m, yaw moment per N.
    """
    d = arm_length / math.sqrt(2.0)
    positions = np.array([[d, d, 0.0], [-d, -d, 0.0], [d, -d, 0.0], [-d, d, 0.0]])
    return positions, np.array([km, km, -km, -km])


def effectiveness(positions: np.ndarray, km: np.ndarray, ct: float = 1.0) -> np.ndarray:
    """The [6, m] effectiveness of rotors pushing along −z FRD (``computeEffectivenessMatrix``), per unit ct."""
    a = np.array([0.0, 0.0, -1.0])
    B = np.zeros((6, len(km)))
    for i, (p, k) in enumerate(zip(positions, km, strict=True)):
        B[0:3, i] = ct * np.cross(p, a) - ct * k * a
        B[3:6, i] = ct * a
    return B


def allocation_scale(B: np.ndarray) -> np.ndarray:
    """PX4's ``_control_allocation_scale`` (6) of ``updateControlAllocationMatrixScale`` for effectiveness B."""
    mix = np.linalg.pinv(B)
    m = B.shape[1]
    scale = np.ones(6)
    scale[0] = scale[1] = math.sqrt(max(mix[:, 0] @ mix[:, 0], mix[:, 1] @ mix[:, 1]) / (m / 2.0))
    scale[2] = float(mix[:, 2].max())
    norms = np.linalg.norm(mix[:, 3:6], axis=1)
    nz = int(np.count_nonzero(norms > np.finfo(np.float32).eps))
    if nz:
        scale[3:6] = norms.sum() / nz
    return scale


def normalized_mix(B: np.ndarray) -> np.ndarray:
    """PX4's normalised mix [m, 6]: pinv(B), columns divided by :func:`allocation_scale`, entries < 1e-3 zeroed."""
    mix = np.linalg.pinv(B)
    scale = allocation_scale(B)
    for j in range(6):
        if scale[j] > np.finfo(np.float32).eps:
            mix[:, j] /= scale[j]
    mix[np.abs(mix) < 1e-3] = 0.0
    return mix


@jitable
def _gain(vec: np.ndarray, sp: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """``computeDesaturationGain``: the gain along ``vec`` that removes as much saturation as possible."""
    k_min = 0.0
    k_max = 0.0
    for j in range(sp.shape[0]):
        v = vec[j]
        if abs(v) < _WEAK:
            continue
        s = sp[j]
        if s < lo[j]:
            k = (lo[j] - s) / v
            k_min, k_max = min(k_min, k), max(k_max, k)
        if s > hi[j]:
            k = (hi[j] - s) / v
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


@jitable
def _desaturate(sp: np.ndarray, vec: np.ndarray, lo: np.ndarray, hi: np.ndarray, increase_only: bool) -> np.ndarray:
    """``desaturateActuators``: the gain, then half of what remains; ``increase_only`` refuses a negative gain."""
    g = _gain(vec, sp, lo, hi)
    if increase_only and g < 0.0:
        return sp
    sp = sp + g * vec
    g = 0.5 * _gain(vec, sp, lo, hi)
    return sp + g * vec


@jitable
def allocate_arrays(
    mix: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray, airmode: int
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`allocate` on float64 arrays (``mix`` [m, 6] C-contiguous, ``c`` (6), ``lo``, ``hi`` (m)): compiled
    into the PX4 controller's kernel, plain Python when called from Python."""
    m = mix.shape[0]
    thrust_z = np.ascontiguousarray(mix[:, THRUST_Z])
    yaw = np.ascontiguousarray(mix[:, YAW])
    sp0 = np.empty(m)
    if airmode != 2:
        # the common case first: with the yaw-free mix and the full mix both inside the range, every
        # desaturation gain below is 0 and the result is the full mix (the same arithmetic, in order)
        full = np.empty(m)
        inside = True
        for i in range(m):
            s0 = mix[i, 0] * c[0] + mix[i, 1] * c[1] + mix[i, 3] * c[3] + mix[i, 4] * c[4] + mix[i, 5] * c[5]
            s1 = s0 + mix[i, 2] * c[2]
            sp0[i], full[i] = s0, s1
            if s0 < lo[i] or s0 > hi[i] or s1 < lo[i] or s1 > hi[i]:
                inside = False
        if inside:
            return full, full.copy()
    if airmode == 2:
        sp = np.empty(m)
        for i in range(m):
            sp[i] = (
                mix[i, 0] * c[0] + mix[i, 1] * c[1] + mix[i, 2] * c[2] + mix[i, 3] * c[3] + mix[i, 4] * c[4]
                + mix[i, 5] * c[5]
            )  # fmt: skip
        sp = _desaturate(sp, thrust_z, lo, hi, False)
        sp = _desaturate(sp, yaw, lo, hi, False)
    else:
        sp = sp0
        if airmode == 1:
            sp = _desaturate(sp, thrust_z, lo, hi, False)
        else:
            sp = _desaturate(sp, thrust_z, lo, hi, True)  # only reduce the thrust
            sp = _desaturate(sp, np.ascontiguousarray(mix[:, ROLL]), lo, hi, False)
            sp = _desaturate(sp, np.ascontiguousarray(mix[:, PITCH]), lo, hi, False)
        # mixYaw: yaw last, with some headroom at maximum thrust, then the thrust may only be reduced
        sp = sp + yaw * c[YAW]
        sp = _desaturate(sp, yaw, lo, hi + (hi - lo) * YAW_HEADROOM, False)
        sp = _desaturate(sp, thrust_z, lo, hi, True)
    act = np.empty(m)
    for i in range(m):
        s = sp[i]
        act[i] = lo[i] if s < lo[i] else hi[i] if s > hi[i] else s
    return act, sp


def allocate(mix, control_sp, lo, hi, airmode: int = 0) -> tuple[list[float], list[float]]:
    """PX4's sequential desaturation: (actuator setpoints clipped to [lo, hi] (m), the unclipped ones (m)).

    ``mix`` [m, 6] (array or nested lists), ``control_sp`` (6): PX4's control setpoint, FRD (normalised torques;
    thrust along −z, negative up); ``lo``, ``hi`` (m): the actuator range; ``airmode``: 0 disabled, 1 roll/pitch,
    2 roll/pitch/yaw (``MC_AIRMODE``). The arithmetic is :func:`allocate_arrays`', which the PX4 controller's
    compiled kernel runs in every rate-loop tick of every sub-aircraft.
    """
    act, sp = allocate_arrays(
        np.ascontiguousarray(mix, dtype=float), np.asarray(control_sp, dtype=float),
        np.asarray(lo, dtype=float), np.asarray(hi, dtype=float), int(airmode),
    )  # fmt: skip
    return act.tolist(), sp.tolist()


def thrust_curve(x: np.ndarray | float, factor: float) -> np.ndarray | float:
    """Relative thrust of a motor at command x in [0, 1]: ``f x² + (1 − f) x`` (PX4's model, THR_MDL_FAC = f)."""
    return factor * x * x + (1.0 - factor) * x


def thrust_curve_inverse(rel: np.ndarray | float, factor: float) -> np.ndarray | float:
    """The command x that gives relative thrust ``rel`` >= 0 (``FunctionMotors::updateValues``; identity for f = 0)."""
    if factor <= 0.0:
        return rel
    b = 1.0 - factor
    return -b / (2.0 * factor) + np.sqrt(b * b / (4.0 * factor * factor) + np.asarray(rel) / factor)


@dataclass(frozen=True)
class QuadX:
    """One quad-X sub-aircraft's motors as PX4 allocates to them, and what they produce.

    ``motor_thrust_max`` (N) is one motor's full thrust, ``motor_thrust_min`` (N) its idle; ``arm_length`` (m);
    ``km`` (m): yaw moment per newton of thrust.
    """

    motor_thrust_max: float  # N
    motor_thrust_min: float  # N
    arm_length: float  # m
    km: float  # m

    @property
    def positions(self) -> np.ndarray:
        return quad_x_geometry(self.arm_length, self.km)[0]

    @property
    def km_signed(self) -> np.ndarray:
        return quad_x_geometry(self.arm_length, self.km)[1]

    @property
    def B(self) -> np.ndarray:
        """[6, 4] effectiveness in N and N·m per newton of each motor, FRD."""
        return effectiveness(self.positions, self.km_signed)

    @property
    def mix(self) -> np.ndarray:
        return normalized_mix(self.B)

    @property
    def lower(self) -> float:
        """The actuator range's lower end: the idle thrust as a fraction of full thrust."""
        return self.motor_thrust_min / self.motor_thrust_max

    def unit_torque(self) -> np.ndarray:
        """N·m that a normalised torque of 1 about roll, pitch, yaw (unsaturated) produces: the PX4 unit in N·m."""
        mix = self.mix
        return np.array([(self.B[j] @ mix[:, j]) * self.motor_thrust_max for j in (ROLL, PITCH, YAW)])

    def wrench_FLU(self, motor_thrust: np.ndarray) -> tuple[float, np.ndarray]:
        """(thrust N along +z, torque N·m in FLU) of the four motor thrusts (N)."""
        w = self.B @ np.asarray(motor_thrust, dtype=float)
        return float(-w[5]), np.array([w[0], -w[1], -w[2]])
