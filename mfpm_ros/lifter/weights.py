"""The lifter's weights file: a plain ``.npz`` of float32 arrays plus two JSON texts.

Members: every parameter and batch-norm statistic of :class:`~.network.LifterNet` under its
``state_dict`` name (float32), ``config_json`` (the :class:`~.network.NetConfig`) and
``meta_json`` (how it was trained: the training configuration, the pose data it saw, the
held-out figures). Read with ``allow_pickle=False``: loading never runs code. Anything wrong
with the file (missing, empty, truncated, not an npz, a missing or extra array, a wrong shape or
dtype, a non-finite value, unreadable JSON) is one :class:`ModelFileError` naming the file.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from mfpm_ros import DATA_DIR
from mfpm_ros.model.npz_file import read_npz
from mfpm_ros.model.safe_pickle import ModelFileError

from .network import LifterNet, NetConfig

__all__ = ["LIFTER_FILE", "default_weights_path", "save_weights", "read_weights"]

LIFTER_FILE = "open_lifter.npz"
FORMAT = "mfpm_lifter/1"


def default_weights_path() -> Path:
    return DATA_DIR / LIFTER_FILE


def _arrays(net: LifterNet) -> dict[str, np.ndarray]:
    return {name: value.detach().cpu().to(torch.float32).numpy()
            for name, value in net.state_dict().items() if value.is_floating_point()}


def save_weights(path: str | Path, net: LifterNet, meta: dict) -> None:
    """Write ``net`` and ``meta`` (JSON-serialisable) to ``path`` (written whole, then renamed
    into place, so a reader never sees half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = {"format": FORMAT, **net.config.to_dict()}
    partial = path.with_name(path.name + ".partial.npz")
    np.savez(partial, config_json=np.array(json.dumps(config, sort_keys=True)),
             meta_json=np.array(json.dumps(meta, sort_keys=True, allow_nan=False)),
             **_arrays(net))
    partial.replace(path)


def _text(arrays: dict, key: str, path: Path) -> dict:
    if key not in arrays:
        raise ModelFileError(f"{path}: missing {key!r}; not a lifter weights file")
    value = arrays[key]
    if value.dtype.kind != "U" or value.ndim != 0:
        raise ModelFileError(f"{path}: {key!r} has dtype {value.dtype} and shape {value.shape}, "
                             "expected one text")
    try:
        out = json.loads(str(value))
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{path}: {key!r} is not valid JSON ({exc})") from None
    if not isinstance(out, dict):
        raise ModelFileError(f"{path}: {key!r} is not a JSON object")
    return out


def read_weights(path: str | Path) -> tuple[LifterNet, dict]:
    """The network (eval mode, float32) and its training metadata from ``path``; raises
    :class:`ModelFileError` (module docstring)."""
    path = Path(path)
    arrays = read_npz(path, kind="lifter weights file", what="lifter weights")
    config = _text(arrays, "config_json", path)
    meta = _text(arrays, "meta_json", path)
    if config.pop("format", None) != FORMAT:
        raise ModelFileError(f"{path}: not a {FORMAT} lifter weights file")
    try:
        net = LifterNet(NetConfig(**config))
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ModelFileError(f"{path}: unknown network configuration ({exc})") from None
    expected = _arrays(net)
    names = set(arrays) - {"config_json", "meta_json"}
    missing, extra = sorted(set(expected) - names), sorted(names - set(expected))
    if missing or extra:
        raise ModelFileError(f"{path}: arrays do not match the network "
                             f"(missing {missing[:3]}, unexpected {extra[:3]})")
    state = {}
    for key in sorted(expected):
        value = arrays[key]
        if value.dtype != np.float32:
            raise ModelFileError(f"{path}: {key!r} has dtype {value.dtype}, expected float32")
        if value.shape != expected[key].shape:
            raise ModelFileError(f"{path}: {key!r} has shape {value.shape}, expected "
                                 f"{expected[key].shape}")
        if not np.isfinite(value).all():
            raise ModelFileError(f"{path}: {key!r} contains NaN or infinite values")
        state[key] = torch.from_numpy(value.copy())
    net.load_state_dict(state, strict=False)
    net.eval()
    return net, meta
