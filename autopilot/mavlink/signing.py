"""MAVLink 2 message signing for one vehicle (see docs/signing.md).

One stream table per vehicle, shared by all its links and keyed as the MAVLink 2 signing spec says:
(link id, system id, component id) -> the last timestamp accepted on that stream. The HMAC is checked here
(SHA-256 over key + frame up to the signature, first 6 bytes), before any state changes, so a forged frame
moves no timestamp. A new stream must be stamped no earlier than the vehicle's signing clock minus
NEW_STREAM_WINDOW_S, and never before the vehicle started (or before the newest timestamp persisted by an
earlier run), so frames captured earlier cannot be replayed from a new port, link or stream.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

log = logging.getLogger("swarm.mavlink")

SIGNING_EPOCH_UNIX_S = 1420070400     # signing timestamps count 10 us ticks from 2015-01-01 00:00 UTC
TICKS_PER_S = 100_000
KEY_BYTES = 32
NEW_STREAM_WINDOW_S = 10.0            # how far behind the vehicle's clock a new stream's first frame may be
MAX_STREAMS = 64                      # streams kept per vehicle; stale ones are forgotten first, then refused
STATE_SAVE_INTERVAL_S = 10.0          # wall seconds between saves of the newest timestamp while running
UNSIGNED_ALLOWED = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_RADIO})   # as ArduPilot
_SIGNATURE_BYTES = 13                 # link id (1), timestamp (6, little-endian), signature (6)
_MIN_SIGNED_FRAME = 10 + 2 + _SIGNATURE_BYTES

StreamKey = tuple[int, int, int]      # (link id, system id, component id)


class SigningError(ValueError):
    """A signing key or signing state file that cannot be used (the message names the file and why)."""

    user_error = True      # swarm_cli prints it as one line, exit 2


SigningKeyError = SigningError


def wall_ticks() -> int:
    """Now on the host's clock, in signing ticks."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)


def check_key(key: bytes, where: str = "signing key") -> bytes:
    """`key` if it is a usable 32-byte key; SigningError otherwise (all zero means 'no signing' in MAVLink)."""
    if len(key) != KEY_BYTES:
        raise SigningError(f"{where}: must be {KEY_BYTES} bytes, got {len(key)}")
    if not any(key):
        raise SigningError(f"{where}: the key is all zero, which MAVLink reads as 'signing off'")
    return key


