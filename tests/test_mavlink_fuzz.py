"""Parser and handler fuzzing, in-process through VehicleEndpoint.handle_bytes: seeded random bytes, valid frames
with random field values (NaN, inf, huge numbers, random targets and commands), and mutated frames (bit flips,
truncation, splices, bad lengths, unknown ids, bad CRCs), over datagram (UDP) and stream (TCP) sources.
Nothing may escape, no handler may fail, every target stays finite, and the vehicle still answers afterwards."""

from __future__ import annotations

import random

import numpy as np
from conftest import Loop
from pymavlink.dialects.v20 import ardupilotmega as mav

from swarm_testing.fuzz import SPECIAL, mutate, random_message


def check_finite(loop: Loop) -> None:
    t = loop.ap().t
    for arr in (t.pos, t.vel, t.acc, t.yaw, t.yaw_rate, t.speed_xy, t.speed_up, t.speed_dn):
        assert np.isfinite(arr).all(), arr
    assert np.isfinite(loop.truth_pos()).all()


def test_fuzz_parser_and_handlers() -> None:
    rng = random.Random(20240613)
    lp = Loop(1)
    try:
        gcs = lp.gcs
        ep = lp.ep()
        sources = ["udp:127.0.0.1:41000", "udp:127.0.0.1:41001", "tcp:5760:1", "tcp:5760:2"]
        cases = 6000
        for k in range(cases):
            kind = rng.random()
            if kind < 0.15:
                data = rng.randbytes(rng.randrange(0, 400))                          # pure garbage
            else:
                frame = random_message(rng).pack(gcs, force_mavlink1=rng.random() < 0.1)
                data = frame if kind < 0.55 else mutate(rng, frame)
            if rng.random() < 0.1:                                                  # several frames in one read
                data += random_message(rng).pack(gcs)
            src = rng.choice(sources)
            if src.startswith("tcp") and len(data) > 4 and rng.random() < 0.5:       # a stream split anywhere
                cut = rng.randrange(len(data))
                ep.handle_bytes(data[:cut], src)
                ep.handle_bytes(data[cut:], src)
            else:
                ep.handle_bytes(data, src)
            if k % 250 == 0:
                lp.run(0.05)
                check_finite(lp)
        lp.run(0.5)
        check_finite(lp)
        assert ep.drops["handler_error"] == 0, dict(ep.drops)
        assert ep.rx_messages > cases * 0.3
        for reason in ("garbage", "bad_crc", "unknown_id", "truncated", "wrong_target"):
            assert ep.drops[reason] > 0, (reason, dict(ep.drops))
        c = lp.cursor()                    # the noise may have switched streams off: ask for SYS_STATUS
        lp.send(gcs.command_long_encode(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_SYS_STATUS,
                                        0, 0, 0, 0, 0, 0))
        lp.run(0.05)
        assert lp.after(c, "SYS_STATUS")[-1].errors_comm == min(sum(ep.drops.values()), 65535)
        # every link still parses clean commands: a datagram at once, a TCP stream once the frame a corrupt
        # length byte announced (at most 280 bytes) has gone by, as with MAVLink's C parser
        for src in sources:
            c = lp.cursor()
            for _ in range(8):
                lp.send(gcs.command_long_encode(1, 1, mav.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0),
                        source=src)
            assert len(lp.after(c, "COMMAND_ACK")) >= (8 if src.startswith("udp") else 1), src
    finally:
        lp.close()


def test_fuzz_flying_vehicle_survives_setpoint_and_command_noise() -> None:
    """Well-formed but hostile GUIDED traffic against a flying vehicle: it may stop or change mode, never NaN."""
    rng = random.Random(7)
    lp = Loop(1)
    try:
        lp.takeoff(1.5)
        g = lp.gcs
        for k in range(3000):
            r = rng.random()
            mask = rng.choice([0x0DC7, 0x09C7, 0x0DF8, 0x0DC0, 0x0C3F, 0x0FFF, 0x0000, rng.randrange(65536)])
            vals = [rng.choice(SPECIAL) if rng.random() < 0.2 else rng.uniform(-3, 3) for _ in range(11)]
            if r < 0.6:
                msg = g.set_position_target_local_ned_encode(0, 1, 1, rng.choice([1, 7, 8, 9, 0, 6, 255]), mask,
                                                             *vals)
            elif r < 0.8:
                lat, lon = rng.choice([(473977420, 85455940), (0, 0), (2**31 - 1, -2**31), (900000001, 0)])
                msg = g.set_position_target_global_int_encode(0, 1, 1, rng.choice([5, 6, 11, 0, 3, 1]), mask,
                                                              lat, lon, *vals[:9])
            else:
                cmd = rng.choice([192, 178, 115, 193, 22, 176])
                p = [rng.choice(SPECIAL) if rng.random() < 0.3 else rng.uniform(-100, 100) for _ in range(7)]
                if rng.random() < 0.5:
                    msg = g.command_long_encode(1, 1, cmd, 0, *p)
                else:
                    msg = g.command_int_encode(1, 1, rng.choice([0, 3, 5, 6]), cmd, 0, 0, *p[:4],
                                               rng.randint(-2**31, 2**31 - 1), rng.randint(-2**31, 2**31 - 1), p[6])
            lp.send(msg)
            if k % 50 == 0:
                lp.run(0.02)
                check_finite(lp)
        assert lp.ep().drops["handler_error"] == 0
        check_finite(lp)
        assert np.abs(lp.truth_pos()).max() < 1000
    finally:
        lp.close()
