"""Parameters over MAVLink: full list (count, every index once, paced), read by name and index, set with
validation and echo, read-only, unknown and NaN dropped, persistence across a restart, and the MAVFTP NAK
that sends MAVProxy and QGC to the PARAM protocol at once."""

from __future__ import annotations

import signal
import struct
from collections import Counter
from pathlib import Path

import pytest
from conftest import Gcs, Loop, SimProcess
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.params import PARAM_DEFS

REAL32 = mav.MAV_PARAM_TYPE_REAL32


def values(loop: Loop, since: float) -> list:
    return loop.msgs("PARAM_VALUE", since=since)


def test_param_list_every_index_once_paced(loop: Loop) -> None:
    t = loop.mark()
    loop.send(loop.gcs.param_request_list_encode(1, 1))
    loop.run(2.0)
    got = values(loop, t)
    n = len(PARAM_DEFS)
    assert len(got) == n
    assert {m.param_count for m in got} == {n}
    assert sorted(m.param_index for m in got) == list(range(n))
    assert {m.param_id for m in got} == {d.name for d in PARAM_DEFS}
    assert all(m.param_type == REAL32 for m in got)
    per_instant = Counter(ts for ts, m in loop.stamped("PARAM_VALUE", since=t))
    assert max(per_instant.values()) <= 8 and len(per_instant) >= n // 8        # paced, not one burst
    wpnav = next(m for m in got if m.param_id == "WPNAV_SPEED")
    assert wpnav.param_value == pytest.approx(loop.ap().params["WPNAV_SPEED"])


def test_param_read_by_name_and_index(loop: Loop) -> None:
    t = loop.mark()
    loop.send(loop.gcs.param_request_read_encode(1, 1, b"RTL_ALT", -1))
    loop.send(loop.gcs.param_request_read_encode(1, 1, b"", 3))
    loop.send(loop.gcs.param_request_read_encode(1, 1, b"SYSID_THISMAV", -1))       # ArduPilot 4.6 name
    loop.send(loop.gcs.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
    loop.send(loop.gcs.param_request_read_encode(1, 1, b"", 5000))
    loop.send(loop.gcs.param_request_read_encode(9, 1, b"RTL_ALT", -1))             # not for us
    loop.run(0.1)
    got = values(loop, t)
    assert [m.param_id for m in got] == ["RTL_ALT", PARAM_DEFS[3].name, "SYSID_THISMAV"]
    assert got[0].param_value == loop.ap().params["RTL_ALT"] and got[0].param_index == \
        [d.name for d in PARAM_DEFS].index("RTL_ALT")
    assert got[1].param_index == 3
    assert got[2].param_value == 1.0 and got[2].param_index == [d.name for d in PARAM_DEFS].index("MAV_SYSID")


def test_param_set_validated_and_echoed(loop: Loop) -> None:
    g = loop.gcs
    ap = loop.ap()

    def set_(name: bytes, value: float) -> list:
        t = loop.mark()
        loop.send(g.param_set_encode(1, 1, name, value, REAL32))
        loop.run(0.05)
        return values(loop, t)

    echo = set_(b"WPNAV_SPEED", 250.0)
    assert [(m.param_id, m.param_value, m.param_index) for m in echo] == [("WPNAV_SPEED", 250.0, 65535)]
    assert ap.params["WPNAV_SPEED"] == 250.0
    t = loop.mark()
    echo = set_(b"WPNAV_SPEED", 99999.0)                         # out of range: refused, old value echoed
    assert [m.param_value for m in echo] == [250.0]
    assert any("WPNAV_SPEED" in s and "out of range" in s for s in loop.texts(since=t))
    echo = set_(b"FRAME_CLASS", 2.0)                              # read-only
    assert [m.param_value for m in echo] == [1.0] and ap.params["FRAME_CLASS"] == 1.0
    assert set_(b"NOT_A_PARAM", 1.0) == []                        # unknown: dropped
    assert set_(b"RTL_ALT", float("nan")) == [] and ap.params["RTL_ALT"] != float("nan")
    echo = set_(b"DISARM_DELAY", 2.6)                             # integer parameter: rounded
    assert [m.param_value for m in echo] == [3.0]
    echo = set_(b"SYSID_MYGCS", 250.0)                            # alias, echoed under the name used
    assert [(m.param_id, m.param_value) for m in echo] == [("SYSID_MYGCS", 250.0)]
    assert ap.params["MAV_GCS_SYSID"] == 250.0
    t = loop.mark()
    loop.send(g.param_set_encode(2, 1, b"RTL_ALT", 500.0, REAL32))   # for vehicle 2
    loop.run(0.05)
    assert values(loop, t) == [] and ap.params["RTL_ALT"] != 500.0


def test_param_change_takes_effect(loop: Loop) -> None:
    loop.send(loop.gcs.param_set_encode(1, 1, b"WPNAV_SPEED", 40.0, REAL32))
    loop.takeoff(1.0)
    loop.send(loop.gcs.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x0DF8, 5, 0, -1,
                                                            0, 0, 0, 0, 0, 0, 0, 0))
    loop.run(4.0)
    speed = abs(loop.truth_vel()[1])
    assert speed == pytest.approx(0.4, abs=0.05)


