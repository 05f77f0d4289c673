"""Hazard detection: stereo hazard maps, the navigation map and arcs, optical-flow cues, and the
Safeguard and StereoHazards components."""
