"""`swarm sim` as a command: the vehicle table, --sysid-base and --params, --duration, clean shutdown on
SIGINT/SIGTERM (parameters saved), one-line errors for bad options; and the scalar telemetry conversions
checked against the frames module."""

from __future__ import annotations

import math
import signal
import socket
from pathlib import Path

import numpy as np
import pytest
from conftest import Gcs, SimProcess
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.mavlink.telemetry import global_of_enu, quat_wxyz_of, rpy_ned_of
from frames import euler_to_quat, local_enu_to_global, quat_enu_flu_to_ned_frd, quat_to_euler
from swarm_cli.main import main


def swarm(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str, str]:
    """`swarm sim ARGS` in this process (the imports are paid once); signal handlers restored afterwards."""
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        code = main(["sim", *args])
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
    out = capsys.readouterr()
    return code, out.out, out.err


def udp_listeners(n: int, stride: int = 10) -> list[socket.socket]:
    """UDP sockets bound (not probed) at base + stride i: the kernel picks base, a collision above it means
    another base is tried, so the push layout is checked on ports this test holds."""
    for _ in range(50):
        held: list[socket.socket] = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                held.append(s)
                s.bind(("127.0.0.1", held[0].getsockname()[1] + stride * i if i else 0))
            return held
        except OSError:
            for s in held:
                s.close()
    raise RuntimeError(f"no {n} UDP ports {stride} apart could be bound")


def test_table_sysid_base_params_file_and_sigint(sim_process, gcs_factory, tmp_path: Path) -> None:
    parm = tmp_path / "fleet.parm"
    parm.write_text("# every vehicle\nRTL_ALT,700\nWPNAV_SPEED 222\n")
    pdir = tmp_path / "state"
    listeners = udp_listeners(2)
    base = listeners[0].getsockname()[1]
    try:
        sim: SimProcess = sim_process(2, speedup=5, param_dir=pdir, udp_base=base,
                                      extra=["--sysid-base", "11", "--params", str(parm)])
        rows = [ln.split() for ln in sim.lines if ln[:1].isdigit()]
        assert [r[0] for r in rows] == ["11", "12"]
        assert rows[0][1] == f"127.0.0.1:{base}" and rows[1][1] == f"127.0.0.1:{base + 10}"
        assert rows[1][3] == f"127.0.0.1:{sim.ports[1]['tcp']}" and sim.ports[1]["sysid"] == 12
        for sysid, sock in zip((11, 12), listeners, strict=True):      # vehicle i pushes to base + 10 i
            sock.settimeout(10)
            parser = mav.MAVLink(None)
            got = parser.parse_buffer(sock.recv(65535)) or []
            assert got and got[0].get_srcSystem() == sysid
    finally:
        for sock in listeners:
            sock.close()
    g: Gcs = gcs_factory(sim.udp(1), target=12)
    hb = g.wait("HEARTBEAT", timeout=10)
    assert hb is not None and hb.get_srcSystem() == 12
    g.mav.param_request_read_send(12, 1, b"RTL_ALT", -1)
    assert g.wait("PARAM_VALUE", lambda m: m.param_id == "RTL_ALT", 5).param_value == 700
    out = sim.stop(signal.SIGINT)                                         # Ctrl-C
    assert sim.proc.returncode == 0 and "stopped after" in out and "Traceback" not in out
    saved = (pdir / "vehicle12.parm").read_text()
    assert "MAV_SYSID,12" in saved and "WPNAV_SPEED,222" in saved


def test_duration_stops_by_itself(capsys: pytest.CaptureFixture) -> None:
    code, out, err = swarm(capsys, "--vehicles", "1", "--speedup", "0", "--duration", "3", "--udp-base", "0",
                           "--tcp-base", "0", "--param-dir", "")
    assert code == 0, err
    assert "stopped after 3.0 sim s" in out


@pytest.mark.parametrize(("args", "message"), [
    (["--vehicles", "0"], "--vehicles must be 1..128"),
    (["--vehicles", "129"], "--vehicles must be 1..128"),
    (["--vehicles", "3", "--sysid-base", "254"], "leaves no room"),
    (["--speedup", "-1"], "--speedup must be >= 0"),
    (["--signing-key", "/nonexistent/key"], "signing key file not found"),
    (["--params", "/nonexistent/x.parm"], "file not found"),
    (["--out", "tcp:1.2.3.4:5"], "--out must look like udp:HOST:PORT"),
    (["--vehicles", "3", "--tcp-base", "65530"], "--tcp-base 65530 leaves no room for 3 vehicles"),
    (["--pace", "lockstep"], "invalid choice: 'lockstep'"),
])
def test_bad_options_are_one_line_errors(capsys: pytest.CaptureFixture, args: list[str], message: str) -> None:
    try:
        code, _out, err = swarm(capsys, "--udp-base", "0", "--tcp-base", "0", *args, "--param-dir", "",
                                "--duration", "1")
    except SystemExit as exc:                                   # argparse's own errors exit 2 with usage
        code, err = exc.code, capsys.readouterr().err
    assert code == 2
    assert message in err and "Traceback" not in err


def test_port_in_use_is_reported(capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        tcp = busy.getsockname()[1] - 10                          # so that vehicle 2's TCP port is `busy`
        code, _out, err = swarm(capsys, "--vehicles", "2", "--udp-base", "0", "--tcp-base", str(tcp),
                                "--param-dir", str(tmp_path / "p"), "--duration", "1")
    assert code == 2 and "Address already in use" in err
    assert not (tmp_path / "p").exists()                          # a failed start saves nothing


def test_scalar_conversions_match_frames() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        r, p, y = rng.uniform(-1.5, 1.5), rng.uniform(-1.4, 1.4), rng.uniform(-math.pi, math.pi)
        q = euler_to_quat(r, p, y)
        q_ned = quat_enu_flu_to_ned_frd(q)
        np.testing.assert_allclose(rpy_ned_of(q), quat_to_euler(q_ned), atol=1e-9)
        w, x, yy, z = quat_wxyz_of(*quat_to_euler(q_ned))
        ref = q_ned if q_ned[3] >= 0 else -q_ned
        np.testing.assert_allclose([x, yy, z, w], ref, atol=1e-9)
        pos = rng.uniform(-500, 500, 3)
        np.testing.assert_allclose(global_of_enu(pos, 47.4, 8.5, 488.0), local_enu_to_global(pos, 47.4, 8.5, 488.0),
                                   rtol=0, atol=1e-9)
