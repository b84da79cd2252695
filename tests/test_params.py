"""Tests of ava_drake.params (assembly loading, derived quantities, validation) and of
scenario loading/validation (ava_drake.scenarios). Every assertion is a number or an
exact fragment of an error message."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from ava_drake.params import AssemblyError, builtin_assemblies, load_assembly
from ava_drake.rotations import rotation_angle, rpy_to_rotmat
from ava_drake.scenarios import ScenarioError, builtin_scenarios, load_scenario

REPO = Path(__file__).parents[1]
CONFIGS = REPO / "configs" / "assemblies"
BUILTIN = REPO / "ava_drake" / "assemblies"
QUAD4 = CONFIGS / "quad4.yaml"
HEX6 = CONFIGS / "hex6.yaml"
PROTOTYPE_YAML = BUILTIN / "prototype.yaml"

SPECS = {"prototype": "prototype", "quad4": str(QUAD4), "hex6": str(HEX6)}

# An asymmetric placement: 5 joints at random positions, neither collinear nor coplanar.
_rng = np.random.default_rng(20240607)
ASYM5_POS = _rng.uniform(-0.8, 0.8, size=(5, 3))
ASYM5 = {
    "base": "prototype",
    "name": "asym5",
    "sub_aircraft": [{"position": p.tolist()} for p in ASYM5_POS],
}


def _parallel(r: np.ndarray) -> np.ndarray:
    """Inertia of a unit point mass at r about the origin."""
    r = np.asarray(r, dtype=float)
    return float(r @ r) * np.eye(3) - np.outer(r, r)


def _raw_positions_and_masses(path: Path) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Read an assembly YAML directly (one level of ``base: prototype``), independent of params.py."""
    data = yaml.safe_load(path.read_text())
    proto = yaml.safe_load(PROTOTYPE_YAML.read_text())
    default_mass = data.get("sub_aircraft_defaults", {}).get("mass", proto["sub_aircraft_defaults"]["mass"])
    subs = data["sub_aircraft"]
    h = np.array([s["position"] for s in subs], dtype=float)
    m = np.array([s.get("mass", default_mass) for s in subs], dtype=float)
    payload = data["payload"]
    I0 = np.array(payload["inertia"], dtype=float)
    if I0.shape == (3,):
        I0 = np.diag(I0)
    return h, m, float(payload["mass"]), I0