FTP_OPEN_RO, FTP_LIST, FTP_TERMINATE, FTP_RESET = 4, 3, 1, 2


def ftp(loop: Loop, seq: int, opcode: int, path: bytes = b"") -> tuple[int, int, int, int, int, int]:
    payload = struct.pack("<HBBBBBBI", seq, 0, opcode, len(path), 0, 0, 0, 0) + path
    c = loop.cursor()
    loop.send(loop.gcs.file_transfer_protocol_encode(0, 1, 1, list(payload) + [0] * (251 - len(payload))))
    replies = loop.after(c, "FILE_TRANSFER_PROTOCOL")
    assert len(replies) == 1
    r = replies[0]
    assert (r.target_system, r.target_component) == (255, 190)
    body = bytes(r.payload)
    rseq, _session, op, size, req_op = struct.unpack_from("<HBBBB", body)
    return rseq, op, size, req_op, body[12], len(body)


def test_ftp_nak_file_not_found(loop: Loop) -> None:
    rseq, op, size, req_op, err, _ = ftp(loop, 7, FTP_OPEN_RO, b"@PARAM/param.pck?withdefaults=1")
    assert (rseq, op, size, req_op, err) == (8, 129, 1, FTP_OPEN_RO, 10)        # NAK, FileNotFound
    rseq, op, _size, req_op, err, _ = ftp(loop, 8, FTP_LIST, b"@SYS")
    assert (rseq, op, req_op, err) == (9, 129, FTP_LIST, 10)
    for opcode in (FTP_TERMINATE, FTP_RESET):
        rseq, op, size, req_op, _err, _ = ftp(loop, 20, opcode)
        assert (rseq, op, size, req_op) == (21, 128, 0, opcode)                   # ACK


def read_param(g: Gcs, name: str, timeout: float = 5.0) -> float | None:
    for _ in range(3):
        g.mav.param_request_read_send(1, 1, name.encode(), -1)
        m = g.wait("PARAM_VALUE", lambda m: m.param_id == name, timeout / 3)
        if m is not None:
            return m.param_value
    return None


def set_param(g: Gcs, name: str, value: float) -> float | None:
    g.mav.param_set_send(1, 1, name.encode(), value, REAL32)
    m = g.wait("PARAM_VALUE", lambda m: m.param_id == name, 3.0)
    return None if m is None else m.param_value


def test_params_persist_across_restarts(sim_process, gcs_factory, tmp_path: Path) -> None:
    pdir = tmp_path / "params"
    sim: SimProcess = sim_process(1, speedup=5, param_dir=pdir)
    g = gcs_factory(sim.udp())
    assert g.wait("HEARTBEAT", timeout=10)
    assert set_param(g, "WPNAV_SPEED", 321.0) == 321.0
    assert set_param(g, "FS_GCS_ENABLE", 1.0) == 1.0
    g.collect(1.5)                                       # saved within a second of the change...
    sim.stop(signal.SIGKILL)                             # ...so even a killed process keeps it
    g.close()
    assert "WPNAV_SPEED,321" in (pdir / "vehicle1.parm").read_text()

    sim2: SimProcess = sim_process(1, speedup=5, param_dir=pdir)
    g2 = gcs_factory(sim2.udp())
    assert g2.wait("HEARTBEAT", timeout=10)
    assert read_param(g2, "WPNAV_SPEED") == 321.0 and read_param(g2, "FS_GCS_ENABLE") == 1.0
    assert set_param(g2, "RTL_ALT", 777.0) == 777.0
    out = sim2.stop()                                    # SIGTERM: the clean shutdown saves too
    assert "stopped after" in out
    saved = (pdir / "vehicle1.parm").read_text()
    assert "RTL_ALT,777" in saved and "WPNAV_SPEED,321" in saved
