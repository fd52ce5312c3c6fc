"""The lifting network: a residual MLP of Martinez et al.'s kind ("A simple yet effective
baseline for 3D human pose estimation", ICCV 2017), with a body-model head.

``input (FEATURES) -> Linear(width) -> [BN, ReLU, Dropout] -> blocks x (two Linear-BN-ReLU-
Dropout with a skip) -> Linear(outputs)``. Outputs, per facing hypothesis h < H: the global
orientation in the ray frame and the 23 body-joint rotations, all in 6D (first two matrix
columns), as offsets from a learned mean; then ``betas`` (shared by the hypotheses: the body is
the same whichever way it faces) and one score per hypothesis. Training teaches hypothesis
scores to pick the better one (winner-takes-all, see ``training.train``); hypothesis 1 is the
second most likely reading of the same keypoints, which the fitter's orientation test checks.

At inference the batch norms are folded into the linear layers before them
(:func:`fold_batch_norm`): a chain of matrix products and ReLUs, nothing else.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from mfpm_ros.model.skeleton import SMPL_JOINT_NAMES, mirrored_joint

from .features import FEATURES
from .rotations import sixd_to_matrix

__all__ = ["NetConfig", "LifterNet", "NetOutput", "IDENTITY_6D", "decode", "mirror_raw",
           "parameter_count", "fold_batch_norm"]

IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
NUM_BODY_JOINTS = 23


@dataclass(frozen=True)
class NetConfig:
    width: int = 768           # [ours] Martinez use 1024; 768 keeps one person under 2 ms on
                               # one core (a batch-1 pass reads every weight once)
    blocks: int = 2            # [Martinez] two residual blocks (four hidden layers)
    dropout: float = 0.1       # [ours] Martinez use 0.5 on a fixed training set; ours is
                               # generated afresh every step, so overfitting is the pose bank's
    hypotheses: int = 2        # [ours] facing hypotheses (see module docstring)
    num_betas: int = 10
    inputs: int = FEATURES

    @property
    def per_hypothesis(self) -> int:
        return 6 * (1 + NUM_BODY_JOINTS)

    @property
    def outputs(self) -> int:
        return self.hypotheses * (self.per_hypothesis + 1) + self.num_betas

    def to_dict(self) -> dict:
        return asdict(self)


class NetOutput(dict):
    """``orient (B,H,3,3)`` ray frame, ``pose (B,H,23,3,3)``, ``betas (B,NB)``,
    ``logits (B,H)``; rotations are proper (Gram-Schmidt of the 6D output)."""


class _Block(nn.Module):
    def __init__(self, width: int, dropout: float):
        super().__init__()
        self.layers = nn.Sequential(
            nn.Linear(width, width), nn.BatchNorm1d(width), nn.ReLU(), nn.Dropout(dropout),
            nn.Linear(width, width), nn.BatchNorm1d(width), nn.ReLU(), nn.Dropout(dropout))

    def forward(self, x: Tensor) -> Tensor:
        return x + self.layers(x)


class LifterNet(nn.Module):
    def __init__(self, config: NetConfig = NetConfig()):
        super().__init__()
        self.config = config
        w = config.width
        self.stem = nn.Sequential(nn.Linear(config.inputs, w), nn.BatchNorm1d(w), nn.ReLU(),
                                  nn.Dropout(config.dropout))
        self.blocks = nn.Sequential(*[_Block(w, config.dropout) for _ in range(config.blocks)])
        self.head = nn.Linear(w, config.outputs)
        # start every rotation at the identity (body pose) / a person upright and facing the
        # camera (global orientation), betas at the mean: small steps from a valid body
        with torch.no_grad():
            self.head.weight.mul_(0.01)
            bias = torch.zeros(config.outputs)
            for h in range(config.hypotheses):
                start = h * config.per_hypothesis
                orient = (1.0, 0.0, 0.0, 0.0, -1.0, 0.0)          # diag(1, -1, -1)
                bias[start:start + 6] = torch.tensor(orient)
                bias[start + 6:start + config.per_hypothesis] = torch.tensor(
                    IDENTITY_6D).repeat(NUM_BODY_JOINTS)
            self.head.bias.copy_(bias)

    def raw(self, features: Tensor) -> Tensor:
        """(B, FEATURES) -> (B, outputs) before any conversion."""
        return self.head(self.blocks(self.stem(features)))

    def forward(self, features: Tensor) -> NetOutput:
        return decode(self.raw(features), self.config)


def decode(raw: Tensor, config: NetConfig) -> NetOutput:
    """Raw network outputs (B, outputs) -> rotation matrices, betas and scores."""
    batch, hyps, per = raw.shape[0], config.hypotheses, config.per_hypothesis
    rot = raw[:, :hyps * per].reshape(batch, hyps, 1 + NUM_BODY_JOINTS, 6)
    matrices = sixd_to_matrix(rot)
    rest = raw[:, hyps * per:]
    return NetOutput(orient=matrices[:, :, 0], pose=matrices[:, :, 1:],
                     logits=rest[:, :hyps], betas=rest[:, hyps:])


# the rotation rows of one hypothesis (orientation, then joints 1..23) of the mirrored body, and
# the 6D sign change of a reflection through x = 0: M R M with M = diag(-1, 1, 1) has first
# column -M r1 and second column M r2
_MIRROR_ROWS = [0] + [SMPL_JOINT_NAMES.index(mirrored_joint(n)) for n in SMPL_JOINT_NAMES[1:]]
_MIRROR_6D = (1.0, -1.0, -1.0, -1.0, 1.0, 1.0)


def mirror_raw(raw: Tensor, config: NetConfig) -> Tensor:
    """Raw outputs (B, outputs) -> those of the mirrored bodies (rotations reflected and left /
    right joints exchanged; betas and scores unchanged: the shape space is treated as
    symmetric)."""
    hyps, per = config.hypotheses, config.per_hypothesis
    rot = raw[:, :hyps * per].reshape(len(raw), hyps, 1 + NUM_BODY_JOINTS, 6)
    rot = rot[:, :, _MIRROR_ROWS] * raw.new_tensor(_MIRROR_6D)
    return torch.cat([rot.reshape(len(raw), -1), raw[:, hyps * per:]], 1)


def parameter_count(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def fold_batch_norm(net: LifterNet) -> list[tuple[Tensor, Tensor, bool]]:
    """The eval-mode network as a list of (weight (out,in), bias (out,), relu_after) layers with
    every BatchNorm folded into the Linear before it; residual blocks are marked by the
    caller's layout (stem, then pairs per block, then the head)."""
    def fold(linear: nn.Linear, bn: nn.BatchNorm1d) -> tuple[Tensor, Tensor]:
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        return (linear.weight * scale[:, None]).detach(), \
            ((linear.bias - bn.running_mean) * scale + bn.bias).detach()

    layers = [(*fold(net.stem[0], net.stem[1]), True)]
    for block in net.blocks:
        seq = block.layers
        layers.append((*fold(seq[0], seq[1]), True))
        layers.append((*fold(seq[4], seq[5]), True))
    layers.append((net.head.weight.detach(), net.head.bias.detach(), False))
    return layers
