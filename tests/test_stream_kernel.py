"""The compiled stream encoder (autopilot.mavlink.stream_kernel) makes byte for byte the frames of the Python
telemetry builders packed by fastpack, on random states, and the endpoint sends them."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import Loop
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.mavlink.fastpack import packer_for
from autopilot.mavlink.stream_kernel import KERNEL_MESSAGES, MAX_FRAMES, SLOT_OF, StreamEncoder, SwarmEncoder
from autopilot.mavlink.streams import StreamScheduler
from autopilot.mavlink.telemetry import SwarmSnapshot
from autopilot.modes import Mode


def random_snapshot(rng: np.random.Generator, n: int) -> SwarmSnapshot:
    def unit_quats() -> np.ndarray:
        q = rng.normal(size=(n, 4))
        return q / np.linalg.norm(q, axis=1, keepdims=True)
    scale = 10 ** rng.uniform(-3, 3)                 # from centimetres to kilometres off the origin
    range_max = rng.uniform(3, 5, size=n)
    ranges = rng.uniform(0, 5, size=(n, 6))
    ranges[:, :2] = range_max[:, None]               # nothing in range: reported as max + 1 cm
    return SwarmSnapshot(rng.uniform(0, 5000), rng.normal(size=(n, 3)) * scale, rng.normal(size=(n, 3)) * 3,
                         unit_quats(), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 10, rng.normal(size=n),
                         ranges, range_max, rng.uniform(0, 1, size=(n, 4)), rng.uniform(0, 1.5, size=n),
                         rng.normal(size=(n, 3)) * scale, rng.normal(size=(n, 3)), unit_quats(),
                         rng.normal(size=(n, 3)))


def split(encoder: StreamEncoder, n_frames: int) -> list[bytes]:
    frames, at = [], 0
    for size in encoder.lens[:n_frames].tolist():
        frames.append(encoder.out[at:at + size].tobytes())
        at += size
    return frames


@pytest.fixture(scope="module")
def loop():
    lp = Loop(vehicles=3)
    yield lp
    lp.server.close()


def test_kernel_frames_equal_the_python_builders_on_random_states(loop: Loop) -> None:
    ep = loop.ep(1)
    ap = ep.ap
    encoder = StreamEncoder(ep.telemetry, ep.origin)
    rng = np.random.default_rng(20261222)
    slots = list(range(len(KERNEL_MESSAGES)))
    t = ap.t
    for trial in range(400):
        snap = random_snapshot(rng, 3)
        t.pos[ap.i], t.vel[ap.i], t.acc[ap.i] = rng.normal(size=3) * 50, rng.normal(size=3), rng.normal(size=3)
        t.yaw[ap.i], t.yaw_rate[ap.i] = rng.normal() * 3, rng.normal()
        t.xy_mode[ap.i], t.yaw_mode[ap.i] = rng.integers(0, 3), rng.integers(0, 2)
        ap.home[:] = rng.normal(size=3) * 10
        ep.telemetry.errors_comm = int(rng.integers(0, 70000))
        seq0 = int(rng.integers(0, 256))
        n, size = encoder.frames(slots, snap, 1, seq0, ep.sysid, 1)
        view, want, seq = snap.view(1), [], seq0
        for cls in KERNEL_MESSAGES:
            for c, args in ep.telemetry.fields(cls.id, view):
                want.append(packer_for(c).frame_at(seq & 0xFF, ep.sysid, 1, args))
                seq += 1
        got = split(encoder, n)
        assert size == sum(map(len, got))
        for g, w in zip(got, want, strict=True):
            assert g == w, f"trial {trial}: {mav.MAVLink(None).parse_char(w).get_type()}"


def test_endpoint_sends_kernel_frames_that_pymavlink_parses_in_sequence(loop: Loop) -> None:
    """Through the endpoint: SYS_STATUS, positions and ranges arrive parsed, sequence numbers without a gap."""
    ap = loop.ap()
    ap.set_mode(Mode.GUIDED)
    assert ap.arm()[0]
    ap.takeoff(1.0)
    loop.run(2.0)
    cap = loop.captures[0]
    cap.msgs.clear()
    loop.run(1.0)
    msgs = [m for _, m in cap.msgs]
    kinds = {m.get_type() for m in msgs}
    assert {mav.mavlink_map[mid].msgname for mid in SLOT_OF} <= kinds
    assert "HEARTBEAT" in kinds and "SYSTEM_TIME" in kinds            # the Python-built ones in between
    seqs = [m.get_seq() for m in msgs]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
    lpn = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert lpn.z < -0.5                             # NED: up is negative


def test_one_call_for_a_round_of_vehicles_equals_one_call_each(loop: Loop) -> None:
    """SwarmEncoder (the server's round of updates in one compiled call): each vehicle's frames as its own call
    makes them, whatever slots, sequence numbers and sysids the vehicles have."""
    rng = np.random.default_rng(7)
    server = loop.server
    swarm_enc = SwarmEncoder(3, server.swarm.fc.targets)
    for _ in range(50):
        snap = random_snapshot(rng, 3)
        jobs = []
        for row in rng.permutation(3).tolist():
            ep = loop.ep(row)
            slots = sorted(rng.choice(len(KERNEL_MESSAGES), size=int(rng.integers(1, 6)), replace=False).tolist())
            jobs.append((ep.encoder, row, slots, int(rng.integers(0, 256)), ep.sysid))
        swarm_enc.encode(jobs, snap, 1)
        for v, (enc, row, slots, seq, sysid) in enumerate(jobs):
            start, end, n = swarm_enc.spans[v].tolist()
            want_n, want_size = enc.frames(slots, snap, row, seq, sysid, 1)
            assert (n, end - start) == (want_n, want_size)
            assert swarm_enc.out[start:end].tobytes() == enc.out[:want_size].tobytes()
            assert swarm_enc.lens[v * MAX_FRAMES:v * MAX_FRAMES + n].tolist() == enc.lens[:n].tolist()


def test_scheduler_sends_what_is_due_before_the_next_look_with_what_is_due_now() -> None:
    """StreamScheduler.due(now, ahead): the runner looks at a vehicle every 4 ticks (240 Hz); a 4 Hz message due
    before the next look goes out with a 50 Hz one due now, never more than `ahead` early, at the same rate."""
    sched = StreamScheduler(phase=0.37)
    sched.set_rate(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0, now_s=0.003)
    dt, ahead = 1 / 240, 3.5 / 240
    sent: dict[int, list[float]] = {}
    updates = 0
    for tick in range(0, 240 * 20, 4):                  # 20 s of looks every 4 ticks
        now = tick * dt
        due_before = {mid: t for mid in sched.interval_s if (t := sched.next_due_s(mid)) is not None}
        got = sched.due(now, ahead)
        updates += bool(got)
        for mid in got:
            assert due_before[mid] <= now + ahead + 1e-9          # never earlier than the look-ahead
            sent.setdefault(mid, []).append(now)
    lpn, sys_status = sent[mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED], sent[mav.MAVLINK_MSG_ID_SYS_STATUS]
    assert len(lpn) == pytest.approx(50 * 20, abs=2) and len(sys_status) == pytest.approx(4 * 20, abs=1)
    assert updates <= len(lpn) + 2           # the slower batches all rode along with the 50 Hz ones
    without = StreamScheduler(phase=0.37)
    without.set_rate(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0, now_s=0.003)
    alone = sum(bool(without.due(tick * dt)) for tick in range(0, 240 * 20, 4))
    assert alone >= updates + 30             # without look-ahead, 1 in 6 of them needs an update of its own
