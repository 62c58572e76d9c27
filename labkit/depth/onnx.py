"""ONNX backend (onnxruntime) for MiDaS-style exported depth networks.

An exported net maps a normalised ``(1, 3, h, w) float32`` image to a relative depth or
disparity map. Its input size, normalisation and output kind are not in the graph, so
:class:`OnnxDepthModel` takes them as parameters (a :class:`~labkit.depth.models.Preprocess`
and ``output_kind``); files written by :func:`export_onnx` carry them as ONNX metadata
(``labkit.preprocess``, ``labkit.output_kind``) and :func:`load_onnx` reads them back.

Examples
--------
A MiDaS v2.1 small export (256x256, ImageNet normalisation, inverse depth)::

    model = OnnxDepthModel("midas_v21_small_256.onnx",
                           Preprocess((256, 256), keep_aspect=False),
                           output_kind="relative_disparity")
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from labkit.atomic import atomic_path
from labkit.depth.models import (
    Preprocess,
    TorchDepthModel,
    _PreprocessAttrs,
    check_output_kind,
    check_rgb,
    resize_output,
)
from labkit.errors import ConfigError, DataFormatError

__all__ = ["OnnxDepthModel", "export_onnx", "load_onnx"]


class OnnxDepthModel(_PreprocessAttrs):
    """A depth network run by onnxruntime (CPU provider unless ``providers`` says otherwise).

    Parameters
    ----------
    path : str or Path, an ``.onnx`` file
    preprocess : Preprocess or None
        None reads it from the file's ``labkit.preprocess`` metadata.
    output_kind : {"relative_depth", "relative_disparity"} or None
        None reads ``labkit.output_kind`` from the file.
    name : str, default the file stem
    threads : int, default 2, onnxruntime intra-op threads
    providers : list of str, optional
    """

    def __init__(
        self,
        path: str | Path,
        preprocess: Preprocess | None = None,
        output_kind: str | None = None,
        name: str | None = None,
        threads: int = 2,
        providers: list[str] | None = None,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise ConfigError(f"ONNX model {self.path} does not exist; export one first")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(
                str(self.path), opts, providers=providers or ["CPUExecutionProvider"]
            )
        except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own types
            raise DataFormatError(f"{self.path}: onnxruntime cannot load it ({exc})") from exc
        meta = self.session.get_modelmeta().custom_metadata_map
        if preprocess is None:
            if "labkit.preprocess" not in meta:
                raise ConfigError(
                    f"{self.path} has no labkit.preprocess metadata: pass preprocess="
                    "Preprocess(input_size=(w, h), mean=..., std=..., keep_aspect=...)"
                )
            preprocess = Preprocess.from_dict(json.loads(meta["labkit.preprocess"]))
        if output_kind is None:
            if "labkit.output_kind" not in meta:
                raise ConfigError(
                    f"{self.path} has no labkit.output_kind metadata: pass output_kind="
                    "'relative_disparity' (MiDaS) or 'relative_depth'"
                )
            output_kind = meta["labkit.output_kind"]
        self.preprocess = preprocess
        self.output_kind = check_output_kind(output_kind)
        self.name = name or meta.get("labkit.name", self.path.stem)
        self.input_name = self.session.get_inputs()[0].name

    def forward_input(self, x: np.ndarray) -> np.ndarray:
        y = self.session.run(None, {self.input_name: x.astype(np.float32)})[0]
        y = np.asarray(y, dtype=np.float32)
        return y.reshape(y.shape[-2:])

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        rgb = check_rgb(rgb)
        h, w = rgb.shape[:2]
        return resize_output(self.forward_input(self.preprocess(rgb)), w, h)


def export_onnx(
    model: TorchDepthModel,
    path: str | Path,
    image_size: tuple[int, int] = (640, 480),
    opset: int = 17,
    dynamic: bool = False,
) -> Path:
    """Export a :class:`TorchDepthModel` to ONNX with its preprocessing as metadata.

    Parameters
    ----------
    model : TorchDepthModel
    path : output ``.onnx`` file
    image_size : (width, height), the image size whose network input is traced
    opset : int, default 17
    dynamic : bool, default False; True marks height and width as dynamic axes

    Notes
    -----
    Uses the TorchScript exporter (``dynamo=False``): the dynamo exporter needs onnxscript.
    """
    import onnx
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    w, h = model.preprocess.net_size(*image_size)
    dummy = torch.zeros(1, 3, h, w)
    kwargs = {}
    if dynamic:
        kwargs["dynamic_axes"] = {"image": {2: "height", 3: "width"}, "depth": {2: "h", 3: "w"}}
    with torch.inference_mode(False), torch.no_grad():
        torch.onnx.export(
            model.net.eval(),
            (dummy,),
            str(path),
            input_names=["image"],
            output_names=["depth"],
            opset_version=opset,
            dynamo=False,
            **kwargs,
        )
    proto = onnx.load(str(path))
    for key, value in (
        ("labkit.preprocess", json.dumps(model.preprocess.to_dict())),
        ("labkit.output_kind", model.output_kind),
        ("labkit.name", model.name),
    ):
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    with atomic_path(path) as tmp:
        onnx.save(proto, str(tmp))
    return path


def load_onnx(path: str | Path, **kwargs) -> OnnxDepthModel:
    """:class:`OnnxDepthModel` from a file (metadata or keyword arguments give the rest)."""
    return OnnxDepthModel(path, **kwargs)
