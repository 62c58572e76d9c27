"""Monocular depth models: the :class:`DepthModel` protocol, preprocessing, the built-in nets.

Every model takes an RGB image ``(H, W, 3) uint8`` and returns a *relative* map ``(H, W)
float32`` at the input resolution. What the numbers mean is part of the model:
``output_kind`` is ``"relative_depth"`` (larger = farther, unknown scale and shift) or
``"relative_disparity"`` (larger = nearer, an affine function of inverse depth, as MiDaS) or
``"metric_depth"`` (metres, as ZoeDepth or a metric Depth Anything head; the ensemble treats it
as a depth-like output).
The preprocessing (network input size, normalisation, aspect handling) is also declared by the
model as a :class:`Preprocess`, so every backend (built-in PyTorch, ONNX, torch.hub) resizes
and normalises images the same way.

The three built-in members are tiny pure-PyTorch nets trained by the project on simulated
rooms (``python -m labkit train-depth``); their weights live in ``data/models/<name>.pt``
(``state_dict`` plus a small config) beside a model card ``data/models/<name>.json``:

========================  ===================  ==============================================
name                      output               architecture
========================  ===================  ==============================================
``unet_s_256x192``        relative depth       5-level U-Net, stride-2 stem, skip concat
``resnet_lite_160x120``   relative depth       residual encoder to 1/8, FPN-style decoder
``dilated_cnn_128x96``    relative depth       1/4-res trunk of dilated convs (1, 2, 4, 8)
========================  ===================  ==============================================

All three predict relative *depth*: the study's merged-depth normalisation flips a disparity
output linearly, which is not affine in depth, so even a perfect disparity member leaves the
study's linear correction a floor of error (see ``labkit.depth.study.oracle_prediction``).
Trained as disparity, the U-Net and the dilated net did worse on the foreground.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from labkit.depth.threads import inference_threads
from labkit.errors import ConfigError, DataFormatError, LabkitError, LabkitWarning

__all__ = [
    "OUTPUT_KINDS",
    "MODEL_DIR",
    "BUILTIN_MEMBERS",
    "DepthModel",
    "Preprocess",
    "TorchDepthModel",
    "WeightsUnavailableError",
    "ALLOW_DOWNLOAD_ENV",
    "download_allowed",
    "offline_variable",
    "build_net",
    "load_builtin",
    "builtin_names",
    "model_card",
    "weights_sha256",
    "verify_weights",
    "check_rgb",
]

OUTPUT_KINDS = ("relative_depth", "relative_disparity", "metric_depth")

MODEL_DIR = Path(__file__).resolve().parents[2] / "data" / "models"

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class WeightsUnavailableError(LabkitError, FileNotFoundError):
    """Model weights are not on this machine and cannot be downloaded (says how to supply them)."""


#: the environment variable that opts in to downloads of model code and weights
ALLOW_DOWNLOAD_ENV = "LABKIT_ALLOW_DOWNLOAD"


def download_allowed(allow_download: bool | None = None) -> bool:
    """Whether a model backend may download: ``allow_download`` when given, else
    ``$LABKIT_ALLOW_DOWNLOAD`` (``1`` / ``true`` / ``yes`` / ``on``); off by default.

    labkit is offline first: the torch.hub and Hugging Face backends load from local folders
    and caches and download only when the user opts in here.
    """
    if allow_download is not None:
        return bool(allow_download)
    value = os.environ.get(ALLOW_DOWNLOAD_ENV, "").strip().lower()
    return value in ("1", "true", "yes", "on")


def offline_variable(names: tuple[str, ...] = ("LABKIT_OFFLINE",)) -> str | None:
    """The first of ``names`` set in the environment to something other than ``0`` /
    ``false`` (``LABKIT_OFFLINE=1`` forbids every download, opted in or not), else None."""
    for var in names:
        if os.environ.get(var, "").strip().lower() not in ("", "0", "false", "no", "off"):
            return var
    return None


# --------------------------------------------------------------------------------------------
# Protocol and preprocessing
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Preprocess:
    """How an RGB image becomes a network input.

    Parameters
    ----------
    input_size : (int, int), pixels
        Network input ``(width, height)``. With ``keep_aspect`` the image is scaled to fit
        inside it, keeping its aspect ratio, each side rounded to ``multiple_of``.
    mean, std : 3 floats
        Per-channel normalisation of the [0, 1] image: ``(x - mean) / std``.
    keep_aspect : bool, default False
    multiple_of : int, default 8
        Side lengths are rounded to a multiple of this (the net's total stride).
    """

    input_size: tuple[int, int]
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    keep_aspect: bool = False
    multiple_of: int = 8

    def __post_init__(self) -> None:
        w, h = (int(v) for v in self.input_size)
        if w <= 0 or h <= 0:
            raise ConfigError(f"input_size={self.input_size}: need positive (width, height)")
        if len(self.mean) != 3 or len(self.std) != 3 or min(self.std) <= 0:
            raise ConfigError(f"mean={self.mean}, std={self.std}: need 3 values, std > 0")
        if self.multiple_of < 1:
            raise ConfigError(f"multiple_of={self.multiple_of}: must be >= 1")
        object.__setattr__(self, "input_size", (w, h))
        object.__setattr__(self, "mean", tuple(float(v) for v in self.mean))
        object.__setattr__(self, "std", tuple(float(v) for v in self.std))

    def net_size(self, width: int, height: int) -> tuple[int, int]:
        """Network input ``(width, height)`` for an image of ``width x height`` pixels."""
        tw, th = self.input_size
        m = self.multiple_of
        if self.keep_aspect:
            s = min(tw / width, th / height)
            tw, th = width * s, height * s
        return max(m, int(round(tw / m)) * m), max(m, int(round(th / m)) * m)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """``(H, W, 3) uint8`` -> ``(1, 3, h, w) float32`` normalised network input."""
        import cv2

        rgb = check_rgb(rgb)
        h, w = rgb.shape[:2]
        nw, nh = self.net_size(w, h)
        interp = cv2.INTER_AREA if nw < w else cv2.INTER_LINEAR
        x = cv2.resize(rgb, (nw, nh), interpolation=interp).astype(np.float32) / 255.0
        x = (x - np.asarray(self.mean, np.float32)) / np.asarray(self.std, np.float32)
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None])

    def to_dict(self) -> dict[str, Any]:
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Preprocess:
        return cls(
            input_size=tuple(d["input_size"]),
            mean=tuple(d.get("mean", IMAGENET_MEAN)),
            std=tuple(d.get("std", IMAGENET_STD)),
            keep_aspect=bool(d.get("keep_aspect", False)),
            multiple_of=int(d.get("multiple_of", 8)),
        )


def check_rgb(rgb: np.ndarray, name: str = "rgb") -> np.ndarray:
    """Validate an ``(H, W, 3) uint8`` image (raises ConfigError naming ``name``)."""
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ConfigError(f"{name} has shape {a.shape}: expected (H, W, 3) RGB")
    if a.dtype != np.uint8:
        raise ConfigError(f"{name} has dtype {a.dtype}: expected uint8 RGB (0..255)")
    return a


def resize_output(pred: np.ndarray, width: int, height: int) -> np.ndarray:
    """Bilinear resize of a network output ``(h, w)`` to ``(height, width)`` float32."""
    import cv2

    pred = np.asarray(pred, dtype=np.float32).reshape(pred.shape[-2:])
    if pred.shape == (height, width):
        return pred
    return cv2.resize(pred, (width, height), interpolation=cv2.INTER_LINEAR)


@runtime_checkable
class DepthModel(Protocol):
    """What the ensemble, the study and the benchmarks need from a monocular depth model.

    Attributes
    ----------
    name : str
    output_kind : one of OUTPUT_KINDS ("relative_depth", "relative_disparity", "metric_depth")
    preprocess : Preprocess
        Input size, mean, std, keep_aspect (also exposed as attributes of their own).
    """

    name: str
    output_kind: str
    preprocess: Preprocess

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """``rgb (H, W, 3) uint8`` -> ``(H, W) float32`` relative depth or disparity."""
        ...


class _PreprocessAttrs:
    """``input_size``, ``mean``, ``std``, ``keep_aspect`` forwarded from ``self.preprocess``."""

    preprocess: Preprocess

    @property
    def input_size(self) -> tuple[int, int]:
        return self.preprocess.input_size

    @property
    def mean(self) -> tuple[float, float, float]:
        return self.preprocess.mean

    @property
    def std(self) -> tuple[float, float, float]:
        return self.preprocess.std

    @property
    def keep_aspect(self) -> bool:
        return self.preprocess.keep_aspect


def check_output_kind(kind: str) -> str:
    if kind not in OUTPUT_KINDS:
        raise ConfigError(f"output_kind={kind!r}; choose one of {OUTPUT_KINDS}")
    return kind


class TorchDepthModel(_PreprocessAttrs):
    """A ``torch.nn.Module`` with declared preprocessing and output kind.

    Parameters
    ----------
    net : torch.nn.Module
        Maps ``(1, 3, h, w)`` to ``(1, 1, h, w)``, ``(1, h, w)`` or ``(1, h', w')``.
    preprocess : Preprocess
    output_kind : one of OUTPUT_KINDS ("relative_depth", "relative_disparity", "metric_depth")
    name : str
    threads : int >= 1 or None
        Intra-op threads set (``torch.set_num_threads``, process-wide, only when the current
        count differs) before each call when given; None leaves torch's setting as it is.
        :func:`labkit.depth.ensemble.inference_threads` gives the default for inference.
    """

    def __init__(
        self,
        net,
        preprocess: Preprocess,
        output_kind: str,
        name: str = "torch_model",
        threads: int | None = None,
        config: dict[str, Any] | None = None,
    ) -> None:
        self.net = net.eval()
        self.preprocess = preprocess
        self.output_kind = check_output_kind(output_kind)
        self.name = name
        if threads is not None:
            threads = inference_threads(threads)
        self.threads = threads
        self.config = dict(config or {})

    def __reduce__(self):
        """Pickled as its member config and weights (its net's class is local to a function,
        so the net itself does not pickle): a worker process rebuilds the same model."""
        if "arch" not in self.config:
            raise TypeError(
                f"depth model {self.name!r} has no member config (built from a bare net): it "
                "cannot be sent to another process; build it with model_from_config"
            )
        state = {k: v.detach().cpu() for k, v in self.net.state_dict().items()}
        return (model_from_config, (self.config, state, self.threads))

    def forward_input(self, x: np.ndarray) -> np.ndarray:
        """Run the net on a preprocessed ``(1, 3, h, w)`` input; returns ``(h', w')``."""
        import torch

        if self.threads and torch.get_num_threads() != self.threads:
            torch.set_num_threads(self.threads)
        with torch.inference_mode():
            y = self.net(torch.from_numpy(x))
        y = y.detach().cpu().numpy().astype(np.float32)
        return y.reshape(y.shape[-2:])

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        rgb = check_rgb(rgb)
        h, w = rgb.shape[:2]
        return resize_output(self.forward_input(self.preprocess(rgb)), w, h)

    def n_params(self) -> int:
        return int(sum(p.numel() for p in self.net.parameters()))

    def __repr__(self) -> str:
        return (
            f"TorchDepthModel({self.name!r}, {self.output_kind}, input {self.input_size}, "
            f"{self.n_params()} params)"
        )


# --------------------------------------------------------------------------------------------
# Built-in architectures
# --------------------------------------------------------------------------------------------


def _torch_blocks():
    """The building blocks of the built-in nets: ``conv_bn``, ``ResBlock``, ``up_to`` (bilinear
    resize to a reference's size) and ``with_coords`` (the pixel's column and row as two more
    channels)."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    def conv_bn(cin, cout, stride=1, dilation=1, k=3):
        pad = dilation * (k // 2)
        return nn.Sequential(
            nn.Conv2d(cin, cout, k, stride, pad, dilation=dilation, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )

    class ResBlock(nn.Module):
        def __init__(self, cin, cout, stride=1, dilation=1):
            super().__init__()
            self.c1 = conv_bn(cin, cout, stride, dilation)
            self.c2 = nn.Sequential(
                nn.Conv2d(cout, cout, 3, 1, dilation, dilation=dilation, bias=False),
                nn.BatchNorm2d(cout),
            )
            self.skip = (
                None
                if (cin == cout and stride == 1)
                else nn.Sequential(
                    nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout)
                )
            )

        def forward(self, x):
            s = x if self.skip is None else self.skip(x)
            return F.relu(self.c2(self.c1(x)) + s)

    def up_to(x, ref):
        return F.interpolate(x, size=ref.shape[-2:], mode="bilinear", align_corners=False)

    def with_coords(x):
        """``x`` with two more channels: the pixel's column and row, each mapped to [-1, 1].

        With the row a net can tie depth to image height (a level camera sees the floor's
        disparity grow linearly below the horizon), which plain convolutions find only through
        padding artefacts.
        """
        n, _, h, w = x.shape
        ys = torch.arange(h, dtype=x.dtype, device=x.device) * (2.0 / (h - 1)) - 1.0
        xs = torch.arange(w, dtype=x.dtype, device=x.device) * (2.0 / (w - 1)) - 1.0
        yy = ys.view(1, 1, h, 1).expand(n, 1, h, w)
        xx = xs.view(1, 1, 1, w).expand(n, 1, h, w)
        return torch.cat([x, xx, yy], 1)

    return conv_bn, ResBlock, up_to, with_coords


def _torch_modules():
    import torch
    from torch import nn

    conv_bn, ResBlock, up_to, with_coords = _torch_blocks()

    class UNetS(nn.Module):
        """Encoder 1/2..1/32 (channels ``widths``), decoder with concatenated skips."""

        def __init__(self, widths=(16, 24, 32, 48, 64), coords=False):
            super().__init__()
            w = list(widths)
            self.coords = bool(coords)
            self.enc = nn.ModuleList(
                [conv_bn(5 if self.coords else 3, w[0], 2)]
                + [
                    nn.Sequential(conv_bn(w[i - 1], w[i], 2), conv_bn(w[i], w[i]))
                    for i in range(1, len(w))
                ]
            )
            self.dec = nn.ModuleList(
                [conv_bn(w[i + 1] + w[i], w[i]) for i in reversed(range(len(w) - 1))]
            )
            self.head = nn.Sequential(conv_bn(w[0], 16), nn.Conv2d(16, 1, 1))

        def forward(self, x):
            feats = []
            h = with_coords(x) if self.coords else x
            for e in self.enc:
                h = e(h)
                feats.append(h)
            h = feats[-1]
            for d, skip in zip(self.dec, reversed(feats[:-1]), strict=True):
                h = d(torch.cat([up_to(h, skip), skip], 1))
            return up_to(self.head(h), x)

    class ResNetLite(nn.Module):
        """Residual encoder to 1/8 (two blocks per stage), FPN-style additive decoder."""

        def __init__(self, widths=(24, 32, 64, 96), coords=False):
            super().__init__()
            w = list(widths)
            self.coords = bool(coords)
            self.stem = conv_bn(5 if self.coords else 3, w[0], 2)  # 1/2
            self.s1 = nn.Sequential(ResBlock(w[0], w[1], 2), ResBlock(w[1], w[1]))  # 1/4
            self.s2 = nn.Sequential(ResBlock(w[1], w[2], 2), ResBlock(w[2], w[2]))  # 1/8
            self.s3 = nn.Sequential(ResBlock(w[2], w[3], 1, 2), ResBlock(w[3], w[3], 1, 4))
            self.lat2 = nn.Conv2d(w[3], 32, 1)
            self.lat1 = nn.Conv2d(w[1], 32, 1)
            self.lat0 = nn.Conv2d(w[0], 32, 1)
            self.ref1 = conv_bn(32, 32)
            self.ref0 = conv_bn(32, 32)
            self.head = nn.Conv2d(32, 1, 3, 1, 1)

        def forward(self, x):
            f0 = self.stem(with_coords(x) if self.coords else x)
            f1 = self.s1(f0)
            f3 = self.s3(self.s2(f1))
            p = self.lat2(f3)
            p = self.ref1(up_to(p, f1) + self.lat1(f1))
            p = self.ref0(up_to(p, f0) + self.lat0(f0))
            return up_to(self.head(p), x)

    class DilatedCNN(nn.Module):
        """Stride-4 stem, a trunk of dilated residual convs at 1/4, then 4x upsampling."""

        def __init__(self, width=40, dilations=(1, 2, 4, 8, 1), coords=False):
            super().__init__()
            self.coords = bool(coords)
            self.stem = nn.Sequential(conv_bn(5 if self.coords else 3, 24, 2),
                                      conv_bn(24, width, 2))
            self.trunk = nn.Sequential(*[ResBlock(width, width, 1, d) for d in dilations])
            self.fine = conv_bn(3, 8)  # full-resolution edge cue
            self.head = nn.Sequential(conv_bn(width + 8, 16), nn.Conv2d(16, 1, 1))
            self.pool = nn.AvgPool2d(2)

        def forward(self, x):
            h = self.trunk(self.stem(with_coords(x) if self.coords else x))
            fine = self.pool(self.fine(x))  # 1/2
            h = torch.cat([up_to(h, fine), fine], 1)
            return up_to(self.head(h), x)

    return {"unet_s": UNetS, "resnet_lite": ResNetLite, "dilated_cnn": DilatedCNN}


#: the three shipped members: architecture, preprocessing, output kind, ensemble role
BUILTIN_MEMBERS: dict[str, dict[str, Any]] = {
    "unet_s_256x192": {
        "arch": "unet_s",
        "arch_kwargs": {"widths": [16, 24, 32, 48, 64], "coords": True},
        "preprocess": {"input_size": [256, 192], "multiple_of": 32},
        "output_kind": "relative_depth",
        "role": "midas_like",
    },
    "resnet_lite_160x120": {
        "arch": "resnet_lite",
        "arch_kwargs": {"widths": [24, 32, 64, 96], "coords": True},
        "preprocess": {"input_size": [160, 120], "multiple_of": 8},
        "output_kind": "relative_depth",
        "role": "secondary_a",
    },
    "dilated_cnn_128x96": {
        "arch": "dilated_cnn",
        "arch_kwargs": {"width": 40, "dilations": [1, 2, 4, 8, 1], "coords": True},
        "preprocess": {"input_size": [128, 96], "multiple_of": 4},
        "output_kind": "relative_depth",
        "role": "secondary_b",
    },
}


def builtin_names() -> list[str]:
    return list(BUILTIN_MEMBERS)


def build_net(arch: str, **kwargs):
    """A fresh (untrained) net: ``arch`` in ``unet_s``, ``resnet_lite``, ``dilated_cnn``."""
    archs = _torch_modules()
    if arch not in archs:
        raise ConfigError(f"arch={arch!r}; choose one of {sorted(archs)}")
    return archs[arch](**kwargs)


def model_from_config(config: dict[str, Any], state_dict=None, threads: int | None = None):
    """A :class:`TorchDepthModel` from a member config (and optionally its weights)."""
    net = build_net(config["arch"], **config.get("arch_kwargs", {}))
    if state_dict is not None:
        net.load_state_dict(state_dict)
    return TorchDepthModel(
        net,
        Preprocess.from_dict(config["preprocess"]),
        config["output_kind"],
        name=config.get("name", config["arch"]),
        threads=threads,
        config=config,
    )


def weights_path(name: str, model_dir: Path | None = None) -> Path:
    return Path(model_dir or MODEL_DIR) / f"{name}.pt"


def load_builtin(
    name: str, model_dir: Path | str | None = None, threads: int | None = None
) -> TorchDepthModel:
    """Load a shipped member from ``data/models/<name>.pt`` (state_dict + config).

    Raises
    ------
    WeightsUnavailableError
        When the file is missing (says how to train it).
    """
    import torch

    path = weights_path(name, Path(model_dir) if model_dir else None)
    if not path.is_file():
        known = ", ".join(builtin_names())
        raise WeightsUnavailableError(
            f"{path}: no weights for depth model {name!r} (built-in members: {known}). "
            f"Train it with `python -m labkit train-depth --member {name}` (add --quick for a "
            "fast low-quality run), or pass model_dir= pointing at a folder with <name>.pt"
        )
    verify_weights(name, path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure
        raise DataFormatError(f"{path}: not a labkit depth checkpoint ({exc})") from exc
    if not isinstance(blob, dict) or "config" not in blob or "state_dict" not in blob:
        raise DataFormatError(f"{path}: expected a dict with 'config' and 'state_dict'")
    try:
        config = dict(blob["config"])
        config["name"] = name
        return model_from_config(config, blob["state_dict"], threads=threads)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        if isinstance(exc, LabkitError):
            raise
        raise DataFormatError(
            f"{path}: the checkpoint does not fit its config ({type(exc).__name__}: {exc}). "
            f"Fix: retrain with `python -m labkit train-depth --member {name}`, or restore "
            "the file"
        ) from exc


def model_card(name: str, model_dir: Path | str | None = None) -> dict[str, Any]:
    """The model card ``data/models/<name>.json`` (training record) of a shipped member.

    Raises
    ------
    WeightsUnavailableError
        No card.
    DataFormatError
        The card is not a JSON object, or its ``weights_sha256`` is not a SHA-256 hex digest.
    """
    path = Path(model_dir or MODEL_DIR) / f"{name}.json"
    if not path.is_file():
        raise WeightsUnavailableError(
            f"{path}: no model card for {name!r}; `python -m labkit train-depth --member {name}`"
        )
    try:
        card = json.loads(path.read_bytes())
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise DataFormatError(
            f"{path}: the model card is not valid JSON ({exc}). Fix: retrain with "
            f"`python -m labkit train-depth --member {name}`, or restore the file"
        ) from exc
    if not isinstance(card, dict):
        raise DataFormatError(f"{path}: a model card is a JSON object, got {type(card).__name__}")
    sha = card.get("weights_sha256")
    if sha is not None and not (
        isinstance(sha, str) and len(sha) == 64 and all(c in "0123456789abcdef" for c in sha)
    ):
        raise DataFormatError(
            f"{path}: weights_sha256 must be 64 lower-case hex digits, got {sha!r}. Fix: "
            f"retrain with `python -m labkit train-depth --member {name}`, or restore the file"
        )
    return card


def weights_sha256(path: Path | str) -> str:
    """SHA-256 hex digest of a weights file (what a model card's ``weights_sha256`` holds)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def verify_weights(name: str, path: Path) -> None:
    """Check the weights file ``path`` against ``weights_sha256`` of its model card beside it.

    A card without the field (or no card) is loaded with a :class:`LabkitWarning`.

    Raises
    ------
    DataFormatError
        The file's SHA-256 differs from the card's: the weights were changed or damaged.
    """
    path = Path(path)
    card_path = path.with_suffix(".json")
    if not card_path.is_file():
        warnings.warn(
            f"{path}: no model card {card_path.name} beside it, so the weights are not "
            f"verified. Fix: retrain with `python -m labkit train-depth --member {name}`",
            LabkitWarning,
            stacklevel=3,
        )
        return
    want = model_card(name, card_path.parent).get("weights_sha256")
    if want is None:
        warnings.warn(
            f"{card_path}: the model card has no weights_sha256, so {path.name} is not "
            f"verified. Fix: retrain with `python -m labkit train-depth --member {name}` "
            "(new cards record it)",
            LabkitWarning,
            stacklevel=3,
        )
        return
    got = weights_sha256(path)
    if got != want:
        raise DataFormatError(
            f"{path}: SHA-256 {got[:16]}... differs from weights_sha256 {want[:16]}... in "
            f"{card_path}: the weights were changed or damaged. Fix: restore the file (git "
            f"checkout of data/models/{path.name}), or retrain with `python -m labkit "
            f"train-depth --member {name}`"
        )
