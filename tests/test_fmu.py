"""The FMU link over MAVLink (``hardware_interface.fmu``, DESIGN.md §9): a fake FMU on an ``os.openpty()`` pair
writes real MAVLink v2 (pymavlink) and the systems read it through the slave's path, as from the USB serial port.

Figures asserted:
- NED/FRD → ENU/FLU by hand: p (1, 2, 3) → (2, 1, -3); rates (p, q, r) → (p, -q, -r); a level FMU facing
  north is yaw +90° in ENU; roll-pitch-yaw (φ, θ, ψ) → (φ, -θ, π/2 - ψ); body-FRD velocity 1 m/s forward while
  facing east is (1, 0, 0) ENU; unsupported frames refused by name.
- Lever arm by hand: r = (0.1, 0, 0), yaw 90°, ω = (0, 0, 1) rad/s → p_C = p_F + (0, 0.1, 0), v_C = v_F +
  (-0.1, 0, 0); roll 90°, r = (0, 0.2, 0), ω = (1, 0, 0) → p_C = p_F + (0, 0, 0.2), v_C = v_F + (0, -0.2, 0).
- Round trip plant → FmuEncoder → pty → FmuStateSource within float32 quantisation: |Δp| ≤ 3e-7 m,
  |Δv| ≤ 3e-7 m/s, rotation ≤ 2e-7 rad, |Δω| ≤ 1.2e-7 rad/s, for ODOMETRY (body and NED velocity) and
  ATTITUDE_QUATERNION + LOCAL_POSITION_NED. float32 keeps 24 bits: half an ulp is 2.4e-7 for |p| in [4, 8) m
  (here |p| < 4: 1.2e-7), 6e-8 for |ω| in [1, 2) rad/s, 3e-8 for a quaternion component (≈ 1.2e-7 rad);
  measured worst 1.17e-7 m, 5.6e-8 rad, 6.2e-8 m/s, 2.9e-8 rad/s.
- Ordering by the FMU's timestamps: one older and one duplicate message change nothing (stale = 1,
  duplicate = 1); a jump back by more than 1 s is a clock restart (clock_resets = 1).
- Staleness: before the first message the documented no-estimate state, age = +inf, fresh = 0; after 0.5 s of
  silence fresh = 0 and 0.5 ≤ age ≤ 0.5 + one update (diagram time), and on the wall clock with a reader thread.
- 60 good ODOMETRY with 58 corrupted chunks between them: all 60 accepted, bad frames counted (≥ 12 CRC errors;
  measured crc 44, incompat_flags 25, unknown_msgid 5), every byte accounted for (bytes_in = in frames +
  discarded + pending).
- Fuzz: 10⁵ random bytes into a live source: no exception, the reader alive, exactly the 10⁵ junk bytes
  discarded, every decoded frame accounted for, and the 4 good messages after it arrive.
- Sticks → reference by hand (max 1 m/s horizontal, 0.5 m/s vertical, 45°/s, deadband 0.05): full forward
  for 1 s moves p_d by (1, 0, 0) m facing east, (0, 0.5, 0) m at half stick facing north; the yaw stick turns
  45° in 1 s; the leash stops p_d at hold + 5 m; stale sticks (0.51 s) hold the setpoint.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import numpy as np
import pytest
from conftest import ASSEMBLIES
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pymavlink.dialects.v20 import common as mavlink2

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.rotations import quat_to_rotmat, rotmat_to_quat, rpy_to_rotmat
from ava_drake.state import REF_P, REF_Q, REF_V, REF_W, payload_state
from hardware_interface import codec
from hardware_interface.fmu import (
    BadQuaternionError,
    FmuEncoder,
    FmuEstimator,
    FmuSample,
    FmuStateSource,
    MavlinkFramer,
    MavlinkLink,
    NonFiniteFieldError,
    PilotReferenceSource,
    Sticks,
    UnsupportedFrameError,
    com_to_fmu,
    fmu_to_com,
    lever_arm,
    odometry_to_enu,
    open_fmu_pty_link,
    open_pty,
)
from hardware_interface.fmu.frames import (
    attitude_to_enu,
    frd_to_flu,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
)
from hardware_interface.fmu.pilot import apply_deadband, manual_control_sticks, rc_channels_sticks

ASM = load_assembly(str(ASSEMBLIES / "hex6.yaml"))  # h_c = (6.5, -7.9, 2.7) mm: a lever arm beyond the FMU's
FMU_P = np.array([0.12, -0.05, 0.08])  # m, the FMU in F2
NAN_COV = [math.nan] + [0.0] * 20
S2 = math.sqrt(0.5)


@pytest.fixture
def pty_link():
    link = open_fmu_pty_link()
    yield link
    link.close()


def _odometry(mav, t_s, p=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0), **kw):
    """An ODOMETRY message at FMU time t_s (s), NED/FRD fields."""
    frame, child = kw.pop("frame_id", 1), kw.pop("child_frame_id", 12)
    return mav.odometry_encode(round(t_s * 1e6), frame, child, *p, list(q), *v, *w, NAN_COV, NAN_COV, **kw)


def _angle(Ra, Rb) -> float:
    """The angle (rad) between two rotations, accurate near 0 (acos of the trace is not: ~2e-8 rad floor):
    ‖Ra - Rb‖_F = 2√2 sin(θ/2)."""
    return 2.0 * math.asin(min(np.linalg.norm(np.asarray(Ra) - np.asarray(Rb)) / (2.0 * math.sqrt(2.0)), 1.0))


def _same_rotation(qa, qb) -> float:
    return _angle(quat_to_rotmat(qa), quat_to_rotmat(qb))


# --------------------------------------------------------------------------- the frame change, by hand


def test_ned_frd_to_enu_flu_by_hand():
    assert ned_to_enu([1.0, 2.0, 3.0]).tolist() == [2.0, 1.0, -3.0]  # north 1, east 2, down 3
    assert frd_to_flu([0.1, 0.2, 0.3]).tolist() == [0.1, -0.2, -0.3]  # body rates p, q, r
    # a level FMU facing north (q_NF = identity) faces +y in ENU: yaw +90° about +z
    q = quat_ned_frd_to_enu_flu([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(q, [S2, 0.0, 0.0, S2], atol=1e-15)
    # facing east in NED (yaw +90°, clockwise from north) is yaw 0 in ENU
    np.testing.assert_allclose(quat_ned_frd_to_enu_flu([S2, 0.0, 0.0, S2]), [1.0, 0.0, 0.0, 0.0], atol=1e-15)
    # roll-pitch-yaw (φ, θ, ψ) in NED/FRD is (φ, -θ, π/2 - ψ) in ENU/FLU: right wing down stays roll +,
    # nose up is pitch + in FRD and - in FLU, heading from north clockwise becomes heading from east anticlockwise
    for phi, theta, psi in [(0.3, 0.0, 0.0), (0.0, 0.4, 0.0), (0.0, 0.0, 1.1), (0.2, -0.5, 2.9), (-1.2, 0.7, -2.0)]:
        q_NF = rotmat_to_quat(rpy_to_rotmat([phi, theta, psi]))
        q_EL = quat_ned_frd_to_enu_flu(q_NF)
        assert _angle(quat_to_rotmat(q_EL), rpy_to_rotmat([phi, -theta, math.pi / 2 - psi])) < 1e-12
        assert _same_rotation(quat_enu_flu_to_ned_frd(q_EL), q_NF) < 1e-12  # and back
    # the rates follow the attitude: ω in FLU rotates into the world as ω in FRD does into NED
    q_NF = rotmat_to_quat(rpy_to_rotmat([0.2, -0.5, 2.9]))
    w_F = np.array([0.3, -0.7, 1.1])
    q_EL, w_L = attitude_to_enu(q_NF, w_F)
    np.testing.assert_allclose(quat_to_rotmat(q_EL) @ w_L, ned_to_enu(quat_to_rotmat(q_NF) @ w_F), atol=1e-14)


def test_the_mavlink_frame_change_agrees_with_the_can_codecs():
    """Two boundaries speak PX4's frames (the CAN codec, this link): they must agree on the same attitude."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        q_NF = rotmat_to_quat(rpy_to_rotmat(rng.uniform(-3, 3, 3)))
        R_EL = codec.ned_frd_to_enu_flu(quat_to_rotmat(q_NF))
        assert _angle(R_EL, quat_to_rotmat(quat_ned_frd_to_enu_flu(q_NF))) < 1e-12
        w = rng.normal(size=3)
        np.testing.assert_array_equal(codec.flu_to_frd(w), frd_to_flu(w))


