"""Inference: 2D keypoints of a frame's people -> a body pose per person, in the camera frame.

``Lifter(path=None).lift(keypoints (P,K,3), layout, camera) -> Lift`` with, per person and
facing hypothesis (most likely first): ``global_orient`` (camera optical frame) and
``body_pose`` as axis-angle in SMPL's layout, and the shape ``betas`` of the open body model.
No translation: the lifter sees a scale-free pose; ``placement.solve_translation`` places the
body from the same keypoints. ``camera``: anything with ``fx, fy, cx, cy`` (the fitter's
``Camera``).

Mirror symmetry: a person's left/right mirror image is as likely as the person, so the best
lifter answers a mirrored input with the mirrored pose. The network is run on the input and on
its mirror image (one batch of 2P) and the two answers are averaged after reflecting the second
back (:func:`~.network.mirror_raw`, in the linear 6D form, so the average is exact), hypothesis by
hypothesis (the trained hypotheses face the same way to within a few degrees, so hypothesis h of
the mirror image is the mirror of hypothesis h). The result is exactly mirror-equivariant and
averages out part of the network's error (test-time augmentation).

The batch norms are folded into the linear layers once at load; a lift is then six matrix
products, the rotation conversions and the feature arithmetic (numpy).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from .features import intrinsics_of, keypoint_features, mirror_features, to_camera
from .network import NetConfig, decode, fold_batch_norm, mirror_raw
from .weights import default_weights_path, read_weights

__all__ = ["Lift", "Lifter"]


@dataclass
class Lift:
    """Lifted poses of P people with H facing hypotheses each, most likely first (float64)."""
    global_orient: np.ndarray    # (P,H,3) axis-angle, camera optical frame
    body_pose: np.ndarray        # (P,H,69) axis-angle, SMPL order
    betas: np.ndarray            # (P,NB) open-model shape
    probability: np.ndarray      # (P,H) the network's belief in each hypothesis
    orient_matrix: np.ndarray    # (P,H,3,3) global_orient as matrices
    visible: np.ndarray          # (P,25) which BODY_25 slots the lifter saw


class Lifter:
    """The lifting network loaded from a weights file (default: the packaged
    ``open_lifter.npz``). A bad file raises ``ModelFileError`` naming it."""

    def __init__(self, path: str | Path | None = None, symmetric: bool = True):
        self.symmetric = symmetric
        self.path = Path(path) if path is not None else default_weights_path()
        net, self.meta = read_weights(self.path)
        self.config: NetConfig = net.config
        self._layers = fold_batch_norm(net)
        self._blocks = net.config.blocks
        # the head of the mirrored half: mirror_raw is linear (a signed permutation P of the
        # outputs), so reflecting the mirror image's answer back is the head with P folded in
        w, b, _ = self._layers[-1]
        flip = mirror_raw(torch.eye(len(b)), self.config)                      # (out,out) = P
        self._mirror_head = ((w.T @ flip).T.contiguous(), b @ flip)

    def _raw(self, x: torch.Tensor, trunk_only: bool = False) -> torch.Tensor:
        layers = self._layers
        w, b, _ = layers[0]
        h = torch.relu(torch.addmm(b, x, w.T))
        for block in range(self._blocks):
            (w1, b1, _), (w2, b2, _) = layers[1 + 2 * block], layers[2 + 2 * block]
            h = h + torch.relu(torch.addmm(b2, torch.relu(torch.addmm(b1, h, w1.T)), w2.T))
        if trunk_only:
            return h
        w, b, _ = layers[-1]
        return torch.addmm(b, h, w.T)

    def _symmetric_raw(self, vector: np.ndarray) -> torch.Tensor:
        """Raw outputs averaged with those of the mirrored input (module docstring)."""
        people = len(vector)
        both = torch.from_numpy(np.ascontiguousarray(np.concatenate([vector, mirror_features(vector)])))
        h = self._raw(both, trunk_only=True)
        w, b, _ = self._layers[-1]
        wm, bm = self._mirror_head
        return 0.5 * (torch.addmm(b, h[:people], w.T) + torch.addmm(bm, h[people:], wm.T))

    def lift(self, keypoints, layout: str, camera) -> Lift:
        kp = np.asarray(keypoints, dtype=np.float64)
        people = kp.shape[0] if kp.ndim == 3 else 0
        feats = keypoint_features(kp, layout, intrinsics_of(camera, people))
        if people == 0:
            hyps = self.config.hypotheses
            return Lift(np.zeros((0, hyps, 3)), np.zeros((0, hyps, 69)),
                        np.zeros((0, self.config.num_betas)), np.zeros((0, hyps)),
                        np.zeros((0, hyps, 3, 3)), feats.visible)
        return self.lift_features(feats.vector, feats.ray_rotation, feats.visible)

    def lift_features(self, vector: np.ndarray, ray_rotation: np.ndarray,
                      visible: np.ndarray) -> Lift:
        """The same from precomputed :func:`~.features.keypoint_features` (training data)."""
        with torch.inference_mode():
            raw = self._symmetric_raw(vector) if self.symmetric else \
                self._raw(torch.from_numpy(np.ascontiguousarray(vector)))
            out = decode(raw, self.config)
        logits = out["logits"].double().numpy()
        order = np.argsort(-logits, axis=1, kind="stable")                    # (P,H)
        rows = np.arange(len(order))[:, None]
        orient = out["orient"].double().numpy()[rows, order]                  # (P,H,3,3)
        pose = out["pose"].double().numpy()[rows, order]                      # (P,H,23,3,3)
        people, hyps = order.shape
        logits = logits[rows, order]
        probability = np.exp(logits - logits.max(1, keepdims=True))
        probability /= probability.sum(1, keepdims=True)
        orient_cam = to_camera(ray_rotation, orient)
        rotvec = Rotation.from_matrix(np.concatenate(
            [orient_cam[:, :, None], pose], 2).reshape(-1, 3, 3), assume_valid=True).as_rotvec().reshape(
            people, hyps, 24, 3)
        return Lift(global_orient=rotvec[:, :, 0], body_pose=rotvec[:, :, 1:].reshape(people, hyps, 69),
                    betas=out["betas"].double().numpy(), probability=probability,
                    orient_matrix=orient_cam, visible=visible)