def _independent_M_t(m0: float, M0: np.ndarray, h: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(h_c, M_t): payload inertia shifted to the AVA COM plus point masses m_i at h_i."""
    m_t = m0 + m.sum()
    h_c = (m[:, None] * h).sum(axis=0) / m_t  # payload COM is the origin of F2
    M = M0 + m0 * _parallel(-h_c)
    for hi, mi in zip(h, m, strict=True):
        M = M + mi * _parallel(hi - h_c)
    return h_c, M


@pytest.fixture(scope="module")
def proto():
    return load_assembly("prototype")


@pytest.fixture(scope="module")
def proto_raw() -> dict:
    return yaml.safe_load(PROTOTYPE_YAML.read_text())


# --------------------------------------------------------------------------- the prototype


def test_prototype_table1(proto):
    assert proto.n == 3
    assert proto.m_t == pytest.approx(6.24, abs=1e-12)
    assert proto.payload_mass == 1.50
    assert [s.mass for s in proto.subs] == [1.58, 1.58, 1.58]
    assert [math.degrees(s.cone_half_angle) for s in proto.subs] == pytest.approx([55.0] * 3, abs=1e-12)
    np.testing.assert_allclose(proto.h_c, np.zeros(3), rtol=0, atol=1e-12)
    assert builtin_assemblies() == ["prototype"]


@pytest.mark.parametrize("key", ["prototype", "quad4", "hex6"])
def test_M_t_matches_independent_computation(key):
    asm = load_assembly(SPECS[key])
    path = PROTOTYPE_YAML if key == "prototype" else Path(SPECS[key])
    h, m, m0, I0 = _raw_positions_and_masses(path)
    # the loader read what the file says
    np.testing.assert_array_equal(asm.h_P, h)
    np.testing.assert_array_equal([s.mass for s in asm.subs], m)
    assert asm.payload_mass == m0
    np.testing.assert_array_equal(asm.payload_inertia, I0)
    h_c, M_t = _independent_M_t(m0, I0, h, m)
    assert asm.m_t == pytest.approx(m0 + m.sum(), abs=1e-12)
    np.testing.assert_allclose(asm.h_c, h_c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(asm.M_t, M_t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(asm.M_t @ asm.M_t_inv, np.eye(3), rtol=0, atol=1e-10)


def test_hex6_and_quad4_numbers():
    hex6 = load_assembly(str(HEX6))
    assert hex6.n == 6
    assert hex6.m_t == pytest.approx(3.0 + 5 * 1.58 + 1.70, abs=1e-12)
    assert [s.node_id for s in hex6.subs] == [11, 12, 13, 14, 15, 16]
    quad4 = load_assembly(str(QUAD4))
    assert quad4.n == 4
    assert quad4.m_t == pytest.approx(2.0 + 4 * 1.58, abs=1e-12)
    # only q4 sits 5 cm up: h_c,z = 1.58 * 0.05 / m_t
    assert quad4.h_c[2] == pytest.approx(1.58 * 0.05 / quad4.m_t, abs=1e-12)


# --------------------------------------------------------------------------- allocation


def _allocation_cases():
    return [
        ("prototype", "prototype", 3),
        ("quad4", str(QUAD4), 4),
        ("hex6", str(HEX6), 6),
        ("asym5", ASYM5, 5),
    ]


@pytest.mark.parametrize(("label", "spec", "n"), _allocation_cases(), ids=[c[0] for c in _allocation_cases()])
def test_allocation_right_inverse_and_min_norm(label, spec, n):
    asm = load_assembly(copy.deepcopy(spec) if isinstance(spec, dict) else spec)
    assert asm.n == n
    assert asm.N.shape == (6, 3 * n)
    assert asm.N_pinv.shape == (3 * n, 6)
    assert np.linalg.matrix_rank(asm.N) == 6
    rng = np.random.default_rng(n)
    for _ in range(20):
        u = rng.normal(size=6) * np.array([30.0, 30.0, 30.0, 5.0, 5.0, 5.0])
        f = asm.N_pinv @ u
        np.testing.assert_allclose(asm.N @ f, u, rtol=0, atol=1e-10)
        f_lstsq = np.linalg.lstsq(asm.N, u, rcond=None)[0]
        np.testing.assert_allclose(f, f_lstsq, rtol=0, atol=1e-10)
        # minimum norm: any other solution f + z (z in the null space of N) is longer
        z = rng.normal(size=3 * n)
        z = z - asm.N_pinv @ (asm.N @ z)
        np.testing.assert_allclose(asm.N @ z, np.zeros(6), rtol=0, atol=1e-10)
        assert abs(float(f @ z)) < 1e-9
        assert np.linalg.norm(f + z) >= np.linalg.norm(f) - 1e-12


@pytest.mark.parametrize(("label", "spec", "n"), _allocation_cases(), ids=[c[0] for c in _allocation_cases()])
def test_N_is_built_from_l_i(label, spec, n):
    asm = load_assembly(copy.deepcopy(spec) if isinstance(spec, dict) else spec)
    l_P = asm.h_P - asm.h_c
    np.testing.assert_allclose(asm.l_P, l_P, rtol=0, atol=1e-15)
    # force rows: the identity per sub-aircraft; torque rows: l_i x (.)
    for i in range(n):
        np.testing.assert_array_equal(asm.N[0:3, 3 * i : 3 * i + 3], np.eye(3))
        for j in range(3):
            e = np.zeros(3)
            e[j] = 1.0
            np.testing.assert_allclose(asm.N[3:6, 3 * i + j], np.cross(l_P[i], e), rtol=0, atol=1e-15)
    # the wrench of forces f_i: [sum f_i, sum l_i x f_i]
    f = np.random.default_rng(1).normal(size=(n, 3))
    w = asm.N @ f.reshape(-1)
    np.testing.assert_allclose(w[0:3], f.sum(axis=0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(w[3:6], np.cross(l_P, f).sum(axis=0), rtol=0, atol=1e-12)


def test_dict_with_base_inherits_prototype():
    asm = load_assembly(copy.deepcopy(ASYM5))
    assert asm.name == "asym5"
    assert asm.source == "<dict>"
    np.testing.assert_array_equal(asm.h_P, ASYM5_POS)
    assert [s.mass for s in asm.subs] == [1.58] * 5  # from prototype's sub_aircraft_defaults
    assert [s.node_id for s in asm.subs] == [1, 2, 3, 4, 5]
    assert [s.name for s in asm.subs] == ["sub1", "sub2", "sub3", "sub4", "sub5"]
    assert asm.payload_mass == 1.50
    assert asm.m_t == pytest.approx(1.50 + 5 * 1.58, abs=1e-12)
    # the 5 joints are not coplanar
    d = ASYM5_POS[1:] - ASYM5_POS[0]
    assert np.linalg.matrix_rank(d) == 3


# --------------------------------------------------------------------------- with_added_mass


def test_with_added_mass_at_centre(proto):
    heavy = proto.with_added_mass(2.5)
    assert heavy.m_t - proto.m_t == pytest.approx(2.5, abs=1e-12)
    assert heavy.payload_mass == pytest.approx(4.0, abs=1e-12)
    np.testing.assert_allclose(heavy.h_c, proto.h_c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(heavy.h_P, proto.h_P, rtol=0, atol=1e-15)
    assert heavy.name == "prototype+2.5kg"


def test_with_added_mass_at_offset_moves_com(proto):
    m, r = 1.2, np.array([0.3, -0.2, 0.1])
    I_e = np.diag([0.01, 0.02, 0.015])
    heavy = proto.with_added_mass(m, r, I_e)
    assert heavy.m_t - proto.m_t == pytest.approx(m, abs=1e-12)
    # in the old F2 (origin: old payload COM): the new AVA COM and the new payload COM
    com_old_frame = (proto.m_t * proto.h_c + m * r) / (proto.m_t + m)
    c = m * r / (proto.payload_mass + m)
    np.testing.assert_allclose(heavy.h_P, proto.h_P - c, rtol=0, atol=1e-15)
    np.testing.assert_allclose(heavy.h_c + c, com_old_frame, rtol=0, atol=1e-12)
    np.testing.assert_allclose(heavy.l_P, proto.h_P - com_old_frame, rtol=0, atol=1e-12)
    # inertia about the new AVA COM, computed from scratch in the old frame
    M = proto.payload_inertia + proto.payload_mass * _parallel(-com_old_frame)
    M = M + I_e + m * _parallel(r - com_old_frame)
    for s in proto.subs:
        M = M + s.mass * _parallel(s.h_P - com_old_frame)
    np.testing.assert_allclose(heavy.M_t, M, rtol=0, atol=1e-12)


def test_with_added_mass_negative(proto):
    with pytest.raises(AssemblyError, match=r"added mass -1\.0 kg must be a finite number >= 0"):
        proto.with_added_mass(-1.0)
    with pytest.raises(AssemblyError, match=r"added mass nan kg must be a finite number >= 0"):
        proto.with_added_mass(float("nan"))


# --------------------------------------------------------------------------- bad assemblies


def _proto_dict(proto_raw: dict) -> dict:
    return copy.deepcopy(proto_raw)


def _raises(spec, *fragments: str, error: type[Exception] = AssemblyError) -> str:
    with pytest.raises(error) as ei:
        if error is ScenarioError:
            load_scenario(spec)
        else:
            load_assembly(spec)
    msg = str(ei.value)
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"
    assert "\n" not in msg
    return msg


def test_rank_deficient_collinear(proto_raw):
    d = _proto_dict(proto_raw)
    d["sub_aircraft"] = [{"position": [x, 0.0, 0.0]} for x in (0.5, 0.0, -0.5)]
    _raises(d, "<dict>: field 'sub_aircraft[*].position' gives rank(N) = 5 < 6 with n = 3", "not collinear")


def test_rank_deficient_collinear_file(tmp_path):
    p = tmp_path / "line.yaml"
    p.write_text(
        "base: prototype\nsub_aircraft:\n"
        "  - {position: [0.0, 0.5, 0.0]}\n  - {position: [0.0, 0.0, 0.0]}\n  - {position: [0.0, -0.5, 0.0]}\n"
    )
    _raises(str(p), f"{p}: field 'sub_aircraft[*].position' gives rank(N) = 5 < 6 with n = 3")


def test_rank_deficient_two_subs():
    d = {"base": "prototype", "sub_aircraft": [{"position": [0.5, 0.0, 0.0]}, {"position": [-0.5, 0.0, 0.0]}]}
    _raises(d, "field 'sub_aircraft[*].position' gives rank(N) = 5 < 6 with n = 2", "at least 3 sub-aircraft")


@pytest.mark.parametrize(("mass", "shown"), [(0, "0.0"), (-1, "-1.0")])
def test_payload_mass_not_positive(mass, shown):
    d = {"base": "prototype", "payload": {"mass": mass}}
    _raises(d, f"<dict>: field 'payload.mass' = {shown}: must be > 0 (kg)")


def test_payload_mass_not_positive_file(tmp_path):
    p = tmp_path / "m0.yaml"
    p.write_text("base: prototype\npayload:\n  mass: 0\n")
    _raises(str(p), f"{p}: field 'payload.mass' = 0.0: must be > 0 (kg)")


def test_sub_mass_negative(proto_raw):
    d = _proto_dict(proto_raw)
    d["sub_aircraft"][1]["mass"] = -1.58
    _raises(d, "field 'sub_aircraft[1].mass' = -1.58: must be > 0 (kg)")


def test_inertia_not_symmetric():
    d = {"base": "prototype", "payload": {"inertia": [[0.1, 0.01, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.2]]}}
    _raises(d, "field 'payload.inertia' = [[0.1, 0.01, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.2]]", "must be symmetric")


def test_inertia_not_positive_definite(tmp_path):
    d = {"base": "prototype", "payload": {"inertia": [1, 1, -1]}}
    _raises(d, "field 'payload.inertia' = [1, 1, -1]: an inertia must be positive definite", "[-1.0, 1.0, 1.0]")
    p = tmp_path / "npd.yaml"
    p.write_text("base: prototype\nsub_aircraft_defaults:\n  inertia: [0.017, 0.0, 0.030]\n")
    _raises(str(p), "field 'sub_aircraft[0].inertia' = [0.017, 0.0, 0.03]: an inertia must be positive definite")


def test_inertia_triangle_inequality():
    d = {"base": "prototype", "payload": {"inertia": [1.0, 1.0, 3.0]}}
    _raises(d, "field 'payload.inertia' = [1.0, 1.0, 3.0]", "violate the triangle inequality")


@pytest.mark.parametrize(("token", "shown"), [(".nan", "[nan, 0.0, 0.0]"), (".inf", "[inf, 0.0, 0.0]")])
def test_nan_inf_position_yaml(tmp_path, token, shown):
    p = tmp_path / "nonfinite.yaml"
    p.write_text(
        "base: prototype\nsub_aircraft:\n"
        f"  - {{position: [{token}, 0.0, 0.0]}}\n"
        "  - {position: [-0.2, 0.4, 0.0]}\n"
        "  - {position: [-0.2, -0.4, 0.0]}\n"
    )
    _raises(str(p), f"{p}: field 'sub_aircraft[0].position' = {shown}: must be finite (NaN and inf are not allowed)")


def test_nan_inf_position_dict(proto_raw):
    d = _proto_dict(proto_raw)
    d["sub_aircraft"][2]["position"] = [0.1, float("-inf"), 0.0]
    _raises(d, "field 'sub_aircraft[2].position' = [0.1, -inf, 0.0]: must be finite")
    d = {"base": "prototype", "payload": {"mass": float("nan")}}
    _raises(d, "field 'payload.mass' = nan: must be finite")


def test_unknown_key_top_level(tmp_path):
    _raises({"base": "prototype", "colour": "red"}, "<dict>: unknown key 'colour'", "payload, sub_aircraft")
    p = tmp_path / "top.yaml"
    p.write_text("base: prototype\nmass_total: 6.24\n")
    _raises(str(p), f"{p}: unknown key 'mass_total'; the keys allowed here are: attitude_controller")


def test_unknown_key_in_payload():
    _raises(
        {"base": "prototype", "payload": {"mas": 1.5}},
        "<dict>: unknown key 'payload.mas'; the keys allowed here are: fmu_position, inertia, landing_gear, mass",
    )


def test_unknown_key_in_sub_aircraft_entry(proto_raw):
    d = _proto_dict(proto_raw)
    d["sub_aircraft"][2]["thrust_maximum"] = 30.0
    _raises(d, "unknown key 'sub_aircraft[2].thrust_maximum'", "thrust_max, thrust_min")


def test_wrong_shape_position(proto_raw):
    d = _proto_dict(proto_raw)
    d["sub_aircraft"][0]["position"] = [0.45, 0.0]
    _raises(d, "field 'sub_aircraft[0].position' = [0.45, 0.0]: must have shape (3,)", "got shape (2,)")


def test_wrong_shape_inertia(tmp_path):
    p = tmp_path / "i2.yaml"
    p.write_text("base: prototype\npayload:\n  inertia: [[0.1, 0.0], [0.0, 0.1]]\n")
    _raises(str(p), "field 'payload.inertia' = [[0.1, 0.0], [0.0, 0.1]]", "got shape (2, 2)")


@pytest.mark.parametrize("tmax", [1.0, 0.5])
def test_thrust_max_not_above_min(proto_raw, tmax):
    d = _proto_dict(proto_raw)
    d["sub_aircraft"][0]["thrust_max"] = tmax
    _raises(d, f"field 'sub_aircraft[0].thrust_max' = {tmax}: must exceed thrust_min = 1.0 N")


def test_duplicate_node_id(proto_raw, tmp_path):
    d = _proto_dict(proto_raw)
    d["sub_aircraft"][2]["node_id"] = 1
    _raises(d, "field 'sub_aircraft[*].node_id' = [1, 2, 1]: node IDs must be unique")
    p = tmp_path / "dup.yaml"
    p.write_text(
        "base: prototype\nsub_aircraft:\n"
        "  - {node_id: 7, position: [0.45, 0.0, 0.0]}\n"
        "  - {node_id: 7, position: [-0.2, 0.4, 0.0]}\n"
        "  - {node_id: 8, position: [-0.2, -0.4, 0.0]}\n"
    )
    _raises(str(p), "field 'sub_aircraft[*].node_id' = [7, 7, 8]: node IDs must be unique")


def test_unknown_builtin_lists_builtins():
    msg = _raises("no-such-assembly", "unknown assembly 'no-such-assembly'", "one of the built-ins: prototype")
    assert msg.endswith(", ".join(builtin_assemblies()))


def test_yaml_syntax_error_reports_line(tmp_path):
    p = tmp_path / "syntax.yaml"
    p.write_text("base: prototype\nname: broken\npayload:\n  mass: 1.5\n   inertia: [0.1, 0.1, 0.2]\n")
    _raises(str(p), f"assembly file '{p}' is not valid YAML at line 5, column 11")


def test_missing_file(tmp_path):
    p = tmp_path / "missing.yaml"
    _raises(str(p), f"assembly file '{p}' does not exist")
    _raises(p, f"assembly file '{p}' does not exist")


def test_missing_payload_and_bad_node_id(proto_raw):
    d = _proto_dict(proto_raw)
    del d["payload"]
    _raises(d, "<dict>: field 'payload' is missing")
    d = _proto_dict(proto_raw)
    d["sub_aircraft"][0]["node_id"] = 0
    _raises(d, "field 'sub_aircraft[0].node_id' = 0: must be an integer node ID from 1 to 127")


# --------------------------------------------------------------------------- scenarios


@pytest.mark.parametrize("name", builtin_scenarios())
def test_builtin_scenarios_load(name):
    s = load_scenario(name)
    assert s.name == name
    assert s.duration > 0
    assert s.source == name


def test_builtin_scenario_list():
    assert builtin_scenarios() == [
        "aggressive-6d",
        "flight-hover",
        "flight-independent-6d",
        "hover",
        "hover-uncertain",
        "hover-uncertain-reverse",
        "hover-wind",
        "independent-6d",
        "independent-6d-payload",
        "large-attitude-error",
        "large-attitude-error-roll",
        "sub-failure",
    ]


def test_large_attitude_error_numbers():
    s = load_scenario("large-attitude-error")
    ref = s.trajectory
    yaw_ref = 0.0  # the reference attitude centre is [0, 0, 0]
    assert math.degrees(s.initial_rpy[2]) - yaw_ref == pytest.approx(179.0, abs=1e-9)
    assert math.degrees(rotation_angle(ref.rotation(0.0).T @ rpy_to_rotmat(s.initial_rpy))) == pytest.approx(
        179.0, abs=1e-6
    )
    e_p = float(np.linalg.norm(s.initial_position - ref.position(0.0)))
    assert 0.9 < e_p < 1.1
    assert e_p == pytest.approx(math.sqrt(0.98), abs=1e-12)


def test_independent_6d_payload_added_mass(proto):
    s = load_scenario("independent-6d-payload")
    assert s.added_mass == 2.5
    np.testing.assert_array_equal(s.added_mass_offset, np.zeros(3))
    np.testing.assert_array_equal(s.added_inertia, np.diag([0.01, 0.01, 0.01]))
    assert s.plant_assembly(proto).m_t == pytest.approx(6.24 + 2.5, abs=1e-12)
    assert s.duration == 40.0  # inherited from independent-6d


def test_scenario_negative_duration(tmp_path):
    _raises({"base": "hover", "duration": -1}, "<dict>: field 'duration' = -1.0: must be > 0 (s)", error=ScenarioError)
    p = tmp_path / "neg.yaml"
    p.write_text("base: hover\nduration: -2.5\n")
    _raises(str(p), f"{p}: field 'duration' = -2.5: must be > 0 (s)", error=ScenarioError)
    with pytest.raises(ScenarioError, match=r"duration = -1\.0: must be a finite number of seconds > 0"):
        load_scenario("hover").with_duration(-1.0)


def test_scenario_amplitude_without_period():
    d = {"base": "hover", "reference": {"position": {"center": [0, 0, 1], "amplitude": [1.0, 0, 0]}}}
    _raises(
        d,
        "field 'reference.position.period' = [0.0, 0.0, 0.0]",
        "an axis with a non-zero amplitude needs a period > 0 s",
        error=ScenarioError,
    )


def test_scenario_unknown_key(tmp_path):
    _raises({"base": "hover", "wind": 3.0}, "<dict>: unknown key 'wind'", "disturbance", error=ScenarioError)
    p = tmp_path / "unk.yaml"
    p.write_text("base: hover\ninitial:\n  pos: [0.0, 0.0, 0.0]\n")
    _raises(
        str(p),
        f"{p}: unknown key 'initial.pos'; the keys allowed here are: angular_velocity, position, rpy_deg, velocity",
        error=ScenarioError,
    )


def test_scenario_period_division_by_zero(tmp_path):
    _raises(
        {"base": "hover-wind", "noise": {"period": "1/0"}},
        "<dict>: field 'noise.period' = '1/0'",
        "the fraction's denominator is zero",
        error=ScenarioError,
    )
    p = tmp_path / "p.yaml"
    p.write_text("base: hover-wind\nnoise:\n  period: 1/0\n")
    _raises(str(p), f"{p}: field 'noise.period' = '1/0'", error=ScenarioError)


def test_scenario_unknown_builtin_and_missing_file(tmp_path):
    _raises(
        "no-such-scenario", "unknown scenario 'no-such-scenario'", ", ".join(builtin_scenarios()), error=ScenarioError
    )
    p = tmp_path / "nope.yaml"
    _raises(str(p), f"scenario file '{p}' does not exist", error=ScenarioError)


def test_duplicate_yaml_key_is_an_error_not_the_last_value(tmp_path):
    p = tmp_path / "dup.yaml"
    p.write_text("base: prototype\npayload:\n  mass: 1.5\n  mass: 2.5\n")
    _raises(str(p), f"assembly file '{p}' is not valid YAML at line 4, column 3", "key 'mass' is given twice")
