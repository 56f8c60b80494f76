"""Where the backbone runs: torch, or ONNX Runtime (a plain dependency; torch where it is not importable).

On a CPU the small backbone of the ``cpu`` recipe is dominated by per-call overhead, not arithmetic: on a 2-core
AMD EPYC (Zen 3) one 128² image ran several times faster in this engine than in torch (channels_last, BatchNorm
folded), and the paper's ResNet-18 at 224² clearly faster too (``benchmarks/bench_engines.py``; the record is
docs/experiments/engines-bench/NOTES.md).
So ``auto`` picks ONNX Runtime for fp32 inference on a CPU when it is importable, torch otherwise (CUDA, bf16,
training). The exported graph is the inference copy torch would run (BatchNorm folded), with the CoordConv
channels as a constant (torch.linspace exports as a float64 Range, which makes the first Conv float64, and ONNX
Runtime implements no float64 Conv); its features equal torch's within 1e-5 relative (tested).
"""

from __future__ import annotations

import functools
import io
import warnings

import torch

from reloc.errors import InputError

ENGINES = ("auto", "torch", "onnxruntime")
_default = ["auto"]


def set_default_engine(name: str) -> None:
    """The engine every sampling call of this process uses (the CLI's ``--engine``)."""
    if name not in ENGINES:
        raise InputError(f"--engine {name}: expected one of {', '.join(ENGINES)}")
    if name == "onnxruntime" and not onnxruntime_available():
        raise InputError("--engine onnxruntime: ONNX Runtime is not installed (pip install onnxruntime)")
    _default[0] = name


def default_engine() -> str:
    return _default[0]


@functools.cache
def onnxruntime_available() -> bool:
    try:
        import onnx  # noqa: F401  (the exporter needs it)
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_engine(engine: str | None, device: torch.device, dtype: torch.dtype) -> str:
    """``auto`` -> ``onnxruntime`` for fp32 on a CPU when installed, else ``torch``."""
    engine = engine or default_engine()
    if engine == "auto":
        ok = device.type == "cpu" and dtype == torch.float32 and onnxruntime_available()
        return "onnxruntime" if ok else "torch"
    if engine == "onnxruntime" and (device.type != "cpu" or dtype != torch.float32):
        return "torch"  # the CPU fp32 path only; CUDA and bf16 stay in torch
    return engine


class ExportableFeatures(torch.nn.Module):
    """The feature extractor with its CoordConv channels as a constant buffer (see the module doc)."""

    def __init__(self, features: torch.nn.Module, size: int):
        super().__init__()
        self.features = features
        lin = torch.linspace(-1.0, 1.0, size)
        coords = torch.stack([lin.view(1, size).expand(size, size), lin.view(size, 1).expand(size, size)])
        self.register_buffer("coords", coords[None].clone())

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        f = self.features
        x = (images - f.mean) / f.std
        if f.coord_channels:
            x = torch.cat([x, self.coords.expand(x.shape[0], -1, -1, -1)], dim=1)
        return f.head(f.resnet(x))


def export_onnx(features: torch.nn.Module, image_size: int) -> bytes:
    """The feature extractor as an ONNX model (input ``images`` (B, 3, S, S), output ``features``; the batch axis
    free), for ONNX Runtime here and for other engines (``benchmarks/bench_engines.py`` feeds OpenVINO)."""
    buf = io.BytesIO()
    example = torch.zeros(1, 3, image_size, image_size)
    # dynamo=False: the TorchScript exporter, which needs no onnxscript. Its deprecation and tracer warnings are
    # about the exporter, not the user's run.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(ExportableFeatures(features, image_size).eval(), (example,), buf, input_names=["images"],
                          output_names=["features"], opset_version=17, dynamo=False,
                          dynamic_axes={"images": {0: "batch"}, "features": {0: "batch"}})
    return buf.getvalue()


class OnnxFeatures:
    """A (folded, eval-mode) feature extractor run by ONNX Runtime; call it like the module."""

    def __init__(self, features: torch.nn.Module, image_size: int, threads: int | None = None):
        import onnxruntime as ort

        model = export_onnx(features, image_size)
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        options.inter_op_num_threads = 1
        options.log_severity_level = 3  # errors only: its warnings are not the user's business
        # No spin-waiting after a run: the decoder runs in torch's threads right after, and ONNX Runtime's
        # spinning threads took their cores (1000 samples end to end then took longer than in torch alone).
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.runtime = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = self.runtime.run(None, {"images": x.detach().float().contiguous().numpy()})[0]
        return torch.from_numpy(out)
