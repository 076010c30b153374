"""MAVLink 2 signing: with a key, unsigned and wrongly signed packets are refused and counted, signed ones work
(pymavlink's own signing), the vehicle signs what it sends; SETUP_SIGNING; `swarm sim --signing-key FILE`; the
replay and takeover attacks of issue 13, each with real pymavlink senders on loopback sockets."""

from __future__ import annotations

import hashlib
import json
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import Gcs, Loop, ThreadedSim, wait_until
from pymavlink.dialects.v20 import ardupilotmega as mav
from test_mavlink_client_mavproxy import MAVPROXY, MavProxy

from autopilot.mavlink.endpoint import SigningKeyError, load_signing_key
from autopilot.mavlink.signing import MAX_STREAMS, NEW_STREAM_WINDOW_S, TICKS_PER_S, VehicleSigning
from autopilot.modes import Mode
from sitl_runner.server import SimConfig, SwarmServer
from swarm_cli.main import main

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
    # a frame older than the last one on its stream (same link id, sysid, compid) is refused as a replay
    old = signer(KEY)
    old.signing.timestamp -= 10_000
    lp.send(old.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, Mode.LOITER, 0, 0, 0, 0, 0), gcs=old)
    assert lp.ap().mode == Mode.GUIDED and lp.ep().drops["replay"] == 1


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


def test_setup_signing_needs_a_signed_request(signed_loop: Loop) -> None:
    """With a key, SETUP_SIGNING must be signed with it (ArduPilot on a non-USB link); it is refused while
    armed; a signed all-zero key with timestamp 0 turns signing off, and then SETUP_SIGNING is refused."""
    lp = signed_loop
    lp.send(lp.gcs.setup_signing_encode(1, 1, list(OTHER), int((time.time() - EPOCH) * 1e5)))   # unsigned
    assert lp.ep().signing_key == KEY and lp.ep().drops["unsigned"] == 1
    s = signer(KEY)
    lp.send(s.setup_signing_encode(1, 1, list(OTHER), int((time.time() - EPOCH) * 1e5)), gcs=s)
    assert lp.ep().signing_key == OTHER and "Signing: key set" in lp.texts()
    lp.send(arm_cmd(s), gcs=s)                                 # the old key is refused now
    assert lp.ap().mode == Mode.STABILIZE and lp.ep().drops["bad_signature"] == 1
    s = signer(OTHER)
    lp.send(s.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), gcs=s)
    assert lp.ap().armed
    lp.run(0.1)
    lp.send(s.setup_signing_encode(1, 1, [0] * 32, 0), gcs=s)   # refused while armed
    lp.run(0.1)
    assert lp.ep().signing_key == OTHER and "Signing: refused while armed" in lp.texts()
    lp.send(s.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0), gcs=s)
    assert not lp.ap().armed
    lp.send(s.setup_signing_encode(1, 1, [0] * 32, 5), gcs=s)   # all-zero key with a timestamp: not a key
    assert lp.ep().signing_key == OTHER and "Signing: refused, all-zero key" in lp.texts()
    lp.send(s.setup_signing_encode(1, 1, [0] * 32, 0), gcs=s)   # all-zero key and timestamp: signing off
    assert lp.ep().signing_key is None and "Signing: disabled" in lp.texts()
    lp.send(arm_cmd(lp.gcs))
    assert lp.ap().mode == Mode.GUIDED                        # unsigned accepted again
    lp.send(lp.gcs.setup_signing_encode(1, 1, list(KEY), int((time.time() - EPOCH) * 1e5)))
    assert lp.ep().signing_key is None and "Signing: refused, start with --signing-key" in lp.texts()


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


@pytest.mark.parametrize(("content", "why"), [
    ("00" * 32 + "\n", "all zero"),
    (b"\x00\xff" * 16, "not text"),
    ("swarm test key\nsecond line\n", "more than one line"),
    (KEY.hex()[:-1] + "g\n", "not a hex key (character 64 is 'g')"),
    (KEY.hex()[:-2] + "\n", "has 62 hex digits, need 64"),
])
def test_bad_key_files_are_refused_naming_the_file(tmp_path: Path, content: str | bytes, why: str) -> None:
    """An all-zero key used to turn signing off without a word; it and malformed keys are start-up errors."""
    keyfile = tmp_path / "swarm.key"
    if isinstance(content, bytes):
        keyfile.write_bytes(content)
    else:
        keyfile.write_text(content)
    with pytest.raises(SigningKeyError) as err:
        load_signing_key(keyfile)
    assert str(keyfile) in str(err.value) and why in str(err.value)


