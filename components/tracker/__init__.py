"""Single-target visual tracker (OpenCV convention): ``TargetTracker().init(frame, bbox)``, ``.update(frame)``.

Follows a science target in 2-D images (pan, roll, zoom, noise, brief occlusion) until the rover is close
enough for 3-D work; see `components.tracker.tracker` for the design.
"""

from components.tracker.params import TrackerParams, TrackState
from components.tracker.tracker import TargetTracker
from components.tracker.validation import BBox

__all__ = ["BBox", "TargetTracker", "TrackState", "TrackerParams"]
