"""mfpm_ros: 3D human pose and body mesh from 2D keypoints (MFPM), for ROS 2.

Sub-packages, in the order data flows through them:

* ``model``: body models (the shipped open model, SMPL-family files), keypoint layouts, the fast
  keypoints-only forward;
* ``fitting``: the MFPM optimiser (energy terms, priors, stages, solver, fitter, tracker);
* ``ros``: the processing pipeline shared by the node and the replay tool, and the node;
* ``bags``: MCAP reading and writing, replay, play/record, the bag generator;
* ``bench``: synthetic sequences, metrics, the accuracy and speed benchmarks;
* ``tools``: ``mfpm_fit`` and the demo.
"""
from pathlib import Path

#: where the shipped data files live (the open body model, NOTICE)
DATA_DIR = Path(__file__).resolve().parent / "data"
