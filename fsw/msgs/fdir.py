"""FDIR messages: the current response, published on `/fdir/response` every FDIR step (an interface,
so guidance and modes read it without importing FDIR).

Guidance subscribes to it: `stop_requested` means the rover must not drive (hold, stop, safe_mode);
`navigation` says which local navigation to use ("of_only" while a degrade response is active).
"""

from __future__ import annotations

import msgspec

from fsw.messages import Message
from fsw.msgs.foxglove import Time


class ActiveResponseInfo(msgspec.Struct, frozen=True, kw_only=True):
    """One latched response: its actionpoint, what it does now and what it will do after a hold delay."""

    actionpoint: str
    fault_kind: str
    response: str
    target: str
    since_s: float
    cause: str


class FdirResponse(Message, frozen=True, kw_only=True):
    """The winning (most severe) response, its cause, and every active one."""

    timestamp: Time = Time()
    response: str = "none"
    level: int = 0
    actionpoint: str = ""
    fault_kind: str = ""
    cause: str = ""
    stop_requested: bool = False
    navigation: str = "stereo"
    active: list[ActiveResponseInfo] = []
    changed: bool = False
