"""Fuzz frames for MAVLink peers: well-formed messages with hostile field values, and mutated frames.

Used by the vehicles' fuzz tests (tests/test_mavlink_fuzz.py) and the soak's fuzzing peer (bench/soak_peers.py);
point them at your own ground station or companion code the same way.
"""

from __future__ import annotations

import random

from pymavlink.dialects.v20 import ardupilotmega as mav

# every message a vehicle handles, with random field values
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
COMMANDS = [400, 176, 22, 21, 20, 17, 192, 178, 115, 300, 410, 511, 510, 512, 520, 193, 224, 179, 183, 241, 0, 65535]
SPECIAL = [float("nan"), float("inf"), -float("inf"), 0.0, -0.0, 1e38, -1e38, 1e-38, 3e9, -1.0, 1.0, 2989.0, 21196.0]
INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
              "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
              "uint64_t": (0, 2**64 - 1)}
PARAM_NAMES = [b"WPNAV_SPEED", b"GUID_TIMEOUT", b"FRAME_CLASS", b"RTL_ALT", b"MAV_SYSID", b"FS_GCS_ENABLE",
               b"DISARM_DELAY", b"ATC_RAT_RLL_P", b"@PARAM/param.pck", b"NO_SUCH_PARAM"]


def random_value(rng: random.Random, name: str, ftype: str, target: int = 1) -> object:
    """A hostile value for field `name` of MAVLink type `ftype` (targets mostly `target`)."""
    if name == "target_system":
        return rng.choice([0, target, target, target, 1, 255])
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


def random_message(rng: random.Random, target: int = 1,
                   classes: list[type[mav.MAVLink_message]] | None = None) -> mav.MAVLink_message:
    """A well-formed message of one of `classes` (default `HANDLED`) with random field values: NaN, inf, huge
    numbers, random commands and targets, parameter names real and not."""
    cls = rng.choice(classes or HANDLED)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args: list[object] = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths.get(name, 0)
        if n and ftype != "char":
            args.append([random_value(rng, "", ftype, target) for _ in range(n)])
        elif ftype == "char":
            args.append(bytes(rng.randrange(0, 256) for _ in range(rng.randrange(0, n + 1))) if rng.random() < 0.3
                        else rng.choice(PARAM_NAMES + [b"X" * n])[:n])
        else:
            args.append(random_value(rng, name, ftype, target))
    return cls(*args)


def mutate(rng: random.Random, frame: bytes) -> bytes:
    """1-3 of: bit flips, truncation, bad lengths, unknown ids, bad CRCs, inserted bytes, flags, splices."""
    b = bytearray(frame)
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(8)
        if op == 0 and b:                                         # bit flip
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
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
