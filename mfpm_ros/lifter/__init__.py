"""The learned initial pose: 2D keypoints -> body pose, orientation and shape (the role HMR plays
in the MFPM paper, without an image).

Runtime (what the fitter imports; torch and numpy only): ``features`` (keypoints of any layout
-> the network's input), ``network`` (the residual MLP), ``rotations`` (6D rotations),
``weights`` (the safe ``.npz`` weights file), ``lifter`` (:class:`Lifter`: load and lift),
``placement`` (the translation that puts a lifted body onto its keypoints).
``training/``: the data generator and ``make lifter`` (training only; it uses the benchmark's
synthetic detector and the motion-capture corpus).
"""
from .lifter import Lift, Lifter

__all__ = ["Lift", "Lifter"]
