"""One vehicle's MAVLink endpoint: parses what arrives on its links, dispatches it to the
autopilot, and sends heartbeats, streams, replies and STATUSTEXTs, all on the sim clock.

Bad input never escapes: a malformed, unsigned, mistargeted or unknown packet is counted and
dropped (SYS_STATUS.errors_comm and a log line) and the vehicle flies on. Signing: autopilot.mavlink.signing.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.events import ArmingChanged, MissionCurrent, MissionItemReached, ModeChanged, Severity, StatusText
from autopilot.mavlink.commands import handle_command
from autopilot.mavlink.fastpack import packs_directly, send_all
from autopilot.mavlink.links import RX_GCS, RX_MAVLINK, RX_NOTHING
from autopilot.mavlink.mission_service import MissionService
from autopilot.mavlink.param_service import ParamService
from autopilot.mavlink.setpoints import apply_global_int, apply_local_ned
from autopilot.mavlink.signing import SigningError, SigningKeyError, VehicleSigning, load_signing_key
from autopilot.mavlink.stream_kernel import SLOT_OF, StreamEncoder
from autopilot.mavlink.streams import GOLDEN, STREAM_IDS, StreamScheduler, StreamTable
from autopilot.mavlink.telemetry import SwarmSnapshot, TelemetryBuilder, VehicleView
from autopilot.modes import VehicleAutopilot

log = logging.getLogger("swarm.mavlink")
COMPONENT_ID = mav.MAV_COMP_ID_AUTOPILOT1
FTP_ACK, FTP_NAK, FTP_ERR_FILE_NOT_FOUND = 128, 129, 10
FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS = 1, 2
MAX_PARSERS = 64                       # per-peer parsers kept (oldest forgotten first)
MAX_DATAGRAM = 1472                    # bytes of MAVLink frames per UDP datagram (fits an Ethernet MTU)
DROP_LOG_INTERVAL_S = 1.0              # wall seconds between drop log lines per vehicle

__all__ = ["VehicleEndpoint", "SigningError", "SigningKeyError", "load_signing_key"]


class _Sink:
    """pymavlink writes packed frames to a file object; ours fans them out to the links.

    While the endpoint handles received bytes or runs its update, frames are collected and then sent packed
    several to a datagram (as ArduPilot does; every MAVLink parser reads a datagram as a byte stream): one
    sendto per burst instead of one per message, which on loopback is most of the cost of telemetry, since
    each send wakes the receiving GCS."""

    def __init__(self, endpoint: VehicleEndpoint) -> None:
        self.endpoint = endpoint
        self.batching = False
        self.frames: list[bytes] = []

    def write(self, frame: bytes) -> None:
        self.endpoint.tx_frames += 1
        if self.batching:
            self.frames.append(bytes(frame))
            return
        data = bytes(frame)
        for link in self.endpoint.links:
            link.send(data)

    def write_frames(self, frames: list[bytes]) -> None:
        """`write` for each of `frames` (autopilot.mavlink.fastpack.send_all)."""
        if self.batching:
            self.endpoint.tx_frames += len(frames)
            self.frames += frames
        else:
            for f in frames:
                self.write(f)

    def write_packed(self, packed: np.ndarray, lengths: np.ndarray) -> None:
        """`write` for len(lengths) frames back to back in `packed` (autopilot.mavlink.stream_kernel): one piece
        when they fit a datagram, else frame by frame (flush packs those into datagrams)."""
        self.endpoint.tx_frames += len(lengths)
        if len(packed) <= MAX_DATAGRAM:
            pieces = [packed.tobytes()]
        else:
            ends = np.cumsum(lengths).tolist()
            pieces = [packed[a:b].tobytes() for a, b in zip([0, *ends[:-1]], ends, strict=True)]
        if self.batching:
            self.frames += pieces
        else:
            for piece in pieces:
                self._deliver(piece)

    def flush(self) -> None:
        frames, self.frames = self.frames, []
        if len(frames) == 1 and len(frames[0]) <= MAX_DATAGRAM:     # the usual round: one packed piece
            self._deliver(frames[0])
            return
        if sum(map(len, frames)) <= MAX_DATAGRAM:
            if frames:
                self._deliver(b"".join(frames))
            return
        chunk: list[bytes] = []
        size = 0
        for f in frames:
            if chunk and size + len(f) > MAX_DATAGRAM:
                self._deliver(b"".join(chunk))
                chunk, size = [], 0
            chunk.append(f)
            size += len(f)
        if chunk:
            self._deliver(b"".join(chunk))

    def _deliver(self, data: bytes) -> None:
        for link in self.endpoint.links:
            link.send(data)


class VehicleEndpoint:
    """The MAVLink face of one VehicleAutopilot: sysid `sysid`, component 1, on every link in `links`.

    With `signing_key`, every link requires MAVLink 2 signing; `signing_state` (a file) keeps the signing clock
    across runs."""

    def __init__(self, ap: VehicleAutopilot, sysid: int, origin: tuple[float, float, float],
                 boot_unix_s: float | None = None, signing_key: bytes | None = None,
                 signing_state: str | Path | None = None, stream_phase: float | None = None,
                 stream_table: StreamTable | None = None, stream_row: int = 0) -> None:
        """stream_phase: where in the shortest default interval its default streams fall due (None: the golden-ratio
        phase of its sysid, which spreads a swarm's vehicles over the loop's ticks). stream_table: the swarm's
        schedules, this vehicle's being row `stream_row` (the runner finds a round's due streams in one call)."""
        self.ap, self.sysid, self.origin = ap, sysid, origin
        self.links: list = []
        self.tx_frames = 0
        self.sink = _Sink(self)
        self.m = mav.MAVLink(self.sink, srcSystem=sysid, srcComponent=COMPONENT_ID)
        self.parsers: dict[str, mav.MAVLink] = {}
        self.drops: Counter[str] = Counter()            # packets refused, by reason (SYS_STATUS.errors_comm)
        self.setpoints_rejected: Counter[str] = Counter()   # well-formed setpoints the autopilot ignored
        self.rx_messages = 0
        self.signing = VehicleSigning(self.m.signing, signing_key, signing_state)
        self.streams = StreamScheduler((sysid * GOLDEN) % 1.0 if stream_phase is None else stream_phase,
                                       stream_table, stream_row)
        self.telemetry = TelemetryBuilder(self.m, ap, *origin, boot_unix_s if boot_unix_s is not None else time.time())
        self.encoder = StreamEncoder(self.telemetry, origin)
        self._opened = False                    # begin_update opened the frame batch (end_update closes it)
        self.look_ahead_s = 0.0                 # sim s to the runner's next update of this vehicle (streams.due)
        self.params = ParamService(self.m, ap.params, self.say)
        self.missions = MissionService(self.m, ap, origin, self.say)
        self.queued: list[int] = []
        self.now_s = 0.0
        self.next_heartbeat_s = 0.0              # the first at once, then on the streams' phase (one datagram)
        self.heartbeat_phase_s = self.streams.earliest_s
        self.snapshot: SwarmSnapshot | None = None     # the swarm at the last update, this vehicle its row `row`
        self.row = 0
        self._view: VehicleView | None = None
        self._last_drop_log_s = -1e9      # monotonic time of the last drop log line
        self.on_statustext: Callable[[int, str], None] | None = None   # told of every STATUSTEXT sent

    # ---- outgoing ---------------------------------------------------------------------------
    def send(self, msg: mav.MAVLink_message) -> None:
        self.m.send(msg)

    def say(self, severity: Severity, text: str) -> None:
        """STATUSTEXT (MAV_SEVERITY, at most 50 characters)."""
        self.send(self.m.statustext_encode(severity, text[:50].encode()))
        if self.on_statustext is not None:
            self.on_statustext(severity, text[:50])

    def queue_message(self, msg_id: int) -> None:
        """Send one copy of a message at the next update (REQUEST_MESSAGE and friends)."""
        self.queued.append(msg_id)

    def _build(self, msg_id: int) -> list[mav.MAVLink_message]:
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self.telemetry.autopilot_version(self.sysid)]
        if self.view is None:
            return []
        return self.telemetry.build(msg_id, self.view)

    @property
    def view(self) -> VehicleView | None:
        """This vehicle at the last update (None before the first)."""
        return None if self.snapshot is None else self._view_of(self.snapshot, self.row)

    def _view_of(self, snapshot: SwarmSnapshot, row: int) -> VehicleView:
        """Row `row` of `snapshot` (the current update's), built once per update, only if a message needs it."""
        if self._view is None:
            self._view = snapshot.view(row)
        return self._view

    @property
    def signing_key(self) -> bytes | None:
        return self.signing.key

    def close(self) -> None:
        """Keep what must outlive the run (the signing clock)."""
        self.signing.close()

    # ---- incoming ---------------------------------------------------------------------------
    def count_link_drops(self, reason: str, n: int) -> None:
        """`n` packets a link lost before they reached the parser (e.g. "rx_overflow": the kernel dropped
        datagrams while the link was over its receive budget), counted like bad packets."""
        self._drop(reason, n)

    def _drop(self, reason: str, n: int = 1) -> None:
        self.drops[reason] += n
        self.telemetry.errors_comm = sum(self.drops.values())
        now = time.monotonic()
        if now - self._last_drop_log_s >= DROP_LOG_INTERVAL_S:
            self._last_drop_log_s = now
            log.warning("vehicle %d: dropped packets so far: %s", self.sysid, dict(self.drops))

    @staticmethod
    def _bad_data_reason(msg) -> str:
        reason = str(getattr(msg, "reason", "")).lower()
        if "prefix" in reason:
            return "garbage"
        if "crc" in reason:
            return "bad_crc"
        if "length" in reason:
            return "bad_length"
        return "bad_frame"

    def _parser_for(self, source: str) -> mav.MAVLink:
        parser = self.parsers.get(source)
        if parser is None:
            if len(self.parsers) >= MAX_PARSERS:
                del self.parsers[next(iter(self.parsers))]
            parser = mav.MAVLink(None, srcSystem=self.sysid, srcComponent=COMPONENT_ID)   # framing only: no key,
            parser.robust_parsing = True                      # signatures are checked by self.signing
            self.parsers[source] = parser
        return parser

    @staticmethod
    def _reset_parser(parser: mav.MAVLink) -> None:
        parser.buf, parser.buf_index = bytearray(), 0
        parser.expected_length = mav.HEADER_LEN_V1 + 2

    def _batch_begin(self) -> bool:
        """Start collecting outgoing frames; False if a batch is already open (nested call)."""
        if self.sink.batching:
            return False
        self.sink.batching = True
        return True

    def _batch_end(self) -> None:
        self.sink.batching = False
        self.sink.flush()

    def handle_bytes(self, data: bytes, source: str) -> int:
        """Feed raw bytes from one link/peer; never raises for bad input. Replies go out before it returns.
        Returns what they held, for the link's peer table (autopilot.mavlink.links): RX_GCS (a HEARTBEAT from
        MAV_GCS_SYSID among them), RX_MAVLINK (a message that passed framing and signing) or RX_NOTHING.

        Sources named "udp:..." carry whole datagrams: a frame cut short at the end of a datagram is
        dropped (counted "truncated") instead of swallowing the start of the next datagram."""
        opened = self._batch_begin()
        try:
            return self._handle_bytes(data, source)
        finally:
            if opened:
                self._batch_end()

    def _handle_bytes(self, data: bytes, source: str) -> int:
        parser = self._parser_for(source)
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:                      # pymavlink raises on some corruptions even in robust mode
            self._reset_parser(parser)
            self._drop("unparseable")
            return RX_NOTHING
        heard = RX_NOTHING
        if source.startswith("udp:") and parser.buf_len() > 0:
            self._reset_parser(parser)
            self._drop("truncated")
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self._drop(self._bad_data_reason(msg))
                continue
            if kind.startswith("UNKNOWN_"):
                self._drop("unknown_id")
                continue
            if self.signing.key is not None:
                refused = self.signing.check(msg.get_msgbuf(), msg.get_srcSystem(), msg.get_srcComponent(),
                                             msg.get_msgId())
                if refused:
                    self._drop(refused)
                    continue
            self.rx_messages += 1
            if heard != RX_GCS:
                heard = RX_GCS if (kind == "HEARTBEAT" and msg.get_srcSystem()
                                   == int(self.ap.params["MAV_GCS_SYSID"])) else RX_MAVLINK
            try:
                self.dispatch(msg)
            except Exception as exc:           # a handler bug must not take the vehicle down
                self._drop("handler_error")
                log.exception("vehicle %d: error handling %s: %s", self.sysid, kind, exc)
        return heard

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, COMPONENT_ID)

    def dispatch(self, msg) -> None:
        """Act on one well-formed message (heartbeats from anyone; the rest only if addressed to us)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.get_srcSystem() == int(self.ap.params["MAV_GCS_SYSID"]):
                self.ap.gcs_heartbeat()
            return
        if not self._for_us(msg):
            self._drop("wrong_target")
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            result = handle_command(self, msg)
            self.send(self.m.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                msg.get_srcComponent()))
        elif kind == "SET_MODE":
            if msg.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                ok, why = self.ap.set_mode(msg.custom_mode)
                if not ok:
                    self.say(Severity.WARNING, why)
        elif kind.startswith("PARAM_"):
            for reply in self.params.handle(msg):
                self.send(reply)
        elif kind.startswith("MISSION_"):
            for reply in self.missions.handle(msg, self.now_s):
                self.send(reply)
            if kind == "MISSION_SET_CURRENT":
                self.queue_message(mav.MAVLINK_MSG_ID_MISSION_CURRENT)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint_result(apply_local_ned(self.ap, msg))
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self._setpoint_result(apply_global_int(self.ap, msg, self.origin))
        elif kind == "REQUEST_DATA_STREAM":
            self.streams.set_group(msg.req_stream_id, float(msg.req_message_rate), bool(msg.start_stop), self.now_s)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.send(self.m.timesync_encode(int(self.now_s * 1e9), msg.ts1))
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(msg)
        elif kind == "SETUP_SIGNING":
            if self.ap.armed:                               # ArduPilot: "Won't setup signing when armed"
                self.say(Severity.WARNING, "Signing: refused while armed")
            else:
                done, text = self.signing.setup(bytes(msg.secret_key), int(msg.initial_timestamp))
                self.say(Severity.INFO if done else Severity.WARNING, text)

    def _send_compiled(self, slots: list[int]) -> None:
        """The messages of stream kernel `slots`, packed by autopilot.mavlink.stream_kernel."""
        m = self.m
        n, size = self.encoder.frames(slots, self.snapshot, self.row, m.seq, m.srcSystem, m.srcComponent)
        self.take_compiled(self.encoder.out[:size], self.encoder.lens[:n])

    def take_compiled(self, packed: np.ndarray, lengths: np.ndarray) -> None:
        """Frames the stream kernel packed for this vehicle from its current sequence number (len(lengths) of
        them back to back in `packed`): sent with this update, sequence numbers and counters advanced as
        pymavlink's send would."""
        m = self.m
        m.seq = (m.seq + len(lengths)) & 0xFF
        m.total_packets_sent += len(lengths)
        m.total_bytes_sent += len(packed)
        self.sink.write_packed(packed, lengths)

    def _setpoint_result(self, result: tuple[bool, str]) -> None:
        """A well-formed setpoint the autopilot refused (not GUIDED, not flying, bad values): counted apart from
        comm errors, since clients such as MAVSDK stream setpoints before switching to GUIDED."""
        if not result[0]:
            self.setpoints_rejected[result[1].split(":", 1)[0]] += 1
            log.debug("vehicle %d: setpoint ignored: %s", self.sysid, result[1])

    def _ftp_nak(self, msg) -> None:
        """Answer every MAVFTP request FileNotFound so MAVProxy and QGC fall back to the PARAM protocol."""
        payload = bytes(msg.payload)
        seq, session, opcode = struct.unpack_from("<HBB", payload)
        if opcode in (FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS):
            reply = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_ACK, 0, opcode, 0, 0, 0)
        else:
            reply = struct.pack("<HBBBBBBIB", (seq + 1) & 0xFFFF, session, FTP_NAK, 1, opcode, 0, 0, 0,
                                FTP_ERR_FILE_NOT_FOUND)
        body = list(reply) + [0] * (251 - len(reply))
        self.send(self.m.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), body))

    # ---- the endpoint tick --------------------------------------------------------------------
    def idle(self, now_s: float) -> bool:
        """Would `update` at `now_s` do nothing (no event, reply, heartbeat or stream due, no signing clock)? The
        runner then skips it, and building its view."""
        return (now_s + 1e-9 < self.next_heartbeat_s and now_s + 1e-9 < self.streams.earliest_s and not self.ap.events
                and not self.queued and not self.params.pending and self.missions.upload is None
                and self.signing.key is None)

    def update(self, snapshot: SwarmSnapshot, row: int) -> None:
        """Called by the runner on the sim clock, this vehicle being row `row` of `snapshot`: events, heartbeat,
        due streams, paced replies. The runner of a swarm splits it (begin_update, one stream kernel call for
        every vehicle of the round, take_compiled, end_update)."""
        slots = self.begin_update(snapshot, row)
        try:
            if slots:
                self._send_compiled(slots)
        finally:
            self.end_update()

    def begin_update(self, snapshot: SwarmSnapshot, row: int) -> list[int]:
        """`update` up to the state-derived streams: returns their stream kernel slots, for the caller to send
        (`take_compiled`) before `end_update`. Frames are held from here to `end_update`."""
        self._opened = self._batch_begin()
        try:
            return self._update(snapshot, row)
        except BaseException:
            self.end_update()
            raise

    def end_update(self) -> None:
        """The rest of `update`: queued messages, parameter and mission replies; then the frames go out."""
        try:
            self._replies()
        finally:
            if self._opened:
                self._batch_end()

    def streams_only(self, now_s: float) -> bool:
        """Is nothing owed at `now_s` but streams (no event, heartbeat, queued message, parameter or mission
        transfer, signing)? Then `plain_round` does this update in fewer steps. (`idle`'s conditions, written
        out there too: it runs for every vehicle at every round.)"""
        return not (self.ap.events or self.queued or self.params.pending or self.missions.upload is not None
                    or self.signing.key is not None or now_s + 1e-9 >= self.next_heartbeat_s
                    or not packs_directly(self.m))

    def plain_round(self, snapshot: SwarmSnapshot, row: int, due_columns: list[int]) -> list[int]:
        """`begin_update` for a round that `streams_only` found has nothing but streams, whose due messages the
        runner took from the stream table (`StreamTable.due_rows`: their columns): the stream kernel slots of
        those, for the caller to send with `take_compiled` (straight to the links). A due stream the kernel
        does not pack is built here, and then the round's frames are held until `end_update`, as in a whole one."""
        self.now_s, self.snapshot, self.row, self._view = snapshot.time_s, snapshot, row, None
        out: list = []
        slots = self._split_streams([STREAM_IDS[c] for c in due_columns], snapshot, row, True, out)
        if out:
            self._opened = self._batch_begin()
            try:
                send_all(self.m, out)
            except BaseException:
                self.end_update()
                raise
        return slots

    @property
    def holding(self) -> bool:
        """Frames are being held for one datagram (`end_update` sends them)."""
        return self.sink.batching

    def _update(self, snapshot: SwarmSnapshot, row: int) -> list[int]:
        self.now_s, self.snapshot, self.row, self._view = snapshot.time_s, snapshot, row, None
        if self.signing.key is not None:
            self.signing.tick()
        heartbeat_now = False
        events = self.ap.events
        while events:
            ev = events.popleft()
            if isinstance(ev, StatusText):
                self.say(ev.severity, ev.text)
            elif isinstance(ev, ModeChanged | ArmingChanged):
                heartbeat_now = True
            elif isinstance(ev, MissionItemReached):
                self.send(self.m.mission_item_reached_encode(ev.seq))
            elif isinstance(ev, MissionCurrent):
                self.queued.append(mav.MAVLINK_MSG_ID_MISSION_CURRENT)
        out = []                                # packed straight into frames: most of what a vehicle sends
        if self.now_s + 1e-9 >= self.next_heartbeat_s:
            heartbeat_now = True
            # 1 Hz on the default streams' phase, so it rides in their datagram instead of one of its own
            phase = self.heartbeat_phase_s
            self.next_heartbeat_s = phase + math.floor(self.now_s - phase + 1e-9) + 1.0
        if heartbeat_now:
            out.append(self.telemetry.heartbeat_fields())
        compiled = self._split_streams(self.streams.due(self.now_s, self.look_ahead_s), snapshot, row,
                                       packs_directly(self.m), out)    # not direct: pymavlink signs them
        if out:
            send_all(self.m, out)
        return compiled

    def _split_streams(self, msg_ids: list[int], snapshot: SwarmSnapshot, row: int, direct: bool,
                       out: list) -> list[int]:
        """The stream kernel slots of the due `msg_ids` (the state-derived messages, packed in one call); the
        fields of the others (all of them unless `direct`) are appended to `out`, for send_all."""
        slots: list[int] = []
        for msg_id in msg_ids:
            slot = SLOT_OF.get(msg_id) if direct else None
            if slot is None:
                out += self.telemetry.fields(msg_id, self._view_of(snapshot, row))
            else:
                slots.append(slot)
        return slots

    def _replies(self) -> None:
        if self.queued:
            queued, self.queued = self.queued, []
            for msg_id in dict.fromkeys(queued):
                for msg in self._build(msg_id):
                    self.send(msg)
        if self.params.pending:
            for msg in self.params.next_batch():
                self.send(msg)
        if self.missions.upload is not None:
            for msg in self.missions.tick(self.now_s):
                self.send(msg)
