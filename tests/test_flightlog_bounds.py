"""Flight-log reading in bounded memory and time (issue 29.8), `swarm log info` from the summary (33.4), and
`info`'s clock, metadata and `swarm log texts` (33, friction 5). Real MCAP files, crafted in the test."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import lz4.frame
import pytest
import zstandard
from mcap.records import Chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ground_station.flightlog import FlightLog, FlightLogWriter, LogError, export_tlog, format_info, info, texts
from ground_station.flightlog.reader import MAX_CHUNK_BYTES

REPO = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000 * 10**9
MARGIN_MB = 200      # address space a child may add after its imports
TIMEOUT_S = 120      # generous: the limits are on memory, time only catches a hang

_CHILD = r"""
import resource, sys
sys.path.insert(0, {root!r})
import ground_station.flightlog, swarm_cli.main, numpy
vm = [int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmSize:")][0]
limit = vm + {margin} * 2**20
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
sys.exit(swarm_cli.main.main({argv!r}))
"""


def _run_bounded(argv: list[str]) -> subprocess.CompletedProcess[str]:
    """`swarm <argv>` in a child whose address space may grow only MARGIN_MB past its imports."""
    script = _CHILD.format(root=str(REPO), margin=MARGIN_MB, argv=argv)
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=TIMEOUT_S)


def _one_line_error(proc: subprocess.CompletedProcess[str], path: Path, *words: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], proc.stderr[-2000:]
    for w in words:
        assert w in lines[0], lines[0]


def _frame(sysid: int = 1) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return mav.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(mav)


def _zeros_zstd(n: int, declare: bool = True) -> bytes:
    """n zero bytes zstd-compressed, built a MiB at a time (the test never holds n bytes)."""
    buf = io.BytesIO()
    cctx = zstandard.ZstdCompressor(level=3)
    with cctx.stream_writer(buf, size=n if declare else -1, closefd=False) as w:
        block = bytes(2**20)
        for _ in range(n // 2**20):
            w.write(block)
    return buf.getvalue()


def _bomb(path: Path, data: bytes, compression: str, declared: int, finish: bool = True) -> Path:
    """A flight log whose second chunk (indexed like any other when ``finish``) carries ``data`` and declares
    ``declared`` bytes uncompressed: the mcap writer builds it, its Chunk record is swapped on the way out."""
    import mcap.writer as mw

    real = mw.Chunk

    def crafted(**kw: Any) -> Chunk:
        if kw["message_start_time"] == T0 + 1:
            kw.update(compression=compression, data=data, uncompressed_size=declared, uncompressed_crc=0)
        return real(**kw)

    mw.Chunk = crafted      # type: ignore[assignment,misc]
    try:
        with open(path, "wb") as f:
            w = McapWriter(f, compression=CompressionType.ZSTD)
            w.start()
            sid = w.register_schema("mavlink.ardupilotmega.frame", "", b"")
            cid = w.register_channel("/vehicle1/mavlink/in", "mavlink", sid, {})
            w.add_message(cid, T0, _frame(), T0)
            w.flush()
            w.add_message(cid, T0 + 1, _frame(), T0 + 1)     # the crafted chunk
            w.flush()
            if finish:
                w.add_message(cid, T0 + 3, _frame(), T0 + 3)
                w.finish()
    finally:
        mw.Chunk = real     # type: ignore[misc]
    return path


# --- 29.8: bombs and crafted files -----------------------------------------------------------------


@pytest.mark.parametrize("finish", [True, False], ids=["finished", "unfinished"])
def test_zstd_bomb_declaring_its_size_is_refused_before_decompressing(tmp_path: Path, finish: bool) -> None:
    data = _zeros_zstd(1024 * 2**20)     # 1 GiB of zeros in a few tens of KB
    assert len(data) < 100_000
    path = _bomb(tmp_path / "bomb.mcap", data, "zstd", 1024 * 2**20, finish)
    proc = _run_bounded(["log", "export-tlog", str(path), str(tmp_path / "o.tlog")])
    _one_line_error(proc, path, "declares 1024.0 MiB uncompressed", "limit")
    proc = _run_bounded(["log", "info", str(path)])
    if finish:      # info counts from the statistics and never opens the raw-frame chunks
        assert proc.returncode == 0 and "/vehicle1/mavlink/in  3" in proc.stdout, proc.stderr[-2000:]
    else:           # an unfinished log must be streamed, chunk by chunk
        _one_line_error(proc, path, "declares 1024.0 MiB uncompressed", "limit")


def test_zstd_bomb_declaring_a_small_size_stops_at_that_size(tmp_path: Path) -> None:
    data = _zeros_zstd(1024 * 2**20)     # the frame says 1 GiB; the chunk says 1000 bytes
    path = _bomb(tmp_path / "liar.mcap", data, "zstd", 1000, finish=False)
    proc = _run_bounded(["log", "info", str(path)])
    _one_line_error(proc, path, "decompresses to more than the 1000 bytes it declares")
    with pytest.raises(LogError, match="decompresses to more than"):
        FlightLog(path).stats()


def test_lz4_bomb_stops_at_its_declared_size(tmp_path: Path) -> None:
    data = lz4.frame.compress(bytes(16 * 2**20))
    path = _bomb(tmp_path / "lz4.mcap", data, "lz4", 1000)
    proc = _run_bounded(["log", "export-tlog", str(path), str(tmp_path / "o.tlog")])
    _one_line_error(proc, path, "decompresses to more than the 1000 bytes it declares")
    assert not (tmp_path / "o.tlog").exists()


def test_oversized_chunk_and_record_limits_name_the_offset(tmp_path: Path) -> None:
    path = _bomb(tmp_path / "big.mcap", b"x" * 64, "", MAX_CHUNK_BYTES + 1, finish=False)
    with pytest.raises(LogError, match=r"chunk at byte \d+ declares 64\.0 MiB uncompressed, over the limit") as e:
        info(path)
    assert str(e.value).startswith(str(path))


def test_channel_with_5000_metadata_entries_is_not_copied_per_message(tmp_path: Path) -> None:
    path = tmp_path / "meta.mcap"
    with open(path, "wb") as f:     # unfinished: the old reader cached every message with its own copy
        w = McapWriter(f, chunk_size=64 * 1024, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("mavlink.ardupilotmega.frame", "", b"")
        cid = w.register_channel("/vehicle1/mavlink/in", "mavlink", sid, {f"key{i}": "v" for i in range(5000)})
        frame = _frame()
        for i in range(20_000):
            w.add_message(cid, T0 + i * 1000, frame, T0 + i * 1000)
    assert path.stat().st_size < 1_000_000
    proc = _run_bounded(["log", "info", str(path)])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "(TRUNCATED" in proc.stdout and "/vehicle1/mavlink/in" in proc.stdout
    log = FlightLog(path)
    msgs = list(log.messages())
    assert len(msgs) == log.stats().topics["/vehicle1/mavlink/in"] >= 18_000
    assert msgs[0].channel_metadata is msgs[-1].channel_metadata and len(msgs[0].channel_metadata) == 5000


def test_unfinished_log_of_many_tiny_records_is_streamed(tmp_path: Path) -> None:
    path = tmp_path / "tiny.mcap"
    n = 600_000
    with open(path, "wb") as f:     # no finish(): no summary, no index; the old reader kept every message
        w = McapWriter(f, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("mavlink.ardupilotmega.frame", "", b"")
        cid = w.register_channel("/vehicle1/mavlink/in", "mavlink", sid, {"dialect": "ardupilotmega"})
        for i in range(n):
            w.add_message(cid, T0 + i * 1000, b"\xfd", T0 + i * 1000)
    proc = _run_bounded(["log", "info", str(path)])
    assert proc.returncode == 0, proc.stderr[-2000:]
    count = int(next(x for x in proc.stdout.splitlines() if "/vehicle1/mavlink/in" in x).split()[-1])
    assert n - 50_000 < count < n     # all but the last, unflushed chunk
    proc = _run_bounded(["log", "export-tlog", str(path), str(tmp_path / "tiny.tlog")])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "tiny.tlog").stat().st_size == count * 9


# --- 33.4: info from the summary and indexes ---------------------------------------------------------


def _indexed_log(path: Path) -> tuple[Path, int]:
    """Positions of two vehicles in their own chunks, and a chunk of raw frames only; returns a byte
    inside the raw chunk's compressed data, for a test to spoil."""
    with open(path, "wb") as f:
        w = McapWriter(f, compression=CompressionType.ZSTD, chunk_size=10**9)
        w.start()
        w.add_metadata("swarm", {"scenario": ""})
        js = w.register_schema("foxglove.PoseInFrame", "jsonschema", b"{}")
        raw = w.register_schema("mavlink.ardupilotmega.frame", "", b"")
        poses = {s: w.register_channel(f"/vehicle{s}/pose", "json", js) for s in (1, 2)}
        rawc = w.register_channel("/vehicle1/mavlink/in", "mavlink", raw, {"dialect": "ardupilotmega"})

        def pose(s: int, k: int) -> None:
            x = 0.1 * k if s == 1 else 10.0 - 0.1 * k
            msg = {"pose": {"position": {"x": x, "y": float(s), "z": 2.0}}}
            w.add_message(poses[s], T0 + k * 10**8, json.dumps(msg).encode(), T0 + k * 10**8)

        for k in range(50):
            pose(1, k)
            pose(2, k)
        w.flush()
        start = f.tell()
        frame = _frame()
        for i in range(3000):
            w.add_message(rawc, T0 + i * 10**6, frame + bytes(i % 7), T0 + i * 10**6)
        w.flush()
        end = f.tell()
        for k in range(50, 100):
            pose(1, k)
            pose(2, k)
        w.finish()
    assert end - start > 200
    return path, start + 80


def test_info_counts_from_the_summary_without_reading_unneeded_chunks(tmp_path: Path) -> None:
    path, inside = _indexed_log(tmp_path / "indexed.mcap")
    data = bytearray(path.read_bytes())
    data[inside:inside + 64] = bytes(64)       # spoil the raw-frame chunk: info must not need it
    path.write_bytes(bytes(data))
    d = info(path)
    assert d["channels"] == {"/vehicle1/mavlink/in": 3000, "/vehicle1/pose": 100, "/vehicle2/pose": 100}
    assert d["mavlink_types"] == {"(raw only)": 3000}
    assert d["separation"]["min_3d_m"] == pytest.approx(1.0) and d["separation"]["source"] == "pose"
    assert d["duration_s"] == pytest.approx(9.9)
    with pytest.raises(LogError, match=r"chunk at byte \d+"):     # reading that chunk is a one-line error
        list(FlightLog(path).messages({"/vehicle1/mavlink/in"}))


def test_finished_and_unfinished_copies_give_the_same_info(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    with FlightLogWriter(path, {"scenario": "crossing"}) as w:
        for s in (1, 2):
            mav = mavlink2.MAVLink(None, srcSystem=s, srcComponent=1)
            for k in range(40):
                t = T0 + k * 10**8
                lpn = mav.local_position_ned_encode(4 * k * 100, float(s), 0.1 * k, -3.0, 0, 0, 0)
                w.add_mavlink(s, "in", lpn.pack(mav), lpn, log_time_ns=t)
                w.add_pose(s, t, (0.1 * k, float(s), 3.0), (0, 0, 0, 1))
                if k % 10 == 0:
                    w.flush()
        w.add_event(T0 + 39 * 10**8, "mission/result", {"success": True})
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    summary_start = int.from_bytes(data[-8 - 20:-8 - 12], "little")     # from the footer
    cut.write_bytes(data[:summary_start])     # data end, summary and footer gone
    a, b = info(path), info(cut)
    assert not a["truncated"] and b["truncated"]
    assert b["channels"] == a["channels"] and "/mission/result" in a["channels"]
    for key in ("vehicles", "start_ns", "sim_duration_s", "mavlink_types", "separation"):
        assert a[key] == b[key], key


# --- 33 friction 5: which clock, blank metadata, texts ------------------------------------------------


def _speedup_flight(path: Path, meta: dict[str, str]) -> None:
    """Two vehicles at --speedup 4 (0.4 sim s per 0.1 s of log time), closest at log step 30 (12 sim s)."""
    with FlightLogWriter(path, meta) as w:
        for s in (1, 2):
            mav = mavlink2.MAVLink(None, srcSystem=s, srcComponent=1)
            for k in range(50):
                t = T0 + k * 10**8
                lpn = mav.local_position_ned_encode(400 * k, 0.0, 0.0, -1.0, 0, 0, 0)
                w.add_mavlink(s, "in", lpn.pack(mav), lpn, log_time_ns=t)
                gap = 1.0 + abs(k - 30) * 0.1
                w.add_pose(s, t, (0.0, gap * (s - 1), 2.0), (0, 0, 0, 1))
                if k == 20:
                    st = mav.statustext_encode(4, f"vehicle {s} low battery".encode())
                    w.add_mavlink(s, "in", st.pack(mav), st, log_time_ns=t)
                    w.add_statustext(s, t, 4, f"vehicle {s} low battery")
        w.add_event(T0 + 25 * 10**8, "link/lost", {"sysid": 2, "reason": "timeout"})
        w.add_log(T0 + 25 * 10**8, "warning", "link/lost: {'sysid': 2, 'reason': 'timeout'}", "ground_station")
        w.add_log(T0 + 26 * 10**8, "info", "mission started", "mission")


def test_info_times_are_on_the_plots_clock_and_blank_metadata_says_none(tmp_path: Path) -> None:
    path = tmp_path / "speedup.mcap"
    _speedup_flight(path, {"scenario": "", "task": "swap"})
    d = info(path)
    assert d["time_axis"] == "sim" and d["clock"] == "wall"
    assert d["separation"]["min_3d_time_s"] == pytest.approx(12.0)    # log step 30 at 0.4 sim s per step
    assert d["separation"]["time_clock"] == "sim"
    text = format_info(d)
    assert "t=12.0 s sim" in text and "scenario: (none)" in text and "task: swap" in text
    assert "t= is sim seconds since the log start, as on the plot's axis" in text


def test_log_texts_lists_statustexts_and_events_with_sim_and_wall_times(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    from swarm_cli.main import main

    path = tmp_path / "speedup.mcap"
    _speedup_flight(path, {})
    entries = texts(path)
    got = [(e["source"], e["level"], e["text"]) for e in entries]
    assert got == [
        ("vehicle1", "WARNING", "vehicle 1 low battery"), ("vehicle2", "WARNING", "vehicle 2 low battery"),
        ("/link/lost", "WARNING", '{"sysid":2,"reason":"timeout"}'), ("mission", "INFO", "mission started")]
    assert [e["sim_s"] for e in entries] == pytest.approx([8.0, 8.0, 10.0, 10.4])
    assert entries[0]["wall_ns"] == T0 + 20 * 10**8
    assert main(["log", "texts", str(path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 5 and "sim s" in lines[0] and "wall" in lines[0]
    assert lines[3].split()[:4] == ["10.000", _local_hms(T0 + 25 * 10**8), "/link/lost", "WARNING"]


def _local_hms(t_ns: int) -> str:
    import time
    return time.strftime("%H:%M:%S", time.localtime(t_ns // 10**9)) + f".{(t_ns // 10**6) % 1000:03d}"


def test_sim_clock_log_reads_wall_times_from_its_records(tmp_path: Path) -> None:
    """Logs whose metadata says clock=sim: log times are sim ns, wall time rides in each JSON record."""
    path = tmp_path / "simclock.mcap"
    wall0 = T0
    with FlightLogWriter(path, {"clock": "sim", "scenario": "empty"}) as w:
        for s in (1, 2):
            mav = mavlink2.MAVLink(None, srcSystem=s, srcComponent=1)
            for k in range(40):
                sim_t = 5 * 10**9 + k * 4 * 10**8          # 0.4 sim s per step, 0.1 wall s per step
                wall = wall0 + k * 10**8
                w.add_state(s, sim_t, {"pos": (0.0, 3.0 * s, 2.0), "wall_time_ns": wall})
                hb = mav.heartbeat_encode(2, 3, 0, 0, 4, 3)
                w.add_mavlink(s, "in", hb.pack(mav), hb, log_time_ns=sim_t)
        w.add_event(5 * 10**9 + 8 * 10**9, "planner/start", {"task": "swap", "wall_time_ns": wall0 + 2 * 10**9})
    d = info(path)
    assert d["clock"] == "sim" and d["time_axis"] == "sim"
    assert d["sim_duration_s"] == pytest.approx(15.6) and d["duration_s"] == pytest.approx(3.9)
    assert d["separation"]["min_3d_m"] == pytest.approx(3.0) and d["separation"]["source"] == "state"
    assert "15.60 s sim (3.90 s wall)" in format_info(d)
    (e,) = texts(path)
    assert (e["source"], e["sim_s"], e["wall_ns"]) == ("/planner/start", pytest.approx(8.0), wall0 + 2 * 10**9)
    tlog = tmp_path / "simclock.tlog"
    assert export_tlog(path, tlog) == 80
    first_us = int.from_bytes(tlog.read_bytes()[:8], "big")
    assert first_us == wall0 // 1000       # a sim-stamped frame gets its wall time from the records
