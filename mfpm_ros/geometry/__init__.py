"""Geometry shared by the whole package: the pinhole :class:`Camera` (``camera``) and numpy
rotations through scipy (``rotations``)."""
from .camera import MIN_DEPTH_M, Camera, CameraInfoError

__all__ = ["MIN_DEPTH_M", "Camera", "CameraInfoError"]
