"""The ``ava can dbc`` and ``ava can sil --log`` commands, end to end through ``ava_app.cli.main``."""

from __future__ import annotations

import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import cantools
import numpy as np
import pytest
from conftest import ASSEMBLIES, cached_run
from pydrake.math import RotationMatrix

from ava_app.cli import main
from ava_drake.params import load_assembly
from diagrams import load_log
from hardware_interface.bridge import CanBridge
from hardware_interface.codec import Codec

PERIOD = 1.0 / 256.0  # s, the SIL's setpoint and telemetry period


def test_can_dbc_for_quad4_decodes_node_4s_setpoint_with_cantools(tmp_path, capsys):
    """quad4 has nodes 1..4; node 4 exists in no other DBC of the repository's tests. A real ATT_SETPOINT frame for
    it (the codec's) decodes with cantools from the written file alone, by frame ID:

    - ID: priority 2 << 24 | type 20642 << 8 | node 4 = 0x0250A204, named ATT_SETPOINT_N4;
    - attitude: FLU body yawed 30 deg from East (ENU) faces 60 deg from North, so NED yaw = pi/2 - pi/6 = pi/3 =
      1.0472 rad to the wire's 1e-4 rad; roll = pitch = 0;
    - thrust 10 N of node 4's thrust_max, normalised, to the 12-bit quantum 1/4095; counter 9 as sent.
    """
    out = tmp_path / "sub" / "quad4.dbc"
    asm_path = str(ASSEMBLIES / "quad4.yaml")
    assert main(["can", "dbc", "--assembly", asm_path, "--out", str(out)]) == 0
    assert f"{out}: Swarmlink for 'quad4', nodes [1, 2, 3, 4]" in capsys.readouterr().out
    db = cantools.database.load_file(str(out))
    # 5 messages per node and the central's heartbeat
    assert len(db.messages) == 4 * 5 + 1
    asm = load_assembly(asm_path)
    tmax = next(s.thrust_max for s in asm.subs if s.node_id == 4)
    R = RotationMatrix.MakeZRotation(math.radians(30.0)).matrix()  # (pydrake, not the codec's rotations)
    frame = Codec(asm).encode_setpoint(4, R, 10.0, 9)
    assert frame.arbitration_id == 0x0250A204
    m = db.get_message_by_frame_id(0x0250A204)
    assert m.name == "ATT_SETPOINT_N4" and m.senders == ["CENTRAL"]
    v = m.decode(bytes(frame.data), decode_choices=False)
    assert v["roll"] == pytest.approx(0.0, abs=0.5e-4) and v["pitch"] == pytest.approx(0.0, abs=0.5e-4)
    assert v["yaw"] == pytest.approx(math.pi / 3, abs=0.5e-4)
    assert v["thrust"] == pytest.approx(10.0 / tmax, abs=0.5 / 4095 + 1e-12)
    assert v["counter"] == 9
    # and node 5 has no frame in it
    with pytest.raises(KeyError):
        db.get_message_by_frame_id(0x0250A205)


def test_can_dbc_refuses_an_out_that_is_not_a_dbc(tmp_path, capsys):
    assert main(["can", "dbc", "--out", str(tmp_path / "x.txt")]) == 2
    assert "--out" in capsys.readouterr().err and not (tmp_path / "x.txt").exists()


@pytest.fixture(scope="module")
def sil_log(tmp_path_factory) -> tuple[int, str, dict, Path, list[tuple[int, bytes]]]:
    """``ava can sil --duration 1 --log OUT.npz --can-log OUT.log`` on the prototype's hover (about 4 s of wall
    time), with a spy on ``CanBridge._send`` (it records, changes nothing): every frame the bridge counted as
    sent, as (ID, data), in order."""
    import contextlib
    import io

    folder = tmp_path_factory.mktemp("sil")
    out, can_log = folder / "run.npz", folder / "run.log"
    sent: list[tuple[int, bytes]] = []
    original = CanBridge._send

    def spy(self, msg) -> None:
        before = self.sent
        original(self, msg)
        if self.sent > before:
            sent.append((msg.arbitration_id, bytes(msg.data)))

    buf = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(buf):
        mp.setattr(CanBridge, "_send", spy)
        code = main(["can", "sil", "--duration", "1", "--log", str(out), "--can-log", str(can_log)])
    return code, buf.getvalue(), load_log(out), can_log, sent


