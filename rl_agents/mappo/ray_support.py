"""Whether Ray is there, and the error that says how to get it. Imports Ray only when asked."""

from __future__ import annotations

from types import ModuleType

RAY_INSTALL_HINT = "install the extra: pip install '.[ray]' (or pip install 'ray>=2.9,<3')"


class RayUnavailableError(ImportError):
    """The Ray backend was asked for but Ray is not installed."""

    user_error = True      # swarm_cli prints it as one line, exit 2


def require_ray() -> ModuleType:
    """Import and return ``ray``, or raise `RayUnavailableError` saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailableError(f"the Ray backend needs Ray, which is not installed; {RAY_INSTALL_HINT}") from exc
    return ray


def ray_available() -> bool:
    """True when ``import ray`` works."""
    try:
        require_ray()
    except RayUnavailableError:
        return False
    return True
