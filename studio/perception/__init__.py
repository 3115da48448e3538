"""Perception: what the demonstration's frames show, as camera-frame geometry.

Modules: ``tags`` (AprilTag detection, IPPE pose, depth refinement); others (hands, objects, tongs,
contact, lifting 2D to 3D, smoothing) sit beside it. Frames and units follow ``studio.transforms``.
"""
