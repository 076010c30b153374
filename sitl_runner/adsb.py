"""Simulated ADS-B / Remote ID among the vehicles of one sim: each vehicle broadcasts its position and velocity
(what its own estimator knows, as an ADS-B Out or Remote ID transmitter sends its GNSS fix) at its
`SIM_ADSB_RATE`, and every other vehicle within `SIM_ADSB_RANGE` hears it `SIM_ADSB_DELAY` later, into its
avoidance's traffic table (`autopilot.avoidance.Avoidance.receive`), as ArduCopter's AP_ADSB fills its vehicle
list from ADSB_VEHICLE messages.

In memory, batched: a broadcast is one sample of every transmitter due at that tick, kept until its delivery
time. Everything runs on sim time, with the transmitters' phases spread evenly over the period (vehicle j first
sends at j / (n * rate)): the same commands give the same traffic, tick for tick. Nothing is sent while no vehicle
has AVOID_ENABLE on, so a sim without receivers pays one comparison a tick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.avoidance import Avoidance
from autopilot.params import ParamTable

EPS_S = 1e-9
PARAM_CHECK_TICKS = 24        # SIM_ADSB_* changes are picked up within this many ticks (0.1 s at 240 Hz)


@dataclass
class _Broadcast:
    deliver_s: float
    sent_s: float
    tx: np.ndarray          # (k,) transmitter rows
    heard: np.ndarray       # (N, k) bool: receiver i in range of tx[c] when it was sent
    pos: np.ndarray         # (k, 3) ENU
    vel: np.ndarray         # (k, 3) ENU


class AdsbBroadcast:
    """The ADS-B traffic of N vehicles with parameter tables `params`, delivered into `avoid`."""

    def __init__(self, params: list[ParamTable], avoid: Avoidance) -> None:
        self.params, self.avoid, self.n = params, avoid, len(params)
        self.rate = np.zeros(self.n)
        self.delay = np.zeros(self.n)
        self.range = np.zeros(self.n)
        self._versions = [-1] * self.n
        self.next_tx = np.full(self.n, np.inf)
        self._next_due = -np.inf            # the earliest next_tx (a tick before it sends nothing)
        self.pending: list[_Broadcast] = []
        self._ticks = 0
        self.sent = 0                        # position reports sent and heard (each receiver counts one)
        self.heard = 0

    def _refresh(self, time_s: float) -> None:
        for j, p in enumerate(self.params):
            if p.version == self._versions[j]:
                continue
            self._versions[j] = p.version
            v = p.values
            rate = v["SIM_ADSB_RATE"]
            if rate != self.rate[j] or not np.isfinite(self.next_tx[j]):
                self.next_tx[j] = time_s + (j / self.n) / rate if rate > 0 else np.inf
            self.rate[j], self.delay[j], self.range[j] = rate, v["SIM_ADSB_DELAY"], v["SIM_ADSB_RANGE"]
        self._next_due = float(self.next_tx.min())

    def update(self, time_s: float, pos: np.ndarray, vel: np.ndarray) -> None:
        """At each tick, before the autopilots: send the broadcasts due now and deliver those whose delay is over.
        `pos`, `vel` (N, 3): each vehicle's own estimate, ENU."""
        if not self.avoid.any_enabled:
            if self.pending:
                self.pending.clear()
            return
        self._ticks += 1
        if self._ticks % PARAM_CHECK_TICKS == 1 and any(
                p.version != v for p, v in zip(self.params, self._versions, strict=True)):
            self._refresh(time_s)
        if time_s + EPS_S >= self._next_due:
            self._send(time_s, pos, vel)
        if self.pending:
            self._deliver(time_s)

    def forget(self, rows: np.ndarray) -> None:
        """Vehicles `rows` were moved (an env reset teleports them): broadcasts in flight from them are dropped."""
        for b in self.pending:
            b.heard[:, np.isin(b.tx, rows)] = False
        self.avoid.forget(rows)

    def _send(self, time_s: float, pos: np.ndarray, vel: np.ndarray) -> None:
        due = self.next_tx <= time_s + EPS_S
        rows = np.flatnonzero(due)
        period = 1.0 / self.rate[rows]
        nxt = self.next_tx[rows] + period
        self.next_tx[rows] = np.where(nxt <= time_s, time_s + period, nxt)     # fell behind: back on a period
        self._next_due = float(self.next_tx.min())
        receivers = self.avoid.receivers
        gap = np.linalg.norm(pos[:, None, :] - pos[None, rows, :], axis=2)     # (N, k)
        heard = (gap <= self.range[rows][None, :]) & receivers[:, None]
        heard[rows, np.arange(rows.size)] = False                               # not one's own
        for d in np.unique(self.delay[rows]):
            sel = self.delay[rows] == d
            self.pending.append(_Broadcast(time_s + float(d), time_s, rows[sel], heard[:, sel],
                                           pos[rows[sel]].copy(), vel[rows[sel]].copy()))
        self.sent += rows.size

    def _deliver(self, time_s: float) -> None:
        keep: list[_Broadcast] = []
        for b in self.pending:
            if b.deliver_s <= time_s + EPS_S:
                self.avoid.receive(b.tx, b.heard, b.pos, b.vel, b.sent_s)
                self.heard += int(b.heard.sum())
            else:
                keep.append(b)
        self.pending = keep
