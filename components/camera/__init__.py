"""Camera monitor: frame health of a stereo pair (frames arriving, not black, not frozen)."""

from components.camera.checks import FrameCheck, FrameVerdict, check_frame

__all__ = ["FrameCheck", "FrameVerdict", "check_frame"]
