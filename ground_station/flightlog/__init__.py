"""MCAP flight logs for the ground station: writing, recovery, summary, tlog export, plots.

Independent of the simulator: it sees MAVLink frames and plain Python values only.
"""

from .reader import ChannelInfo, FlightLog, LogError, LogMessage, LogStats, RecoverReport, recover
from .tools import export_tlog, format_info, format_texts, info, plot, texts
from .writer import FlightLogWriter

__all__ = [
    "ChannelInfo",
    "FlightLog",
    "FlightLogWriter",
    "LogError",
    "LogMessage",
    "LogStats",
    "RecoverReport",
    "export_tlog",
    "format_info",
    "format_texts",
    "info",
    "plot",
    "recover",
    "texts",
]