def test_odometry_frames_velocity_and_refusals():
    east = [S2, 0.0, 0.0, S2]  # facing east
    # body FRD velocity: 1 m/s forward while facing east is (1, 0, 0) in ENU; position (N 1, E 2, D -3)
    s = odometry_to_enu(1, 12, (1.0, 2.0, -3.0), east, (1.0, 0.0, 0.0), (0.0, 0.0, 0.5))
    np.testing.assert_allclose(s.p_WF_W, [2.0, 1.0, 3.0])
    np.testing.assert_allclose(s.v_WF_W, [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(s.w_WP_P, [0.0, 0.0, -0.5])  # yawing clockwise (FRD +r) is -z in FLU
    np.testing.assert_allclose(s.q_WP, [1.0, 0.0, 0.0, 0.0], atol=1e-15)
    # the same motion with the velocity in LOCAL_NED (PX4 v1.14+), BODY_NED (deprecated: body FRD for
    # velocities) and the older ESTIM_NED pose frame (18)
    for frame, child, v in [(1, 1, (0.0, 1.0, 0.0)), (1, 8, (1.0, 0.0, 0.0)), (18, 12, (1.0, 0.0, 0.0))]:
        s2 = odometry_to_enu(frame, child, (1.0, 2.0, -3.0), east, v, (0.0, 0.0, 0.5))
        np.testing.assert_allclose(s2.v_WF_W, [1.0, 0.0, 0.0], atol=1e-15)
    for frame, child, name in [
        (4, 12, "MAV_FRAME_LOCAL_ENU"),  # an ENU pose: not what PX4 sends; refused, not guessed
        (20, 12, "MAV_FRAME_LOCAL_FRD"),  # world FRD, arbitrary heading
        (0, 12, "MAV_FRAME_GLOBAL"),
        (1, 20, "MAV_FRAME_LOCAL_FRD"),  # velocity in world FRD
        (1, 21, "MAV_FRAME_LOCAL_FLU"),
    ]:
        with pytest.raises(UnsupportedFrameError, match=name):
            odometry_to_enu(frame, child, (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (0, 0, 0))
    with pytest.raises(NonFiniteFieldError, match="position"):
        odometry_to_enu(1, 12, (math.nan, 0, 0), (1, 0, 0, 0), (0, 0, 0), (0, 0, 0))
    with pytest.raises(NonFiniteFieldError, match="q"):  # MAVLink: first element NaN = attitude unknown
        odometry_to_enu(1, 12, (0, 0, 0), (math.nan, 0, 0, 0), (0, 0, 0), (0, 0, 0))
    with pytest.raises(NonFiniteFieldError, match="rates"):
        odometry_to_enu(1, 12, (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (0, math.inf, 0))
    for q in [(0.0, 0.0, 0.0, 0.0), (1.1, 0.0, 0.0, 0.0)]:
        with pytest.raises(BadQuaternionError):
            odometry_to_enu(1, 12, (0, 0, 0), q, (0, 0, 0), (0, 0, 0))


def test_lever_arm_by_hand():
    p_F, v_F = np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.0, 0.0])
    # COM 0.1 m ahead of the FMU, facing north (yaw 90°), yawing at 1 rad/s
    yaw90 = np.array([S2, 0.0, 0.0, S2])
    x = fmu_to_com(FmuSample(p_F, yaw90, v_F, np.array([0.0, 0.0, 1.0])), np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(x[0:3], p_F + [0.0, 0.1, 0.0], atol=1e-15)
    np.testing.assert_allclose(x[7:10], v_F + [-0.1, 0.0, 0.0], atol=1e-15)  # ω × r = (0, 0.1, 0) body = -x world
    np.testing.assert_allclose(x[3:7], yaw90)
    # rolled 90° (left side up), COM 0.2 m to the left, rolling at 1 rad/s
    roll90 = np.array([S2, S2, 0.0, 0.0])
    x = fmu_to_com(FmuSample(p_F, roll90, v_F, np.array([1.0, 0.0, 0.0])), np.array([0.0, 0.2, 0.0]))
    np.testing.assert_allclose(x[0:3], p_F + [0.0, 0.0, 0.2], atol=1e-15)
    np.testing.assert_allclose(x[7:10], v_F + [0.0, -0.2, 0.0], atol=1e-15)
    # com_to_fmu undoes it; the lever arm is h_c - p_PF
    p_back, v_back = com_to_fmu(x, np.array([0.0, 0.2, 0.0]))
    np.testing.assert_allclose(p_back, p_F, atol=1e-15)
    np.testing.assert_allclose(v_back, v_F, atol=1e-15)
    np.testing.assert_allclose(lever_arm(ASM.h_c, FMU_P), ASM.h_c - FMU_P)
    with pytest.raises(ValueError):
        lever_arm([0.0, 0.0], [0.0, 0.0, 0.0])


# --------------------------------------------------------------------------- the round trip through a pty


class _KnownMotion(LeafSystem):
    """A payload state known in closed form (its derivatives need not agree: only transport is tested)."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("payload_state", 13, self._calc)

    @staticmethod
    def at(t: float) -> np.ndarray:
        p = np.array([3.0 * math.sin(0.7 * t), -2.0 + math.cos(1.3 * t), 1.5 + 0.5 * t])
        q = rotmat_to_quat(rpy_to_rotmat([0.4 * math.sin(2 * t), -0.3 * math.cos(1.7 * t), 2.5 * t - 3.0]))
        v = np.array([1.2 * math.cos(t), -0.8, 0.3 * math.sin(3 * t)])
        w = np.array([0.9 * math.sin(t), -1.1, 0.6 * math.cos(2 * t)])
        return payload_state(p, q, v, w)

    def _calc(self, context, output):
        output.SetFromVector(self.at(context.get_time()))


@pytest.mark.parametrize(
    "messages,stream,velocity_frame",
    [
        (("odometry",), "odometry", "body"),
        (("odometry",), "odometry", "ned"),
        (("attitude_quaternion", "local_position_ned"), "attitude_position", "body"),
    ],
)
def test_round_trip_plant_encoder_pty_source(pty_link, messages, stream, velocity_frame):
    b = DiagramBuilder()
    plant = b.AddSystem(_KnownMotion())
    enc = b.AddSystem(
        FmuEncoder(pty_link.fmu, ASM, FMU_P, period=1 / 250, messages=messages, velocity_frame=velocity_frame)
    )
    src = b.AddSystem(FmuStateSource(pty_link.host, ASM, FMU_P, period=1 / 500, stream=stream))
    b.Connect(plant.get_output_port(), enc.get_input_port())
    sim = Simulator(b.Build())
    ctx = src.GetMyContextFromRoot(sim.get_mutable_context())
    worst = np.zeros(4)
    for k in range(1, 41):
        sim.AdvanceTo(0.05 * k)
        x = src.GetOutputPort("payload_state").Eval(ctx)
        t_fmu = ctx.get_discrete_state(0).get_value()[14]  # the FMU time of the held estimate (s)
        x_true = _KnownMotion.at(t_fmu)
        err = [
            np.abs(x[0:3] - x_true[0:3]).max(),
            _same_rotation(x[3:7], x_true[3:7]),
            np.abs(x[7:10] - x_true[7:10]).max(),
            np.abs(x[10:13] - x_true[10:13]).max(),
        ]
        worst = np.maximum(worst, err)
        age, fresh = src.GetOutputPort("estimate_status").Eval(ctx)
        assert fresh == 1.0 and 0.0 <= age <= 1 / 250 + 1e-9
    assert worst[0] <= 3e-7 and worst[1] <= 2e-7 and worst[2] <= 3e-7 and worst[3] <= 1.2e-7, worst
    assert worst[0] > 0  # float32 did round something: the comparison is not trivially exact
    st = src.stats()
    assert st["rejected"] == {} and st["stale"] == 0 and st["duplicate"] == 0
    assert st["estimates"] >= 490  # 500 sent in 2 s (250 Hz); the last few after the final update
    link = pty_link.host.stats()
    assert link["bad_frames"] == {} and link["bytes_discarded"] == 0 and link["read_errors"] == {}
    assert sum(enc.stats()["sent"].values()) == 501 * len(messages)  # 0, 4 ms, ..., 2 s


# --------------------------------------------------------------------------- ordering, staleness


def _source_sim(link, **kw):
    b = DiagramBuilder()
    src = b.AddSystem(FmuStateSource(link, ASM, FMU_P, **kw))
    sim = Simulator(b.Build())
    return sim, src, src.GetMyContextFromRoot(sim.get_mutable_context())


def test_older_and_duplicate_messages_do_not_replace_a_newer_one(pty_link):
    sim, src, ctx = _source_sim(pty_link.host, period=0.01)
    mav = pty_link.fmu.mav
    for t, north in [(100.000, 1.0), (100.010, 2.0), (100.005, 3.0), (100.010, 4.0)]:  # B newest; C older; D dup
        pty_link.fmu.send(_odometry(mav, t, p=(north, 0.0, 0.0)))
    sim.AdvanceTo(0.005)
    x = src.GetOutputPort("payload_state").Eval(ctx)
    r = src.r_FC_P
    assert x[1] == pytest.approx(2.0 + r[0])  # north 2 -> ENU y; level and facing north, body forward is +y
    st = src.stats()
    assert (st["accepted"], st["stale"], st["duplicate"], st["clock_resets"]) == (2, 1, 1, 0)
    pty_link.fmu.send(_odometry(mav, 100.020, p=(5.0, 0.0, 0.0)))
    sim.AdvanceTo(0.015)
    assert src.GetOutputPort("payload_state").Eval(ctx)[1] == pytest.approx(5.0 + r[0])
    # more than restart_gap (1 s) back: the FMU restarted; accepted, and the ordering starts afresh
    pty_link.fmu.send(_odometry(mav, 0.002, p=(6.0, 0.0, 0.0)))
    pty_link.fmu.send(_odometry(mav, 0.001, p=(7.0, 0.0, 0.0)))  # older than the restart's first: stale
    sim.AdvanceTo(0.025)
    assert src.GetOutputPort("payload_state").Eval(ctx)[1] == pytest.approx(6.0 + r[0])
    st = src.stats()
    assert (st["accepted"], st["stale"], st["duplicate"], st["clock_resets"]) == (4, 2, 1, 1)


def test_attitude_and_position_combine_and_the_older_sets_the_age():
    est = FmuEstimator(np.zeros(3), stream="attitude_position")
    mav = mavlink2.MAVLink(None, 1, 1)
    assert not est.ingest(mav.attitude_quaternion_encode(10_000, 1, 0, 0, 0, 0, 0, 0), t_recv=5.0)
    assert est.state is None  # no position yet: no estimate
    assert est.ingest(mav.local_position_ned_encode(9_990, 1.0, 2.0, -3.0, 0, 0, 0), t_recv=5.0)
    assert est.t_fmu == pytest.approx(9.990)  # the older of the two
    np.testing.assert_allclose(est.state[0:3], [2.0, 1.0, 3.0])
    assert est.age(5.0) == pytest.approx(0.010)  # offset 5.0 - 10.0 from the attitude, the least delayed
    assert not est.ingest(mav.local_position_ned_encode(9_990, 9.0, 9.0, 9.0, 0, 0, 0), t_recv=5.0)  # duplicate
    assert not est.ingest(_odometry(mav, 10.0), t_recv=5.0)  # the other stream: ignored, counted
    assert est.stats()["duplicate"] == 1 and est.stats()["ignored"] == {"ODOMETRY": 1}


def test_no_estimate_then_fresh_then_stale_after_half_a_second_of_silence(pty_link):
    x0 = payload_state(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    sim, src, ctx = _source_sim(pty_link.host, period=0.005, stale_after=0.1, no_estimate_state=x0)
    sim.AdvanceTo(0.05)
    np.testing.assert_array_equal(src.GetOutputPort("payload_state").Eval(ctx), x0)  # the documented default
    age, fresh = src.GetOutputPort("estimate_status").Eval(ctx)
    assert age == math.inf and fresh == 0.0
    mav = pty_link.fmu.mav
    boot = 37.0  # the FMU's clock: its own origin, not the diagram's
    t = 0.05
    while t < 0.25 - 1e-9:  # 100 Hz for 0.2 s
        pty_link.fmu.send(_odometry(mav, boot + t, p=(t, 0.0, 0.0)))
        t = round(t + 0.01, 6)
        sim.AdvanceTo(t)
        age, fresh = src.GetOutputPort("estimate_status").Eval(ctx)
        assert fresh == 1.0 and age <= 0.01 + 1e-9
    sim.AdvanceTo(0.24 + 0.5)  # the last message was read at 0.24 (diagram time): 0.5 s of silence
    age, fresh = src.GetOutputPort("estimate_status").Eval(ctx)
    assert fresh == 0.0 and age == pytest.approx(0.5, abs=1e-9)  # 0.5 to rounding (the FMU clock is 37.24 s)
    sim.AdvanceTo(0.75)
    age, fresh = src.GetOutputPort("estimate_status").Eval(ctx)
    assert fresh == 0.0 and 0.5 <= age <= 0.51 + 1e-9
    assert not np.array_equal(src.GetOutputPort("payload_state").Eval(ctx), x0)  # the last estimate is held


def test_staleness_on_the_wall_clock_with_a_reader_thread():
    """Hardware-like: a fake FMU thread writes at 100 Hz for 0.2 s of wall time, the host reads in its own
    thread, the diagram runs in real time; 0.8 s later the estimate is stale with age ≥ 0.5 s."""
    with open_fmu_pty_link(threaded=True) as link:
        sim, src, ctx = _source_sim(link.host, period=0.005, stale_after=0.2)
        sim.set_target_realtime_rate(1.0)
        stop = threading.Event()

        def fmu():
            t0 = time.monotonic()
            while not stop.is_set() and (t := time.monotonic() - t0) < 0.2:
                link.fmu.send(_odometry(link.fmu.mav, 500.0 + t, p=(t, 0, 0)))
                time.sleep(0.01)

        th = threading.Thread(target=fmu, daemon=True)
        th.start()
        sim.Initialize()
        sim.AdvanceTo(0.15)
        age, fresh = src.GetOutputPort("estimate_status").Eval(ctx)
        assert fresh == 1.0 and age < 0.2
        sim.AdvanceTo(1.0)
        stop.set()
        th.join()
        age, fresh = src.GetOutputPort("estimate_status").Eval(ctx)
        assert fresh == 0.0 and age >= 0.5
        assert link.host.reader_alive and 5 <= src.stats()["accepted"] <= 21


# --------------------------------------------------------------------------- bad bytes


def _pump(link, data: bytes) -> None:
    """Write ``data`` into the FMU's end while the host (no reader thread) reads it: a pty holds only a few kB."""
    link.fmu.write_raw(data)
    deadline = time.monotonic() + 10.0
    while link.fmu.tx_pending and time.monotonic() < deadline:
        link.fmu.flush()
        link.host.poll()
    link.host.poll()
    assert link.fmu.tx_pending == 0


def _corruption(rng: np.random.Generator, k: int, good: bytes) -> bytes:
    """One of five kinds of damage between good frames."""
    kind = k % 5
    if kind == 0:  # junk with start markers in it
        junk = bytearray(rng.integers(0, 256, 40, dtype=np.uint8).tobytes())
        junk[5], junk[20] = 0xFD, 0xFE
        return bytes(junk)
    if kind == 1:  # a whole frame with one payload byte flipped: a CRC error
        bad = bytearray(good)
        bad[30] ^= 0x40
        return bytes(bad)
    if kind == 2:  # a frame cut short (its claimed length runs into the next good frame)
        return good[:100]
    if kind == 3:  # a v1 header for a known message, garbage after it
        return bytes([0xFE, 28, 7, 1, 1, 30]) + bytes(30)
    return bytes([0xFD, 20, 0x80, 0, 3, 1, 1, 0x4B, 0x01, 0x00]) + bytes(22)  # unknown incompat flags


def test_corrupted_bytes_between_good_messages(pty_link):
    sim, src, ctx = _source_sim(pty_link.host, period=0.01)
    mav = pty_link.fmu.mav
    rng = np.random.default_rng(14)
    stream = bytearray()
    n_good, flipped = 60, 0
    for k in range(n_good):
        good = _odometry(mav, 10.0 + 0.01 * k, p=(float(k), 0.0, 0.0)).pack(mav)
        mav.seq = (mav.seq + 1) % 256
        stream += good
        if k < n_good - 2:  # the last two clean: nothing claimed is left waiting at the end
            stream += _corruption(rng, k, good)
            flipped += k % 5 == 1
    _pump(pty_link, stream)
    sim.AdvanceTo(0.005)
    st = src.stats()
    assert st["accepted"] == n_good and st["stale"] == 0 and st["rejected"] == {}
    assert src.GetOutputPort("payload_state").Eval(ctx)[1] == pytest.approx(n_good - 1 + src.r_FC_P[0])
    link = pty_link.host.stats()
    assert link["frames"] == n_good
    assert link["bad_frames"]["crc"] >= flipped == 12
    assert link["bad_frames"]["incompat_flags"] >= 11
    assert link["bytes_in"] == len(stream)
    assert link["bytes_in"] == link["bytes_in_frames"] + link["bytes_discarded"] + link["bytes_pending"]
    assert link["bytes_in_frames"] == n_good * 242 and link["bytes_pending"] == 0  # v2 trims trailing zeros


def test_a_bogus_header_does_not_swallow_the_good_frame_behind_it():
    """Why the link frames itself: pymavlink's robust parser drops the whole length a bad header claims."""
    mav = mavlink2.MAVLink(None, 1, 1)
    good = mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav)
    bogus = bytes([0xFD, 30, 0, 0, 0, 1, 1, 0, 0, 0])  # claims a 30-byte HEARTBEAT: its CRC will fail
    data = bogus + good + bytes(40)
    robust = mavlink2.MAVLink(None)
    robust.robust_parsing = True
    assert [m.get_type() for m in robust.parse_buffer(data)] == ["BAD_DATA", "BAD_DATA"]  # the heartbeat lost
    fr = MavlinkFramer()
    assert [m.get_type() for m in fr.feed(data)] == ["HEARTBEAT"]
    assert fr.stats()["bad_frames"] == {"crc": 1} and fr.bytes_discarded == len(data) - len(good)


def test_framer_fuzz_in_random_chunks_accounts_for_every_byte():
    rng = np.random.default_rng(1)
    data = rng.integers(0, 256, 100_000, dtype=np.uint8).tobytes()
    fr = MavlinkFramer()
    got, i = [], 0
    while i < len(data):
        n = int(rng.integers(1, 600))
        got += fr.feed(data[i : i + n])
        i += n
    st = fr.stats()
    assert st["bytes_in"] == 100_000
    assert st["bytes_in"] == st["bytes_in_frames"] + st["bytes_discarded"] + st["bytes_pending"]
    assert st["bytes_pending"] <= 280  # at most one claimed frame still being read
    assert st["frames"] == len(got) and sum(st["bad_frames"].values()) > 500  # ~780 markers, nearly all bad


def test_fuzz_random_bytes_into_a_live_source():
    """10⁵ random bytes through the pty into a source with a reader thread, then 4 good messages."""
    with open_fmu_pty_link(threaded=True) as link:
        sim, src, ctx = _source_sim(link.host, period=0.01)
        rng = np.random.default_rng(14)
        junk = rng.integers(0, 256, 100_000, dtype=np.uint8).tobytes()
        link.fmu.write_raw(junk)
        assert link.fmu.flush(timeout=10.0)  # the reader drains the pty meanwhile
        for k in range(4):
            link.fmu.send(_odometry(link.fmu.mav, 1.0 + 0.01 * k, p=(float(k), 0, 0)))
        assert link.fmu.flush(timeout=10.0)
        total = link.fmu.bytes_sent
        assert total > len(junk) + 4 * 200
        deadline = time.monotonic() + 10.0
        while link.host.stats()["bytes_in"] < total and time.monotonic() < deadline:
            time.sleep(0.01)
        sim.AdvanceTo(0.005)
        h = link.host.stats()
        assert h["reader_alive"] and h["read_errors"] == {} and not h["closed"]
        assert h["bytes_in"] == total
        assert h["bytes_in"] == h["bytes_in_frames"] + h["bytes_discarded"] + h["bytes_pending"]
        assert h["bytes_pending"] == 0
        assert h["bytes_discarded"] == len(junk)  # every junk byte refused, every good frame's byte kept
        assert sum(h["bad_frames"].values()) > 500  # (measured 817: incompat_flags 419, crc 222, unknown_msgid 176)
        st = src.stats()
        # every frame decoded went somewhere: to the source (accepted, refused, ignored, stale, duplicate)
        # or counted as unused by the link
        to_source = st["accepted"] + st["stale"] + st["duplicate"] + sum(st["rejected"].values())
        assert h["frames"] == to_source + sum(st["ignored"].values()) + sum(h["unused"].values()) + h["other_system"]
        assert st["estimates"] >= 4  # the good messages after the junk arrived
        assert src.GetOutputPort("payload_state").Eval(ctx)[1] == pytest.approx(3.0 + src.r_FC_P[0])


def test_wrong_types_nan_fields_and_refused_frames_are_counted_not_raised(pty_link):
    sim, src, ctx = _source_sim(pty_link.host, period=0.01)
    mav, fmu = pty_link.fmu.mav, pty_link.fmu
    fmu.send(_odometry(mav, 1.00, p=(1.0, 0, 0)))
    fmu.send(mav.heartbeat_encode(2, 12, 0, 0, 0))  # nobody subscribes: unused at the link
    fmu.send(mav.attitude_quaternion_encode(1_010, 1, 0, 0, 0, 0, 0, 0))  # the other stream: ignored
    fmu.send(_odometry(mav, 1.02, p=(math.nan, 0, 0)))
    fmu.send(_odometry(mav, 1.03, q=(0.0, 0.0, 0.0, 0.0)))
    fmu.send(_odometry(mav, 1.04, frame_id=mavlink2.MAV_FRAME_LOCAL_ENU))
    fmu.send(_odometry(mav, 1.05, quality=-1))
    sim.AdvanceTo(0.005)
    st = src.stats()
    assert st["accepted"] == 1 and st["ignored"] == {"ATTITUDE_QUATERNION": 1}
    assert st["rejected"] == {
        "NonFiniteFieldError": 1,
        "BadQuaternionError": 1,
        "UnsupportedFrameError": 1,
        "EstimatorFailedError": 1,
    }
    assert pty_link.host.stats()["unused"] == {"HEARTBEAT": 1}
    assert src.GetOutputPort("payload_state").Eval(ctx)[1] == pytest.approx(1.0 + src.r_FC_P[0])
    assert "EstimatorFailedError" in repr(src.estimator.rejected)  # the counter keeps the last error for a log


def test_encoder_skips_a_non_finite_state(pty_link):
    b = DiagramBuilder()
    enc = b.AddSystem(FmuEncoder(pty_link.fmu, ASM, FMU_P, period=0.01))
    diagram = b.Build()
    ctx = diagram.CreateDefaultContext()
    enc.get_input_port().FixValue(enc.GetMyContextFromRoot(ctx), np.full(13, math.nan))
    sim = Simulator(diagram, ctx)
    sim.AdvanceTo(0.1)
    assert enc.stats()["skipped_nonfinite"] == 11 and enc.stats()["sent"] == {}


# --------------------------------------------------------------------------- lifecycle, other connections


def test_close_twice_and_a_vanished_fmu_end():
    pair = open_pty()
    pair.close()
    pair.close()
    link = open_fmu_pty_link(threaded=True)
    link.pty.close_master()  # the FMU's end disappears (a USB cable pulled)
    deadline = time.monotonic() + 5.0
    while link.host.reader_alive and time.monotonic() < deadline:
        time.sleep(0.01)
    st = link.host.stats()
    assert st["closed"] and not st["reader_alive"] and sum(st["read_errors"].values()) == 1
    link.close()
    link.close()
    assert not link.host.send(_odometry(link.host.mav, 0.0))  # a closed link refuses quietly


def test_device_paths_with_a_baud_rate_and_a_missing_device():
    with open_pty() as pair:
        link = MavlinkLink(f"{pair.device}:921600", threaded=False)  # as a serial port: path and baud
        try:
            box = link.subscribe(["ODOMETRY"])
            mav = mavlink2.MAVLink(None, 1, 1)
            os.write(pair.master_fd, _odometry(mav, 1.0).pack(mav))
            deadline = time.monotonic() + 5.0
            while not (got := (link.poll(), box.drain())[1]) and time.monotonic() < deadline:
                time.sleep(0.001)
            assert len(got) == 1
        finally:
            link.close()
    with pytest.raises(AvaInputError, match="cannot open the serial device"):
        MavlinkLink("/dev/ava-no-such-fmu", threaded=False)
    with pytest.raises(AvaInputError, match="baud"):
        with open_pty() as pair:
            MavlinkLink(f"{pair.device}:12345", threaded=False)


def test_a_pymavlink_connection_string_udp_loopback():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    host = MavlinkLink(f"udpin:127.0.0.1:{port}", threaded=False)
    fmu = MavlinkLink(f"udpout:127.0.0.1:{port}", threaded=False, source_system=1, source_component=1)
    try:
        box = host.subscribe(["ODOMETRY"])
        fmu.send(_odometry(fmu.mav, 2.5, p=(1.0, 2.0, 3.0)))
        deadline = time.monotonic() + 5.0
        got = []
        while not got and time.monotonic() < deadline:
            host.poll()
            got = box.drain()
            time.sleep(0.005)
        assert len(got) == 1 and got[0].time_usec == 2_500_000 and got[0].get_srcSystem() == 1
    finally:
        host.close()
        fmu.close()
        host.close()


# --------------------------------------------------------------------------- the pilot's sticks


def test_stick_mapping_and_deadband_by_hand():
    mav = mavlink2.MAVLink(None)
    s = manual_control_sticks(mav.manual_control_encode(1, 1000, -500, 750, 250, 0))
    assert s == Sticks(forward=1.0, right=-0.5, up=0.5, yaw_right=0.25)
    s = manual_control_sticks(mav.manual_control_encode(1, 0, 0, -1000, 0, 0), manual_z="bipolar")
    assert s.up == -1.0
    rc = mav.rc_channels_encode(1000, 8, 1500, 2000, 1250, 1000, *([1500] * 14), 255)
    assert rc_channels_sticks(rc) == Sticks(forward=1.0, right=0.0, up=-0.5, yaw_right=-1.0)
    assert rc_channels_sticks(rc, rc_reverse=(2,)).forward == -1.0
    assert apply_deadband(0.04, 0.05) == 0.0 and apply_deadband(-0.04, 0.05) == 0.0
    assert apply_deadband(0.525, 0.05) == pytest.approx(0.5) and apply_deadband(-1.0, 0.05) == -1.0


def _pilot_sim(link, **kw):
    b = DiagramBuilder()
    pilot = b.AddSystem(PilotReferenceSource(link, (1.0, 2.0, 3.0), **kw))
    sim = Simulator(b.Build())
    return sim, pilot, pilot.GetMyContextFromRoot(sim.get_mutable_context())


def _fly(sim, fmu, make, t_end, dt=0.02):
    """Send one pilot message before every update (50 Hz) until ``t_end``."""
    t = sim.get_context().get_time()
    while t < t_end - 1e-9:
        m = make(t)
        if m is not None:
            fmu.send(m)
        t = round(t + dt, 9)
        sim.AdvanceTo(t)


def test_manual_control_moves_the_setpoint_by_hand(pty_link):
    sim, pilot, ctx = _pilot_sim(pty_link.host, leash=(5.0, 5.0, 2.0))
    mav, fmu = pty_link.fmu.mav, pty_link.fmu
    ref = pilot.GetOutputPort("reference").Eval(ctx)
    np.testing.assert_array_equal(ref[REF_P], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(ref[REF_Q], [1.0, 0.0, 0.0, 0.0])
    assert pilot.GetOutputPort("pilot_status").Eval(ctx).tolist() == [math.inf, 0.0]
    # full forward for 1 s facing east (yaw 0): 1 m/s east
    _fly(sim, fmu, lambda t: mav.manual_control_encode(1, 1000, 0, 500, 0, 0), 1.0)
    ref = pilot.GetOutputPort("reference").Eval(ctx)
    np.testing.assert_allclose(ref[REF_P], [2.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(ref[REF_V], [1.0, 0.0, 0.0], atol=1e-12)
    age, fresh = pilot.GetOutputPort("pilot_status").Eval(ctx)
    assert fresh == 1.0 and age < 0.02 + 1e-9
    # inside the deadband (4 % of full stick): nothing moves
    _fly(sim, fmu, lambda t: mav.manual_control_encode(1, 40, -40, 520, 40, 0), 2.0)
    ref = pilot.GetOutputPort("reference").Eval(ctx)
    np.testing.assert_allclose(ref[REF_P], [2.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_array_equal(ref[REF_V], [0.0, 0.0, 0.0])
    # right stick full and throttle full up for 1 s: 1 m/s south (right of east), 0.5 m/s up
    _fly(sim, fmu, lambda t: mav.manual_control_encode(1, 0, 1000, 1000, 0, 0), 3.0)
    np.testing.assert_allclose(pilot.GetOutputPort("reference").Eval(ctx)[REF_P], [2.0, 1.0, 3.5], atol=1e-12)
    # yaw stick full right for 1 s: 45° clockwise, yaw -45°
    _fly(sim, fmu, lambda t: mav.manual_control_encode(1, 0, 0, 500, 1000, 0), 4.0)
    ref = pilot.GetOutputPort("reference").Eval(ctx)
    h = math.radians(-45.0) / 2
    np.testing.assert_allclose(ref[REF_Q], [math.cos(h), 0.0, 0.0, math.sin(h)], atol=1e-12)
    np.testing.assert_allclose(ref[REF_W], [0.0, 0.0, -math.radians(45.0)], atol=1e-12)
    assert pilot.stats()["accepted"] == 200 and pilot.stats()["rejected"] == {}


def test_half_stick_facing_north_the_leash_and_stale_sticks(pty_link):
    sim, pilot, ctx = _pilot_sim(pty_link.host, hold_yaw=math.pi / 2, stale_after=0.51)
    mav, fmu = pty_link.fmu.mav, pty_link.fmu
    # x = 525: (0.525 - 0.05) / 0.95 = 0.5 of full stick, facing north: 0.5 m/s north
    _fly(sim, fmu, lambda t: mav.manual_control_encode(1, 525, 0, 500, 0, 0), 1.0)
    ref = pilot.GetOutputPort("reference").Eval(ctx)
    np.testing.assert_allclose(ref[REF_P], [1.0, 2.5, 3.0], atol=1e-12)
    np.testing.assert_allclose(ref[REF_V], [0.0, 0.5, 0.0], atol=1e-12)
    # full forward for 10 more s: the leash (5 m north of the hold point) stops it, and v_d says so
    _fly(sim, fmu, lambda t: mav.manual_control_encode(1, 1000, 0, 500, 0, 0), 11.0)
    ref = pilot.GetOutputPort("reference").Eval(ctx)
    np.testing.assert_allclose(ref[REF_P], [1.0, 7.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(ref[REF_V], [0.0, 0.0, 0.0], atol=1e-12)
    # back south for 0.2 s, then the sticks fall silent: last input read at 11.18; fresh while age <= 0.51,
    # i.e. through the update at 11.68, whose command moves p_d until 11.70; then held
    _fly(sim, fmu, lambda t: mav.manual_control_encode(1, -1000, 0, 500, 0, 0) if t < 11.19 else None, 13.0)
    ref = pilot.GetOutputPort("reference").Eval(ctx)
    np.testing.assert_allclose(ref[REF_P], [1.0, 7.0 - 0.70, 3.0], atol=1e-9)
    np.testing.assert_array_equal(ref[REF_V], [0.0, 0.0, 0.0])
    age, fresh = pilot.GetOutputPort("pilot_status").Eval(ctx)
    assert fresh == 0.0 and age == pytest.approx(13.0 - 11.18)


def test_rc_channels_to_reference_and_refusals(pty_link):
    sim, pilot, ctx = _pilot_sim(pty_link.host, message="rc_channels")
    mav, fmu = pty_link.fmu.mav, pty_link.fmu

    def rc(t, ch=(1500, 2000, 1750, 1500), count=8):  # roll, pitch, throttle, yaw (µs)
        return mav.rc_channels_encode(round(t * 1000) + 5000, count, *ch, *([1500] * 14), 200)

    # pitch full forward, throttle 1750 (0.5 up: 0.4737 after the deadband, 0.237 m/s) for 1 s, facing east
    _fly(sim, fmu, rc, 1.0)
    ref = pilot.GetOutputPort("reference").Eval(ctx)
    up = 0.5 * (0.5 - 0.05) / 0.95
    np.testing.assert_allclose(ref[REF_P], [2.0, 2.0, 3.0 + up], atol=1e-12)
    # then the yaw stick full left (1000 µs) for 1 s: +45° (anticlockwise), the position held
    _fly(sim, fmu, lambda t: rc(t, ch=(1500, 1500, 1500, 1000)), 2.0)
    ref = pilot.GetOutputPort("reference").Eval(ctx)
    yaw = math.radians(45.0)
    np.testing.assert_allclose(ref[REF_Q], [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)], atol=1e-12)
    np.testing.assert_allclose(ref[REF_P], [2.0, 2.0, 3.0 + up], atol=1e-12)
    assert pilot.stats()["accepted"] == 100
    # a duplicate timestamp, no RC (chancount 0), an unused channel: none moves the sticks
    fmu.send(rc(1.98))
    fmu.send(rc(2.0, count=0))
    fmu.send(rc(2.0, ch=(1500, 65535, 1500, 1500)))
    fmu.send(mav.manual_control_encode(1, 1000, 0, 500, 0, 0))  # the other pilot message: ignored
    sim.AdvanceTo(2.02)
    st = pilot.stats()
    assert st["duplicate"] == 1 and st["rejected"] == {"BadPilotInputError": 2}
    assert st["ignored"] == {"MANUAL_CONTROL": 1}


def test_manual_control_invalid_axes_are_refused(pty_link):
    sim, pilot, ctx = _pilot_sim(pty_link.host)
    mav, fmu = pty_link.fmu.mav, pty_link.fmu
    fmu.send(mav.manual_control_encode(1, 32767, 0, 500, 0, 0))  # INT16_MAX: axis invalid
    fmu.send(mav.manual_control_encode(1, 0, 1001, 500, 0, 0))  # out of range
    fmu.send(mav.manual_control_encode(1, 0, 0, -5, 0, 0))  # unipolar throttle below 0
    sim.AdvanceTo(0.5)
    assert pilot.stats()["rejected"] == {"BadPilotInputError": 3} and pilot.stats()["accepted"] == 0
    np.testing.assert_array_equal(pilot.GetOutputPort("reference").Eval(ctx)[REF_P], [1.0, 2.0, 3.0])
    assert pilot.GetOutputPort("pilot_status").Eval(ctx)[1] == 0.0


def test_pilot_and_state_share_one_link(pty_link):
    """The sticks and the state arrive through the same serial link, each system sees its own messages."""
    b = DiagramBuilder()
    src = b.AddSystem(FmuStateSource(pty_link.host, ASM, FMU_P, period=0.01))
    pilot = b.AddSystem(PilotReferenceSource(pty_link.host, (0.0, 0.0, 1.0)))
    sim = Simulator(b.Build())
    mav = pty_link.fmu.mav
    pty_link.fmu.send(_odometry(mav, 3.0))
    pty_link.fmu.send(mav.manual_control_encode(1, 1000, 0, 500, 0, 0))
    sim.AdvanceTo(0.01)
    assert src.stats()["accepted"] == 1 and pilot.stats()["accepted"] == 1
    assert src.stats()["ignored"] == {} and pilot.stats()["ignored"] == {}
