"""Reading what the project writes, and odd but valid images, prints nothing to stderr: no torch, libpng or
OpenCV warnings (C libraries write theirs straight to file descriptor 2, so capfd and a fresh process check)."""

import os
import struct
import subprocess
import sys
import warnings
import zlib

import cv2
import numpy as np
import pytest
import torch

from reloc.config import ModelConfig, TrainConfig
from reloc.data import images_to_batch, read_image
from reloc.errors import InputError
from reloc.models import build_model
from reloc.models.base import PoseNormalization
from reloc.models.checkpoint import save_checkpoint
from sequences._common import decode_image_rgb
from sequences.mcap_bag import McapSequence, write_mcap
from sequences.synthetic import make_scene

SIZE = 128  # the ceiling scene's images: at this model size nothing is resized, so torch wraps the decoded array


@pytest.fixture(scope="module")
def raw_bag(tmp_path_factory):
    seq = make_scene("ceiling").sequence(n_frames=3, seed=2)
    return write_mcap(seq, tmp_path_factory.mktemp("raw") / "raw.mcap", image_format="raw", progress=False)


def _png_with_chunk(kind: bytes, body: bytes, rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    png = buf.tobytes()
    chunk = struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
    return png[:33] + chunk + png[33:]  # after the signature (8) and IHDR (25)


RGB = np.random.default_rng(0).integers(0, 256, (12, 10, 3), dtype=np.uint8)
# An iCCP chunk whose profile libpng rejects ("libpng warning: iCCP: too short"); OpenCV ignores the profile.
ODD_PNG = _png_with_chunk(b"iCCP", b"icc\0\0" + zlib.compress(b"\0" * 132), RGB)


def test_raw_images_decode_to_writable_arrays(raw_bag):
    seq = McapSequence(raw_bag)
    images = [seq[0].image, *(f.image for f in seq)]
    assert all(im.flags.writeable for im in images)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        batch = images_to_batch(images, ModelConfig(image_size=SIZE, resize_size=SIZE))
    assert torch.equal(batch[0], torch.from_numpy(seq[0].image))


def test_odd_pngs_decode_silently_and_exactly(tmp_path, capfd):
    path = tmp_path / "odd.png"
    path.write_bytes(ODD_PNG)
    assert np.array_equal(decode_image_rgb(ODD_PNG, "odd.png"), RGB)
    assert np.array_equal(read_image(path), RGB)
    with pytest.raises(InputError, match="not an image"):
        read_image(tmp_path / "missing.png")
    (tmp_path / "text.png").write_text("not an image")
    with pytest.raises(InputError, match="not an image"):
        read_image(tmp_path / "text.png")
    out, err = capfd.readouterr()
    assert err == "" and out == ""


def test_evaluate_over_a_raw_bag_prints_nothing_to_stderr(raw_bag, tmp_path):
    """In a fresh process: torch warns once per process, so an earlier test could have used up the warning."""
    model = build_model("cvae", ModelConfig(backbone="resnet10", base_width=8, image_size=SIZE, resize_size=SIZE,
                                            hidden_dim=32, embed_dim=32, decoder_depth=2, encoder_depth=2),
                        PoseNormalization((0.0, 0.0, 0.0), 2.0))
    ckpt = save_checkpoint(tmp_path / "m.pt", model, TrainConfig(), iteration=0)
    odd = tmp_path / "odd.png"
    odd.write_bytes(ODD_PNG)
    script = (
        "import sys; from reloc.cli import main\n"
        f"assert main(['info', {str(raw_bag)!r}]) == 0\n"
        f"assert main(['evaluate', '--checkpoint', {str(ckpt)!r}, '--data', {str(raw_bag)!r}, '--json', "
        f"{str(tmp_path / 'e.json')!r}, '--n', '8', '--device', 'cpu', '--no-progress']) == 0\n"
        f"assert main(['sample', '--checkpoint', {str(ckpt)!r}, '--image', {str(odd)!r}, '--n', '4', '--out', "
        f"{str(tmp_path / 's.npz')!r}, '--device', 'cpu']) == 0\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    assert (tmp_path / "e.json").is_file() and (tmp_path / "s.npz").is_file()