def test_all_zero_key_is_a_start_up_error(capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    keyfile = tmp_path / "zero.key"
    keyfile.write_text("0" * 64 + "\n")
    code = main(["sim", "--signing-key", str(keyfile), "--udp-base", "0", "--tcp-base", "0",
                 "--param-dir", "", "--duration", "1"])
    err = capsys.readouterr().err
    assert code == 2 and f"{keyfile}: the key is all zero" in err and "Traceback" not in err
    with pytest.raises(SigningKeyError):                       # and the same for a key given in code
        SwarmServer(SimConfig(vehicles=1, speedup=0, udp_base=0, tcp_base=0, param_dir=None,
                              signing_key=bytes(32)))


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


# ---- attacks on signing, with real pymavlink senders on loopback sockets ---------------------------
def now_ticks(offset_s: float = 0.0) -> int:
    return int((time.time() + offset_s - EPOCH) * TICKS_PER_S)


class Sender:
    """A pymavlink MAVLink 2 sender on its own loopback UDP socket (so its own source port)."""

    def __init__(self, to: tuple[str, int], key: bytes | None = KEY, sysid: int = 255, compid: int = 190,
                 link_id: int = 1, offset_s: float = 0.0) -> None:
        self.to = to
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.mav.signing.secret_key, self.mav.signing.sign_outgoing = key, True
            self.mav.signing.link_id, self.mav.signing.timestamp = link_id, now_ticks(offset_s)

    def send(self, msg: mav.MAVLink_message) -> bytes:
        frame = bytes(msg.pack(self.mav))
        self.sock.sendto(frame, self.to)
        return frame

    def send_raw(self, frame: bytes) -> None:
        self.sock.sendto(frame, self.to)

    def param_set(self, name: str, value: float) -> bytes:
        return self.send(self.mav.param_set_encode(1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32))

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def senders() -> Iterator[Callable[..., Sender]]:
    made: list[Sender] = []

    def make(*args: Any, **kw: Any) -> Sender:
        made.append(Sender(*args, **kw))
        return made[-1]
    yield make
    for s in made:
        s.close()


def vehicle_udp(sim: ThreadedSim, i: int = 0) -> tuple[str, int]:
    return sim.server.udp[i].sock.getsockname()


def param_becomes(sim: ThreadedSim, name: str, value: float, timeout_s: float = 3.0) -> bool:
    return bool(wait_until(lambda: sim.server.endpoints[0].ap.params[name] == value, timeout_s))


def dropped(sim: ThreadedSim, reason: str, at_least: int = 1, timeout_s: float = 3.0) -> bool:
    return bool(wait_until(lambda: sim.server.endpoints[0].drops[reason] >= at_least, timeout_s))


def test_replay_from_a_new_udp_port_refused(threaded_sim, senders) -> None:
    sim = threaded_sim(1, signing_key=KEY)
    gcs = senders(vehicle_udp(sim))
    captured = gcs.param_set("RTL_ALT", 900)
    assert param_becomes(sim, "RTL_ALT", 900)
    gcs.param_set("RTL_ALT", 1500)
    assert param_becomes(sim, "RTL_ALT", 1500)
    attacker = senders(vehicle_udp(sim), key=None)             # a new source port, no key
    attacker.send_raw(captured)
    assert dropped(sim, "replay")
    assert sim.server.endpoints[0].ap.params["RTL_ALT"] == 1500


def test_replay_on_another_link_refused(threaded_sim, senders) -> None:
    """One stream table for the vehicle: a frame first heard on UDP is a replay on TCP."""
    sim = threaded_sim(1, signing_key=KEY)
    gcs = senders(vehicle_udp(sim))
    captured = gcs.param_set("RTL_ALT", 900)
    assert param_becomes(sim, "RTL_ALT", 900)
    gcs.param_set("RTL_ALT", 1500)
    assert param_becomes(sim, "RTL_ALT", 1500)
    with socket.create_connection(("127.0.0.1", sim.ports[0].tcp_port), timeout=5) as tcp:
        tcp.sendall(captured)
        assert dropped(sim, "replay")
    assert sim.server.endpoints[0].ap.params["RTL_ALT"] == 1500


def test_old_signed_frames_from_new_streams_refused(threaded_sim, senders) -> None:
    """A signed frame the vehicle never saw, stamped 30 s ago (before the vehicle started), is refused on a
    new port and a new stream; one stamped now is accepted."""
    sim = threaded_sim(1, signing_key=KEY)
    old = senders(vehicle_udp(sim), compid=191, offset_s=-30.0)
    old.param_set("RTL_ALT", 700)
    assert dropped(sim, "stale")
    fresh = senders(vehicle_udp(sim), compid=192)
    fresh.param_set("RTL_ALT", 800)
    assert param_becomes(sim, "RTL_ALT", 800)
    assert sim.server.endpoints[0].drops["stale"] == 1


def test_replay_after_junk_sources_evict_the_gcs_parser_refused(threaded_sim, senders) -> None:
    sim = threaded_sim(1, signing_key=KEY)
    ep = sim.server.endpoints[0]
    gcs = senders(vehicle_udp(sim))
    captured = gcs.param_set("RTL_ALT", 900)
    assert param_becomes(sim, "RTL_ALT", 900)
    gcs.param_set("RTL_ALT", 1500)
    assert param_becomes(sim, "RTL_ALT", 1500)
    gcs_source = f"udp:127.0.0.1:{gcs.port}"
    assert gcs_source in ep.parsers
    for _ in range(70):                                         # more junk sources than parsers kept
        junk = senders(vehicle_udp(sim), key=None)
        junk.send_raw(b"junk")
    assert wait_until(lambda: gcs_source not in ep.parsers and ep.drops["garbage"] >= 70, 5.0)
    gcs.send_raw(captured)                                      # the replay on the GCS's own port
    assert dropped(sim, "replay")
    assert ep.ap.params["RTL_ALT"] == 1500


def test_forged_far_future_frame_does_not_block_the_gcs(threaded_sim, senders) -> None:
    """A frame with the GCS's stream id and a timestamp years ahead but a bad HMAC, sent from the GCS's own
    address, is refused and moves no timestamp: the real GCS keeps control."""
    sim = threaded_sim(1, signing_key=KEY)
    gcs = senders(vehicle_udp(sim))
    gcs.param_set("RTL_ALT", 900)
    assert param_becomes(sim, "RTL_ALT", 900)
    forger = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    forger.signing.secret_key, forger.signing.sign_outgoing = OTHER, True
    forger.signing.link_id, forger.signing.timestamp = 1, now_ticks(3 * 365 * 86400.0)
    gcs.send_raw(bytes(forger.param_set_encode(1, 1, b"RTL_ALT", 100, mav.MAV_PARAM_TYPE_REAL32).pack(forger)))
    assert dropped(sim, "bad_signature")
    gcs.param_set("RTL_ALT", 1200)
    assert param_becomes(sim, "RTL_ALT", 1200)


def test_unsigned_setup_signing_without_a_key_refused(threaded_sim, senders, gcs_factory) -> None:
    """With no key, a peer's SETUP_SIGNING cannot turn signing on and lock the GCS out."""
    sim = threaded_sim(1)
    g: Gcs = gcs_factory(sim.udp())
    assert g.wait("HEARTBEAT", timeout=10)
    attacker = senders(vehicle_udp(sim), key=None)
    attacker.send(attacker.mav.setup_signing_encode(1, 1, list(OTHER), now_ticks()))
    text = g.wait("STATUSTEXT", lambda m: m.text.startswith("Signing"), timeout=5)
    assert text is not None and "refused" in text.text
    assert sim.server.endpoints[0].signing_key is None
    ack = g.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.GUIDED)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED        # the GCS is not locked out


