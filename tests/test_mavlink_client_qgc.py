"""QGroundControl cannot run here (a Qt GUI); its connect sequence is reproduced with pymavlink against
`swarm sim`: vehicle creation from a compid-1 heartbeat, AUTOPILOT_VERSION, the probes it makes (protocol
version, AVAILABLE_MODES, component metadata, MAVFTP param.pck), a full parameter download that loses some
PARAM_VALUEs and re-reads them by index, mission/fence/rally download, and the ArduPilot plugin's stream
requests (REQUEST_DATA_STREAM per group, HOME_POSITION and EXTENDED_SYS_STATE by SET_MESSAGE_INTERVAL)."""

from __future__ import annotations

import random
import struct
import time
from collections import Counter

import pytest
from conftest import Gcs
from pymavlink.dialects.v20 import ardupilotmega as mav

from swarm_testing.net import udp_listener

# QGC's APM plugin (APMFirmwarePlugin::initializeStreamRates): Hz per REQUEST_DATA_STREAM group
QGC_STREAM_RATES = {mav.MAV_DATA_STREAM_RAW_SENSORS: 2, mav.MAV_DATA_STREAM_EXTENDED_STATUS: 2,
                    mav.MAV_DATA_STREAM_RC_CHANNELS: 2, mav.MAV_DATA_STREAM_POSITION: 3,
                    mav.MAV_DATA_STREAM_EXTRA1: 10, mav.MAV_DATA_STREAM_EXTRA2: 10, mav.MAV_DATA_STREAM_EXTRA3: 3}
AVAILABLE_MODES, COMPONENT_METADATA = 435, 397


class Qgc(Gcs):
    """A pymavlink GCS that sends its heartbeat at 1 Hz while it waits, as QGC does."""

    def __init__(self) -> None:
        """Listening on a free UDP port of its own (`port`), as QGC listens on 14550."""
        conn, _port = udp_listener(source_system=255, source_component=190, dialect="ardupilotmega",
                                   autoreconnect=False)
        super().__init__(conn, sysid=255, compid=190)
        self._next_hb = 0.0

    def recv(self, timeout: float = 0.1):
        if time.monotonic() >= self._next_hb:
            self._next_hb = time.monotonic() + 1.0
            if getattr(self.conn, "clients", None):
                self.heartbeat()
        return super().recv(timeout)


def test_qgc_connect_sequence(sim_process) -> None:
    q = Qgc()                            # QGC listens (on 14550 at home; here a free port, bound first)
    try:
        sim_process(1, speedup=3, extra=["--out", f"udp:127.0.0.1:{q.port}"])
        hb = q.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.get_srcSystem() != 0, timeout=10)
        assert hb and hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == mav.MAV_TYPE_QUADROTOR
        q.heartbeat()

        ack = q.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack and ack.result == mav.MAV_RESULT_ACCEPTED
        ver = q.wait("AUTOPILOT_VERSION", timeout=3)
        assert ver and ver.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert ver.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        ack = q.command(mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)      # ArduPilot: UNSUPPORTED; QGC keeps MAVLink 2
        assert ack and ack.result == mav.MAV_RESULT_UNSUPPORTED       # as the vehicle talks MAVLink 2 already
        for msg_id in (AVAILABLE_MODES, COMPONENT_METADATA):
            ack = q.command(mav.MAV_CMD_REQUEST_MESSAGE, msg_id)
            assert ack and ack.result == mav.MAV_RESULT_FAILED         # QGC falls back to its built-in tables

        # parameters: MAVFTP first, NAK FileNotFound, then PARAM_REQUEST_LIST at once
        path = b"@PARAM/param.pck?withdefaults=1"
        payload = struct.pack("<HBBBBBBI", 1, 0, 4, len(path), 0, 0, 0, 0) + path
        q.mav.file_transfer_protocol_send(0, 1, 1, list(payload) + [0] * (251 - len(payload)))
        nak = q.wait("FILE_TRANSFER_PROTOCOL", timeout=3)
        assert nak and bytes(nak.payload)[3] == 129 and bytes(nak.payload)[12] == 10

        rng = random.Random(5)
        values: dict[int, str] = {}
        count = None
        lost = 0
        q.mav.param_request_list_send(1, 1)
        quiet_since = time.monotonic()
        while time.monotonic() - quiet_since < 1.0:
            m = q.recv(0.1)
            if m is None or m.get_type() != "PARAM_VALUE":
                continue
            quiet_since = time.monotonic()
            count = m.param_count
            if rng.random() < 0.15:                                 # a lossy radio link
                lost += 1
                continue
            values[m.param_index] = m.param_id
        assert count and lost > 0 and len(values) == count - lost
        for _attempt in range(4):                                   # QGC: re-read missing indices, 4 tries
            missing = [i for i in range(count) if i not in values]
            if not missing:
                break
            for i in missing:
                q.mav.param_request_read_send(1, 1, b"", i)
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline and any(i not in values for i in missing):
                m = q.recv(0.1)
                if m is not None and m.get_type() == "PARAM_VALUE" and 0 <= m.param_index < count:
                    values[m.param_index] = m.param_id
        assert sorted(values) == list(range(count))
        assert len(set(values.values())) == count and "FS_GCS_ENABLE" in values.values()

        # mission, fence and rally downloads
        for mtype in (mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY):
            q.mav.mission_request_list_send(1, 1, mtype)
            c = q.wait("MISSION_COUNT", lambda m, t=mtype: m.mission_type == t, timeout=3)
            assert c is not None
            for seq in range(c.count):
                q.mav.mission_request_int_send(1, 1, seq, mtype)
                item = q.wait("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s, timeout=3)
                assert item is not None
            q.mav.mission_ack_send(1, 1, mav.MAV_MISSION_ACCEPTED, mtype)
            assert c.count == (1 if mtype == mav.MAV_MISSION_TYPE_MISSION else 0)     # home only / empty

        # the ArduPilot plugin's stream set-up
        for stream, hz in QGC_STREAM_RATES.items():
            q.mav.request_data_stream_send(1, 1, stream, hz, 1)
        for msg_id in (mav.MAVLINK_MSG_ID_HOME_POSITION, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
            ack = q.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1_000_000)
            assert ack and ack.result == mav.MAV_RESULT_ACCEPTED
        q.collect(0.3)
        got = q.collect(3.0)
        mine = [m for m in got if m.get_srcSystem() == 1]
        stamps = [m.time_boot_ms for m in mine if m.get_type() == "ATTITUDE"]
        span_s = (stamps[-1] - stamps[0]) / 1000.0                   # sim time
        counts = Counter(m.get_type() for m in mine)
        assert counts["ATTITUDE"] / span_s == pytest.approx(10, abs=1.0)
        assert counts["GLOBAL_POSITION_INT"] / span_s == pytest.approx(3, abs=0.6)
        assert counts["HOME_POSITION"] / span_s == pytest.approx(1, abs=0.4)
        for name in ("BATTERY_STATUS", "HOME_POSITION", "SYS_STATUS", "VFR_HUD", "RAW_IMU", "SERVO_OUTPUT_RAW",
                     "EXTENDED_SYS_STATE", "SYSTEM_TIME", "MISSION_CURRENT"):
            assert counts[name] > 0, name
    finally:
        q.close()
