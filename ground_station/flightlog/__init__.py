"""MCAP flight logs for the ground station: writing, recovery, summary, tlog export, plots.

Independent of the simulator: it sees MAVLink frames and plain Python values only.
"""

from .reader import FlightLog, LogError, LogMessage, RecoverReport, recover
from .tools import export_tlog, format_info, info, plot
from .writer import FlightLogWriter

__all__ = [
    "FlightLog",
    "FlightLogWriter",
    "LogError",
    "LogMessage",
    "RecoverReport",
    "export_tlog",
    "format_info",
    "info",
    "plot",
    "recover",
]
