"""MAVLink 2 signing: with a key, unsigned and wrongly signed packets are refused and counted, signed ones work
(pymavlink's own signing), the vehicle signs what it sends; SETUP_SIGNING; `swarm sim --signing-key FILE`."""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import pytest
from conftest import Gcs, Loop
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.mavlink.endpoint import SigningKeyError, load_signing_key
from autopilot.modes import Mode

KEY = hashlib.sha256(b"swarm test key").digest()
OTHER = hashlib.sha256(b"not the key").digest()
EPOCH = 1420070400


def signer(key: bytes, sysid: int = 255, link_id: int = 1) -> mav.MAVLink:
    g = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
    g.signing.secret_key, g.signing.sign_outgoing, g.signing.link_id = key, True, link_id
    g.signing.timestamp = int((time.time() - EPOCH) * 1e5)
    return g


@pytest.fixture
def signed_loop() -> Loop:
    lp = Loop(1, signing_key=KEY)
    yield lp
    lp.close()


def arm_cmd(g: mav.MAVLink, mode: int = Mode.GUIDED) -> mav.MAVLink_message:
    return g.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, mode, 0, 0, 0, 0, 0)


def test_unsigned_and_wrongly_signed_refused_and_counted(signed_loop: Loop) -> None:
    lp = signed_loop
    c = lp.cursor()
    lp.send(arm_cmd(lp.gcs))                                  # unsigned
    lp.send(arm_cmd(signer(OTHER)), gcs=signer(OTHER))        # signed with another key
    lp.send(lp.gcs.param_set_encode(1, 1, b"RTL_ALT", 900, mav.MAV_PARAM_TYPE_REAL32))
    lp.run(0.6)
    assert lp.after(c, "COMMAND_ACK") == [] and lp.after(c, "PARAM_VALUE") == []
    assert lp.ap().mode == Mode.STABILIZE and lp.ap().params["RTL_ALT"] != 900
    assert lp.ep().drops["unsigned"] == 2 and lp.ep().drops["bad_signature"] == 1
    assert lp.last("SYS_STATUS").errors_comm == 3
    g = signer(KEY)
    c = lp.cursor()
    lp.send(arm_cmd(g), gcs=g)
    acks = lp.after(c, "COMMAND_ACK")
    assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED] and lp.ap().mode == Mode.GUIDED
    # a replay of an old signed frame (same link, older timestamp) is refused
    old = signer(KEY)
    old.signing.timestamp -= 10_000
    lp.send(old.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, Mode.LOITER, 0, 0, 0, 0, 0), gcs=old)
    assert lp.ap().mode == Mode.GUIDED and lp.ep().drops["bad_signature"] == 2


def test_vehicle_signs_what_it_sends(signed_loop: Loop) -> None:
    lp = signed_loop
    lp.run(1.1)
    hb = lp.last("HEARTBEAT")
    assert hb._header.incompat_flags & mav.MAVLINK_IFLAG_SIGNED
    checker = mav.MAVLink(None)
    checker.signing.secret_key = KEY
    checker.signing.timestamp = 0
    assert checker.decode(bytearray(hb.get_msgbuf())).get_type() == "HEARTBEAT"
    wrong = mav.MAVLink(None)
    wrong.signing.secret_key = OTHER
    with pytest.raises(mav.MAVError):
        wrong.decode(bytearray(hb.get_msgbuf()))


def test_radio_status_allowed_unsigned_and_heartbeats_not(signed_loop: Loop) -> None:
    lp = signed_loop
    lp.send(lp.gcs.radio_status_encode(200, 190, 100, 90, 80, 0, 0))
    assert sum(lp.ep().drops.values()) == 0
    g = signer(KEY)
    lp.send(g.param_set_encode(1, 1, b"FS_GCS_ENABLE", 1, mav.MAV_PARAM_TYPE_REAL32), gcs=g)
    lp.send(g.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0), gcs=g)
    for _ in range(7):                                         # an unsigned GCS keeps "talking"
        lp.send(lp.gcs.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        lp.run(1.0)
    assert "GCS Failsafe" in lp.texts()


def test_setup_signing(loop: Loop) -> None:
    g = loop.gcs
    loop.send(g.setup_signing_encode(1, 1, list(KEY), int((time.time() - EPOCH) * 1e5)))
    assert loop.ep().signing_key == KEY and "Signing: key set" in loop.texts()
    loop.send(arm_cmd(g))
    assert loop.ap().mode == Mode.STABILIZE                   # unsigned now refused
    s = signer(KEY)
    loop.send(s.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), gcs=s)
    assert loop.ap().armed
    loop.run(0.1)
    loop.send(s.setup_signing_encode(1, 1, [0] * 32, 0), gcs=s)   # refused while armed
    loop.run(0.1)
    assert loop.ep().signing_key == KEY and "Signing: refused while armed" in loop.texts()
    loop.send(s.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0), gcs=s)
    loop.send(s.setup_signing_encode(1, 1, [0] * 32, 0), gcs=s)   # an all-zero key turns signing off
    assert loop.ep().signing_key is None
    loop.send(arm_cmd(g))
    assert loop.ap().mode == Mode.GUIDED


def test_load_signing_key(tmp_path: Path) -> None:
    hexfile = tmp_path / "k.hex"
    hexfile.write_text(KEY.hex() + "\n")
    assert load_signing_key(hexfile) == KEY
    phrase = tmp_path / "k.txt"
    phrase.write_text("swarm test key\n")                       # MAVProxy `signing setup` passphrase -> SHA-256
    assert load_signing_key(phrase) == KEY
    for bad in (tmp_path / "missing", tmp_path / "empty"):
        if bad.name == "empty":
            bad.write_text("  \n")
        with pytest.raises(SigningKeyError):
            load_signing_key(bad)


def test_cli_signing_key_with_pymavlink_signing(sim_process, gcs_factory, tmp_path: Path) -> None:
    keyfile = tmp_path / "swarm.key"
    keyfile.write_text("swarm test key\n")
    sim = sim_process(1, speedup=5, extra=["--signing-key", str(keyfile)])
    unsigned: Gcs = gcs_factory(sim.udp())
    assert unsigned.wait("HEARTBEAT", timeout=10)              # signed frames still parse without the key
    assert unsigned.command(mav.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED, timeout=1.5) is None
    unsigned.close()
    g: Gcs = gcs_factory(sim.udp())
    g.conn.setup_signing(KEY, sign_outgoing=True)
    hb = g.wait("HEARTBEAT", timeout=10)
    assert hb and hb._signed                                    # checked against our key by pymavlink
    assert g.set_mode("GUIDED")
    ack = g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    s = g.wait("SYS_STATUS", lambda m: m.errors_comm >= 1, timeout=5)
    assert s is not None                                        # the unsigned command was counted
    out = sim.stop()
    assert "unsigned" in out                                    # and logged
