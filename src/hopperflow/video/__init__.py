"""From the camera to the track table: a virtual camera for the virtual hopper, and a tracker.

Needs the optional extra ``hopperflow[video]`` (trackpy, scikit-image, tifffile, imageio,
scikit-learn).  See ``docs/video.md``.

Public names: :class:`Camera`, :class:`ImageModel`, :func:`render_frames`, :func:`render_run`,
:func:`true_positions`, :func:`open_video`, :class:`VideoWriter`.
"""
from __future__ import annotations

from ._io import VideoWriter, open_video
from .render import Camera, ImageModel, RenderResult, recording_frames, render_frames, render_run, true_positions

__all__ = ["Camera", "ImageModel", "RenderResult", "render_frames", "render_run", "true_positions",
           "recording_frames", "open_video", "VideoWriter"]