def test_signing_clock_persists_so_a_restart_does_not_reopen_replays(threaded_sim, senders, gcs_factory,
                                                                      tmp_path: Path) -> None:
    """A GCS whose clock runs 5 min ahead signs a PARAM_SET; after the sim restarts (same --param-dir) that
    frame is stale, not a new stream. A pymavlink GCS that listens first takes the vehicle's clock and works."""
    pdir = tmp_path / "params"
    sim = threaded_sim(1, signing_key=KEY, param_dir=str(pdir))
    ahead = senders(vehicle_udp(sim), offset_s=300.0)
    captured = ahead.param_set("RTL_ALT", 900)
    assert param_becomes(sim, "RTL_ALT", 900)
    sim.close()
    state = json.loads((pdir / "vehicle1.signing.json").read_text())
    assert state["clean"] and state["timestamp"] >= int.from_bytes(captured[-12:-6], "little")
    sim2 = threaded_sim(1, signing_key=KEY, param_dir=str(pdir))
    ep = sim2.server.endpoints[0]
    ep.ap.params.set("RTL_ALT", 1500)
    senders(vehicle_udp(sim2), key=None).send_raw(captured)
    assert wait_until(lambda: ep.drops["stale"] >= 1, 3.0)
    assert ep.ap.params["RTL_ALT"] == 1500
    g: Gcs = gcs_factory(sim2.udp())
    g.conn.setup_signing(KEY, sign_outgoing=True)
    assert g.wait("HEARTBEAT", lambda m: m._signed, timeout=10)
    ack = g.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.GUIDED)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED


def test_bad_signing_state_file_is_a_start_up_error(tmp_path: Path) -> None:
    pdir = tmp_path / "params"
    pdir.mkdir()
    (pdir / "vehicle1.signing.json").write_text("{not json")
    with pytest.raises(SigningKeyError, match="vehicle1.signing.json: unreadable signing state"):
        SwarmServer(SimConfig(vehicles=1, speedup=0, udp_base=0, tcp_base=0, param_dir=str(pdir),
                              signing_key=KEY))


def signed_frame(key: bytes, ts: int, compid: int = 190, link_id: int = 1) -> bytes:
    g = mav.MAVLink(None, srcSystem=255, srcComponent=compid)
    g.signing.secret_key, g.signing.sign_outgoing, g.signing.link_id, g.signing.timestamp = key, True, link_id, ts
    return bytes(g.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(g))


def check(vs: VehicleSigning, frame: bytes, compid: int = 190) -> str | None:
    return vs.check(frame, 255, compid, mav.MAVLINK_MSG_ID_HEARTBEAT)


def test_new_stream_window_and_stream_table_limit() -> None:
    """On a vehicle that has run for a minute: a new stream may start up to NEW_STREAM_WINDOW_S behind the
    clock; the table holds MAX_STREAMS streams, forgets stale ones to make room, else refuses new ones."""
    vs = VehicleSigning(mav.MAVLinkSigning(), KEY)
    vs.start_floor -= 60 * TICKS_PER_S                       # as if started a minute ago
    window = int(NEW_STREAM_WINDOW_S * TICKS_PER_S)
    assert check(vs, signed_frame(KEY, now_ticks() - window // 2, compid=1), compid=1) is None
    assert check(vs, signed_frame(KEY, now_ticks() - 2 * window, compid=2), compid=2) == "stale"
    assert check(vs, signed_frame(OTHER, now_ticks(), compid=3), compid=3) == "bad_signature"
    assert len(vs.streams) == 1
    for c in range(10, 10 + MAX_STREAMS - 1):
        assert check(vs, signed_frame(KEY, now_ticks(), compid=c), compid=c) is None
    assert len(vs.streams) == MAX_STREAMS
    assert check(vs, signed_frame(KEY, now_ticks(), compid=200), compid=200) == "too_many_streams"
    vs.newest = now_ticks(3 * NEW_STREAM_WINDOW_S)          # a key holder moved the clock ahead: all stale now
    assert check(vs, signed_frame(KEY, now_ticks(3 * NEW_STREAM_WINDOW_S), compid=200), compid=200) is None
    assert list(vs.streams) == [(1, 255, 200)]


@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py is not installed in this environment")
def test_mavproxy_signs_and_rotates_the_key(sim_process, gcs_factory, tmp_path: Path) -> None:
    """MAVProxy with `signing key PASSPHRASE` commands a vehicle started with that passphrase; its `signing setup
    NEWPASS` (sent signed with the old key) moves the vehicle to the new key, and the old key is refused."""
    keyfile = tmp_path / "swarm.key"
    keyfile.write_text("swarmpass\n")
    sim = sim_process(1, speedup=5, extra=["--signing-key", str(keyfile)])
    observer: Gcs = gcs_factory(sim.tcp())                        # no key: reads signed frames, cannot command
    assert observer.wait("HEARTBEAT", lambda m: m._header.incompat_flags & mav.MAVLINK_IFLAG_SIGNED, timeout=10)
    mp = MavProxy(sim.udp())
    try:
        mp.expect(r"Detected vehicle 1:1", 30)
        mark = mp.send("signing key swarmpass")
        mp.expect(r"Setup signing key", 5, mark)
        mp.expect(r"Received \d+ parameters", 20, mark)            # its signed PARAM_REQUEST_LIST was answered
        for passphrase, value in (("swarmpass", 900), ("newpass", 1100)):
            if passphrase == "newpass":
                mp.send("signing setup newpass")
                text = observer.wait("STATUSTEXT", lambda m: m.text.startswith("Signing"), timeout=5)
                assert text is not None and text.text == "Signing: key set"
            mp.send(f"param set RTL_ALT {value}")
            echo = observer.wait("PARAM_VALUE", lambda m: m.param_id == "RTL_ALT" and m.param_index == 65535, 5)
            assert echo is not None and echo.param_value == value
        old: Gcs = gcs_factory(sim.tcp())
        old.conn.setup_signing(hashlib.sha256(b"swarmpass").digest(), sign_outgoing=True)
        old.mav.param_set_send(1, 1, b"RTL_ALT", 1300, mav.MAV_PARAM_TYPE_REAL32)
        assert observer.wait("SYS_STATUS", lambda m: m.errors_comm >= 1, timeout=5)
        assert observer.wait("PARAM_VALUE", lambda m: m.param_id == "RTL_ALT", timeout=1) is None
    finally:
        out = mp.close()
    assert "Traceback" not in out
