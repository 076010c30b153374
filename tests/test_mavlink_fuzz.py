"""Parser and handler fuzzing, in-process through VehicleEndpoint.handle_bytes: seeded random bytes, valid frames
with random field values (NaN, inf, huge numbers, random targets and commands), and mutated frames (bit flips,
truncation, splices, bad lengths, unknown ids, bad CRCs), over datagram (UDP) and stream (TCP) sources.
Nothing may escape, no handler may fail, every target stays finite, and the vehicle still answers afterwards."""

from __future__ import annotations

import random

import numpy as np
from conftest import Loop
from pymavlink.dialects.v20 import ardupilotmega as mav

HANDLED = [mav.MAVLink_heartbeat_message, mav.MAVLink_command_long_message, mav.MAVLink_command_int_message,
           mav.MAVLink_set_mode_message, mav.MAVLink_param_request_list_message,
           mav.MAVLink_param_request_read_message, mav.MAVLink_param_set_message, mav.MAVLink_mission_count_message,
           mav.MAVLink_mission_item_message, mav.MAVLink_mission_item_int_message,
           mav.MAVLink_mission_request_list_message, mav.MAVLink_mission_request_message,
           mav.MAVLink_mission_request_int_message, mav.MAVLink_mission_clear_all_message,
           mav.MAVLink_mission_set_current_message, mav.MAVLink_mission_ack_message,
           mav.MAVLink_set_position_target_local_ned_message, mav.MAVLink_set_position_target_global_int_message,
           mav.MAVLink_request_data_stream_message, mav.MAVLink_timesync_message,
           mav.MAVLink_file_transfer_protocol_message, mav.MAVLink_radio_status_message,
           mav.MAVLink_gps_raw_int_message, mav.MAVLink_statustext_message, mav.MAVLink_rc_channels_override_message]
COMMANDS = [400, 176, 22, 21, 20, 17, 192, 178, 115, 300, 410, 520, 511, 510, 512, 193, 224, 179, 183, 241, 0, 65535]
SPECIAL = [float("nan"), float("inf"), -float("inf"), 0.0, -0.0, 1e38, -1e38, 1e-38, 3e9, -1.0, 1.0, 2989.0, 21196.0]
INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
              "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
              "uint64_t": (0, 2**64 - 1)}


def random_value(rng: random.Random, name: str, ftype: str):
    if name in ("target_system",):
        return rng.choice([0, 1, 1, 1, 2, 255])
    if name == "target_component":
        return rng.choice([0, 1, 1, 100])
    if name == "command":
        return rng.choice(COMMANDS)
    if ftype in ("float", "double"):
        return rng.choice(SPECIAL) if rng.random() < 0.4 else rng.uniform(-1e4, 1e4) * rng.choice([1e-3, 1, 1e3])
    if ftype == "char":
        return bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, 16)))
    lo, hi = INT_RANGES[ftype]
    return rng.choice([lo, hi, 0, 1, rng.randint(lo, hi), rng.randint(0, min(hi, 1000))])


def random_message(rng: random.Random):
    cls = rng.choice(HANDLED)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths.get(name, 0)
        if n and ftype != "char":
            args.append([random_value(rng, "", ftype) for _ in range(n)])
        elif ftype == "char":
            args.append(bytes(rng.randrange(0, 256) for _ in range(rng.randrange(0, n + 1))) if rng.random() < 0.3
                        else rng.choice([b"WPNAV_SPEED", b"GUID_TIMEOUT", b"FRAME_CLASS", b"RTL_ALT", b"X" * n,
                                         b"@PARAM/param.pck", b"ATC_RAT_RLL_P"])[:n])
        else:
            args.append(random_value(rng, name, ftype))
    return cls(*args)


def mutate(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(8)
        if op == 0 and b:                                         # bit flip
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1:                                             # truncate
            b = b[:rng.randrange(len(b) + 1)]
        elif op == 2 and len(b) > 1:                              # length byte
            b[1] = rng.randrange(256)
        elif op == 3 and len(b) > 9:                              # unknown message id
            b[7:10] = rng.randrange(20000, 2**24).to_bytes(3, "little")
        elif op == 4 and len(b) > 2:                              # CRC
            b[-2:] = rng.randbytes(2)
        elif op == 5:                                             # random bytes inserted
            i = rng.randrange(len(b) + 1)
            b[i:i] = rng.randbytes(rng.randrange(1, 20))
        elif op == 6 and len(b) > 2:                              # incompat flags (signed / unknown bits)
            b[2] = rng.randrange(256)
        else:                                                     # splice with another copy
            b = b[:rng.randrange(len(b) + 1)] + frame[rng.randrange(len(frame) + 1):]
    return bytes(b)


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