@pytest.mark.slow
def test_can_sil_writes_a_log_whose_numbers_add_up(sil_log):
    """1 s of hover over the virtual bus, no faults.

    Frames: the bridge sends one setpoint per node each period (updates at k/256, k = 0..255) and the central
    heartbeat at 0 and 1 s: 3 x 256 + 2 = 770, none failing. Each node drains its setpoints at k/256 + 1/512: 256
    each, and its first one switches it to OFFBOARD at 1/512 s = 0.001953 s. The central receives, from each
    node, ATT and RATE at k/256 for k = 0..256 (the publish at the final time is dispatched) and a heartbeat at 0
    and 1 s, and one more at once when its mode changes to OFFBOARD: 3 x (2 x 257 + 3) = 1551, every one: the
    bridge drains the bus when it closes (before, the Notifier could stop with the frames of the last one or two
    instants unread, measured 1540 under load).
    """
    code, stdout, log, _, _ = sil_log
    assert code == 0
    assert "prototype / hover / tlc over CAN: completed 1.00 s" in stdout
    meta = log.meta
    assert meta["status"] == "COMPLETE" and meta["plant"] == "can"
    b = meta["can"]["bridge"]
    assert (b["sent"], b["send_errors"], b["send_retries_failed"]) == (770, 0, 0)
    assert b["rejected"] == {} and b["encode_rejects"] == {} and b["link_losses"] == 0
    assert b["restarts"] == {"1": 0, "2": 0, "3": 0}
    assert b["received"] == 1551, b["received"]
    nodes = meta["can"]["nodes"]
    assert [nd["node_id"] for nd in nodes] == [1, 2, 3]
    for nd in nodes:
        assert nd["received"] == 256 and nd["rejected"] == {}
        assert nd["modes"] == [[round(0.5 * PERIOD, 6), "OFFBOARD"]]
    assert meta["can"]["faults"] == {}  # no injector without --fault


@pytest.mark.slow
def test_can_sil_log_tracks_like_the_pure_simulation(sil_log):
    """The arrays: 512 samples at 1/512 s over [0, 1); three sub-aircraft. The error starts at the scenario's
    initial offset (0.2, -0.1, -0.1) m, |e| = sqrt(0.06) = 0.24495 m, and the summary's max and RMS are those of
    the logged arrays. Over the bus the loop tracks as the pure simulation does: measured pos RMS 0.18799 m vs
    0.18791 m (0.04 %), attitude RMS 6.532 vs 6.518 deg (0.2 %); a lost or late setpoint would show here."""
    _, _, log, _, _ = sil_log
    t = log["t"]
    assert len(t) == 512 and t[0] == 0.0 and np.allclose(np.diff(t), 1.0 / 512)
    assert log["R_sub"].shape[1] == 3 and log["thrust"].shape == (512, 3)
    e_p = np.linalg.norm(log["p0"] - log["p0_ref"], axis=1)
    assert e_p[0] == pytest.approx(math.sqrt(0.06), abs=1e-9)
    s = log.meta["summary"]
    assert s["pos_max_m"] == pytest.approx(e_p.max(), rel=1e-12)
    assert s["pos_rms_m"] == pytest.approx(np.sqrt(np.mean(e_p**2)), rel=1e-12)
    pure = cached_run("prototype", "hover", 1.0).summary
    assert s["pos_rms_m"] == pytest.approx(pure["pos_rms_m"], rel=0.02)
    assert s["att_rms_deg"] == pytest.approx(pure["att_rms_deg"], rel=0.02)
    assert s["pos_final_m"] < 0.5 * e_p[0]  # it converges: measured 0.067 m after 1 s


@pytest.mark.slow
def test_can_sil_can_log_is_read_by_cantools_decode_and_holds_every_frame_the_bridge_sent(sil_log, tmp_path):
    """The same run's ``--can-log run.log`` (candump's format), through ``python -m cantools decode`` with the DBC
    ``ava can dbc`` writes: all 2321 lines decoded, none unknown. The 770 frames the bridge counted as sent are
    the log's 770 marked sent (``T``), the same IDs and bytes in the same order: 768 ATT_SETPOINTs (256 per node)
    and the central's 2 heartbeats. The other 1551 are the nodes' (marked ``R``): per node 257 ATT_TELEM, 257
    RATE_TELEM and 3 heartbeats (at 0 and 1 s, and at once on entering OFFBOARD), the 1551 the bridge reports
    received."""
    code, stdout, log, can_log, sent = sil_log
    assert code == 0
    assert f"CAN log: {can_log} (2321 frames: 770 sent by the central, 1551 received)" in stdout
    assert log.meta["can"]["can_log"] == {"path": str(can_log), "frames": 2321, "sent": 770, "received": 1551}
    dbc = tmp_path / "prototype.dbc"
    assert main(["can", "dbc", "--out", str(dbc)]) == 0
    with can_log.open() as f:
        r = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)], stdin=f,
                           capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 2321 and all(" :: " in ln and "Unknown frame id" not in ln for ln in lines)
    names = Counter(ln.split(" :: ")[1].split("(")[0] for ln in lines)
    want = {"HEARTBEAT_CENTRAL": 2}
    for n in (1, 2, 3):
        want |= {f"ATT_SETPOINT_N{n}": 256, f"ATT_TELEM_N{n}": 257, f"RATE_TELEM_N{n}": 257, f"HEARTBEAT_N{n}": 3}
    assert dict(names) == want
    # every frame the bridge reports as sent is in the log, in order; the log's sent frames are exactly those
    frames = [ln.split(" :: ")[0].split() for ln in lines]  # (timestamp) channel ID#DATA T|R
    logged_sent = [(int(f[2].split("#")[0], 16), bytes.fromhex(f[2].split("#")[1])) for f in frames if f[3] == "T"]
    assert len(sent) == 770 and logged_sent == sent
    assert sum(f[3] == "R" for f in frames) == 1551 == log.meta["can"]["bridge"]["received"]
