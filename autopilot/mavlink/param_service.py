"""The PARAM_* protocol of one vehicle: paced full-list download, read by name or index, set with
validation and echo. Values travel as MAV_PARAM_TYPE_REAL32 (PARAM_FLOAT capability)."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.events import Severity
from autopilot.params import ALIASES, ParamError, ParamTable

PARAMS_PER_TICK = 8   # pacing of PARAM_REQUEST_LIST replies, per endpoint update


def _param_id(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0].strip()


class ParamService:
    """PARAM_REQUEST_LIST / _READ / PARAM_SET of one vehicle's ParamTable."""

    def __init__(self, m: mav.MAVLink, table: ParamTable, say) -> None:
        self.m, self.table, self.say = m, table, say
        self.names = table.names()
        self.pending: list[int] = []
        self.dirty = False

    def value_msg(self, name: str, index: int, reply_name: str | None = None) -> mav.MAVLink_message:
        """PARAM_VALUE of `name`; `reply_name` lets an alias (SYSID_THISMAV) be answered under the name asked for."""
        return self.m.param_value_encode((reply_name or name).encode(), float(self.table[name]),
                                         mav.MAV_PARAM_TYPE_REAL32, len(self.names), index)

    @staticmethod
    def _reply_name(raw: str, name: str) -> str:
        asked = raw.strip().upper()
        return asked if asked in ALIASES else name

    def handle(self, msg) -> list[mav.MAVLink_message]:
        """Replies to one PARAM_* message (a list request is answered by `next_batch`, paced)."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            self.pending = list(range(len(self.names)))
            return []
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index < len(self.names):
                    return [self.value_msg(self.names[msg.param_index], msg.param_index)]
                return []
            raw = _param_id(msg.param_id)
            name = self._lookup(raw)
            return [self.value_msg(name, self.names.index(name), self._reply_name(raw, name))] if name else []
        if kind == "PARAM_SET":
            return self._set(_param_id(msg.param_id), msg.param_value)
        return []

    def _lookup(self, name: str) -> str | None:
        try:
            return self.table.definition(name).name
        except ParamError:
            return None

    def _set(self, raw_name: str, value: float) -> list[mav.MAVLink_message]:
        name = self._lookup(raw_name)
        if name is None:
            self.say(Severity.WARNING, f"Param {raw_name}: unknown parameter")
            return []                                       # unknown names are dropped, as ArduPilot does
        try:
            self.table.set(name, value)
            self.dirty = True
        except ParamError as exc:
            self.say(Severity.WARNING, f"Param {exc}")
            if value != value:                              # NaN: dropped without an echo
                return []
        return [self.value_msg(name, 65535, self._reply_name(raw_name, name))]   # echo the stored (or old) value

    def next_batch(self) -> list[mav.MAVLink_message]:
        """The next PARAMS_PER_TICK values of a pending full-list download."""
        if not self.pending:
            return []
        batch, self.pending = self.pending[:PARAMS_PER_TICK], self.pending[PARAMS_PER_TICK:]
        return [self.value_msg(self.names[i], i) for i in batch]
