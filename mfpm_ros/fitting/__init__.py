"""The MFPM optimiser: fit the body model to each person's 2D keypoints.

    from mfpm_ros.model.body_model import load_body_model
    from mfpm_ros.fitting import Camera, FitConfig, Fitter, Tracker
    fitter = Fitter(load_body_model(), FitConfig())
    results = fitter.fit(keypoints, "body25", Camera.from_image(1280, 720, 900.0))

Modules: ``camera`` (frame convention, torso depth; the camera itself is
``mfpm_ros.geometry.Camera``), ``config`` (every weight and its source), ``energy`` (E_B, E_o,
E_H, temporal), ``priors`` (angle, pose, interpenetration, shape), ``objective`` (a stage's
residual function), ``solver`` (Levenberg-Marquardt, L-BFGS, Adam), ``stages`` (the four stages
and the warm start), ``fitter`` (:class:`Fitter`), ``tracker`` (:class:`Tracker`).
``python -m mfpm_ros.bench.fit_timing --bench`` times cold and warm fits.
"""
from mfpm_ros.geometry import Camera
from .config import FitConfig, TrackerConfig
from .fitter import FitResult, Fitter
from .tracker import Tracker

__all__ = ["Camera", "FitConfig", "FitResult", "Fitter", "Tracker", "TrackerConfig"]