def load_signing_key(path: str | Path) -> bytes:
    """Read a key file: 64 hex characters (the raw 32-byte key) or a one-line passphrase, whose SHA-256 is the
    key (as MAVProxy's `signing setup PASSPHRASE` makes it). Anything else is a SigningError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise SigningError(f"{path}: signing key file not found")
    try:
        text = path.read_bytes().decode("utf-8").strip()
    except UnicodeDecodeError:
        raise SigningError(f"{path}: signing key file is not text; expected 64 hex characters or a "
                           "passphrase") from None
    except OSError as exc:
        raise SigningError(f"{path}: cannot read signing key file: {exc.strerror}") from None
    if not text:
        raise SigningError(f"{path}: signing key file is empty")
    if "\n" in text or "\r" in text:
        raise SigningError(f"{path}: signing key file has more than one line; expected 64 hex characters "
                           "or a one-line passphrase")
    hexdigits = set("0123456789abcdefABCDEF")
    if len(text) == 2 * KEY_BYTES:
        bad = next((i for i, c in enumerate(text) if c not in hexdigits), None)
        if bad is not None:
            raise SigningError(f"{path}: 64 characters but not a hex key (character {bad + 1} is "
                               f"{text[bad]!r}); a passphrase must not be 64 characters long")
        return check_key(bytes.fromhex(text), str(path))
    if len(text) >= KEY_BYTES and set(text) <= hexdigits:
        raise SigningError(f"{path}: looks like a hex key but has {len(text)} hex digits, need 64")
    return hashlib.sha256(text.encode()).digest()


class VehicleSigning:
    """The signing state of one vehicle: its key, its stream table and its signing clock.

    `outgoing` is the pymavlink signing state the vehicle signs its own frames with; its timestamp is kept at
    or above the vehicle's clock. `state_path` (optional) persists the newest timestamp across runs."""

    def __init__(self, outgoing: mav.MAVLinkSigning, key: bytes | None = None,
                 state_path: str | Path | None = None) -> None:
        self.outgoing = outgoing
        self.state_path = Path(state_path) if state_path is not None else None
        self.streams: dict[StreamKey, int] = {}
        self.key: bytes | None = None
        stored, clean = self._load_state()
        margin = 0 if clean else int(STATE_SAVE_INTERVAL_S * TICKS_PER_S)   # a crash loses up to one interval
        self.start_floor = max(wall_ticks(), stored + margin + 1 if stored else 0)   # nothing earlier is new
        self.newest = self.start_floor              # the newest timestamp accepted (or the start floor)
        self._saved = stored
        self._last_save_s = time.monotonic()
        self._save_failed = False
        self.outgoing.timestamp = max(self.outgoing.timestamp, self.clock())
        self.set_key(key)

    @property
    def active(self) -> bool:
        return self.key is not None

    def set_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """Sign with `key` and require it on incoming frames (None: signing off)."""
        self.key = None if key is None else check_key(bytes(key))
        self.outgoing.secret_key = self.key
        self.outgoing.sign_outgoing = self.key is not None
        self.newest = max(self.newest, int(initial_timestamp))
        self.outgoing.timestamp = max(self.outgoing.timestamp, self.clock())

    def clock(self) -> int:
        """The vehicle's signing clock: the host clock, or the newest timestamp accepted if that is later."""
        return max(wall_ticks(), self.newest)

    def new_stream_floor(self) -> int:
        return max(self.start_floor, self.clock() - int(NEW_STREAM_WINDOW_S * TICKS_PER_S))

    # ---- incoming -------------------------------------------------------------------------------
    def check(self, frame: bytes, src_system: int, src_component: int, msg_id: int) -> str | None:
        """None if the frame is acceptable (and its stream's timestamp is then advanced), else the drop reason:
        unsigned, bad_signature, replay (not newer than its stream), stale (a new stream stamped too early),
        too_many_streams. A no-op with signing off."""
        if self.key is None:
            return None
        signed = len(frame) >= _MIN_SIGNED_FRAME and frame[0] == mav.PROTOCOL_MARKER_V2 \
            and frame[2] & mav.MAVLINK_IFLAG_SIGNED
        if not signed:
            return None if msg_id in UNSIGNED_ALLOWED else "unsigned"
        expected = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, frame[-6:]):
            return None if msg_id in UNSIGNED_ALLOWED else "bad_signature"
        stream = (frame[-_SIGNATURE_BYTES], src_system, src_component)
        timestamp = int.from_bytes(frame[-12:-6], "little")
        last = self.streams.get(stream)
        if last is not None:
            if timestamp <= last:
                return "replay"
        else:
            if timestamp < self.new_stream_floor():
                return "stale"
            if len(self.streams) >= MAX_STREAMS and not self._forget_stale_streams():
                return "too_many_streams"
        self.streams[stream] = timestamp
        if timestamp > self.newest:
            self.newest = timestamp
        if timestamp > self.outgoing.timestamp:
            self.outgoing.timestamp = timestamp     # our next frame is stamped at least this late (the spec)
        return None

    def _forget_stale_streams(self) -> bool:
        """Forget streams last heard before the new-stream floor: a replay on them would be refused as stale
        anyway. True if room was made."""
        floor = self.new_stream_floor()
        for stream in [s for s, t in self.streams.items() if t < floor]:
            del self.streams[stream]
        return len(self.streams) < MAX_STREAMS

    # ---- SETUP_SIGNING ------------------------------------------------------------------------------
    def setup(self, key: bytes, initial_timestamp: int) -> tuple[bool, str]:
        """Act on a SETUP_SIGNING that passed `check` (so, with signing on, it was signed with our key).
        Returns (done, STATUSTEXT)."""
        if self.key is None:
            return False, "Signing: refused, start with --signing-key"
        if not any(key):
            if initial_timestamp != 0:
                return False, "Signing: refused, all-zero key"
            self.set_key(None)
            return True, "Signing: disabled"
        self.set_key(key, initial_timestamp)
        return True, "Signing: key set"

    # ---- the clock and its persistence ----------------------------------------------------------------
    def tick(self) -> None:
        """Keep the outgoing timestamp on the clock; save the newest timestamp now and then (without a key,
        nothing: set_key starts the clock)."""
        if self.key is None:
            return
        clock = self.clock()
        if self.outgoing.timestamp < clock:
            self.outgoing.timestamp = clock
        if self.state_path is not None and self.key is not None and self.newest > self._saved \
                and time.monotonic() - self._last_save_s >= STATE_SAVE_INTERVAL_S:
            self._save_state(clean=False)

    def close(self) -> None:
        """Save the newest timestamp, marked as a clean stop."""
        if self.state_path is not None and self.key is not None:
            self._save_state(clean=True)

    def _load_state(self) -> tuple[int, bool]:
        """(newest timestamp, saved at a clean stop) from `state_path`, (0, True) if there is none."""
        path = self.state_path
        if path is None or not path.exists():
            return 0, True
        try:
            data = json.loads(path.read_text())
            timestamp, clean = data["timestamp"], data["clean"]
        except (OSError, UnicodeDecodeError, ValueError, TypeError, KeyError) as exc:
            raise SigningError(f"{path}: unreadable signing state ({exc}); delete it to start a fresh signing "
                               "clock") from None
        if not isinstance(timestamp, int) or isinstance(timestamp, bool) or not 0 <= timestamp < 1 << 48 \
                or not isinstance(clean, bool):
            raise SigningError(f"{path}: signing state needs an integer 'timestamp' (0..2^48) and a boolean "
                               "'clean'; delete it to start a fresh signing clock")
        return timestamp, clean

    def _save_state(self, clean: bool) -> None:
        assert self.state_path is not None
        self._last_save_s = time.monotonic()
        newest = self.clock()
        tmp = self.state_path.with_name(self.state_path.name + ".tmp")
        try:
            self.state_path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps({"timestamp": newest, "clean": clean}) + "\n")
            tmp.replace(self.state_path)
        except OSError as exc:
            if not self._save_failed:
                log.warning("%s: cannot save the signing clock (%s); replays of frames stamped ahead of the "
                            "host clock may be accepted after a restart", self.state_path, exc)
            self._save_failed = True
            return
        self._saved = newest
        self._save_failed = False
