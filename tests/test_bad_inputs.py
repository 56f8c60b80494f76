"""Nothing a user made is lost or left half-written: one table of bad inputs, arguments and faults across the
commands. Every case asserts its exit code (2 for an error; 130 / 143 for SIGINT / SIGTERM, as a shell reports
them), exactly one line on stderr naming the file or flag, and the working folder unchanged byte for byte
(names, sizes, contents) apart from what the case allows (a signal during training keeps the last complete
checkpoint, which ``--resume`` continues).

Most cases run ``reloc.cli.main`` in this process; signals, file-size limits, read-only folders and a full
filesystem need a child process. A full disk is simulated with ``ulimit -f`` (RLIMIT_FSIZE: the write fails
with EFBIG, since Python ignores SIGXFSZ), and, where this machine lets us mount one, with a 1 MB tmpfs.
"""

from __future__ import annotations

import hashlib
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from reloc.cli import main

torch.set_num_threads(1)

COLORS = "synthetic:colors?repeats=2&image_size=16"
TINY = {
    "model": {"backbone": "resnet10", "base_width": 8, "image_size": 16, "resize_size": 16, "hidden_dim": 32,
              "embed_dim": 32, "decoder_depth": 2, "encoder_depth": 2},
    "train": {"batch_size": 4, "latent_samples": 4, "val_every": 0, "ckpt_every": 2,
              "augment": {"random_crop": False}},
}
LONG_SEQ = "synthetic:colors?repeats=2&image_size=16&frames=4000"


# --- fixtures: a tiny model and a sequence, made once ------------------------------------------------------

@pytest.fixture(scope="module")
def made(tmp_path_factory):
    d = tmp_path_factory.mktemp("made")
    (d / "tiny.yaml").write_text(yaml.safe_dump(TINY))
    assert main(["train", "--preset", "paper", "--data", COLORS, "--out", str(d / "m.pt"), "--config",
                 str(d / "tiny.yaml"), "--iters", "2", "--seed", "1", "--device", "cpu", "--no-progress"]) == 0
    assert main(["scene", "colors", "--frames", "12", "--out", str(d / "seq"), "--set", "image_size=16",
                 "--no-progress"]) == 0
    assert main(["export", "--checkpoint", str(d / "m.pt"), "--out", str(d / "weights.pt")]) == 0
    bad = torch.load(d / "m.pt", weights_only=False)
    key = next(k for k, v in bad["model_state"].items() if v.is_floating_point())
    bad["model_state"][key] = torch.full_like(bad["model_state"][key], float("nan"))
    torch.save(bad, d / "nan.pt")
    (d / "bad.yaml").write_text("model: [unclosed\n")
    (d / "nanlr.yaml").write_text(yaml.safe_dump({**TINY, "train": {**TINY["train"], "lr": 1e30}}))
    return d


@pytest.fixture
def work(made, tmp_path):
    """A fresh folder holding the inputs (copies) and an existing output of every kind."""
    for name in ("m.pt", "m.pt.yaml", "weights.pt", "nan.pt", "tiny.yaml", "bad.yaml", "nanlr.yaml"):
        shutil.copy2(made / name, tmp_path / name)
    shutil.copytree(made / "seq", tmp_path / "seq")
    (tmp_path / "old.json").write_text('{"keep": true}\n')
    (tmp_path / "old.npz").write_bytes(b"previous samples")
    (tmp_path / "a_dir").mkdir()
    (tmp_path / "a_file").write_text("not a folder\n")
    return tmp_path


def snapshot(d: Path) -> list[tuple[str, int, str]]:
    out = []
    for p in sorted(d.rglob("*")):
        if p.is_file():
            out.append((p.relative_to(d).as_posix(), p.stat().st_size, hashlib.sha256(p.read_bytes()).hexdigest()))
        else:
            out.append((p.relative_to(d).as_posix(), -1, ""))
    return out


def run_inprocess(argv: list[str], capsys) -> tuple[int, list[str]]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = exc.code
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    return rc, err


def child_env() -> dict:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": ""}


def run_child(argv: list[str], cwd: Path, *, preexec=None, prefix=(), timeout=120) -> tuple[int, list[str]]:
    p = subprocess.run([*prefix, sys.executable, "-m", "reloc.cli", *argv], cwd=cwd, capture_output=True, text=True,
                       env=child_env(), preexec_fn=preexec, timeout=timeout)
    return p.returncode, [ln for ln in p.stderr.splitlines() if ln.strip()]


def check_one_line(err: list[str], *names: str) -> None:
    assert len(err) == 1, err
    for name in names:
        assert name in err[0], (name, err[0])
    assert "Traceback" not in err[0]


# --- the in-process table --------------------------------------------------------------------------------

CKPT = ["--checkpoint", "{w}/m.pt"]
SEQ_ARGS = ["--samples", "50", "--particles", "100", "--no-progress", "--device", "cpu"]

# (case id, argv with {w} for the work folder, what the one line must name)
CASES = [
    # an existing output is refused without --overwrite
    ("evaluate: existing --json", ["evaluate", *CKPT, "--data", COLORS + "&n=2", "--json", "{w}/old.json", "--n",
                                   "20", "--no-progress"], ["--json", "old.json", "--overwrite"]),
    ("sample: existing --out", ["sample", *CKPT, "--data", "{w}/seq", "--out", "{w}/old.npz", "--n", "10"],
     ["--out", "old.npz"]),
    ("localize: existing --json", ["localize", *CKPT, "--sequence", "{w}/seq", "--json", "{w}/old.json", *SEQ_ARGS],
     ["--json", "old.json"]),
    ("kidnap: existing --json", ["kidnap", *CKPT, "--scene", "colors", "--runs", "1", "--frames", "10", "--json",
                                 "{w}/old.json", "--no-progress"], ["--json", "old.json"]),
    ("scene: existing --out folder", ["scene", "colors", "--frames", "3", "--out", "{w}/seq", "--no-progress"],
     ["seq", "--overwrite"]),
    ("train: existing --out", ["train", "--preset", "paper", "--config", "{w}/tiny.yaml", "--data", COLORS, "--out",
                               "{w}/m.pt", "--iters", "1", "--no-progress"], ["m.pt"]),
    ("export: existing --out", ["export", *CKPT, "--out", "{w}/weights.pt"], ["--out", "weights.pt"]),
    # an output that is an input of the same run is refused whatever the flags
    ("sample: --out is the checkpoint", ["sample", *CKPT, "--data", "{w}/seq", "--out", "{w}/m.pt", "--overwrite"],
     ["--out", "m.pt", "input"]),
    ("localize: --json inside the input sequence", ["localize", *CKPT, "--sequence", "{w}/seq", "--json",
                                                    "{w}/seq/sequence.json", "--overwrite", *SEQ_ARGS],
     ["--json", "sequence.json", "input"]),
    ("evaluate: --json is the checkpoint", ["evaluate", *CKPT, "--data", COLORS + "&n=2", "--json", "{w}/m.pt",
                                            "--overwrite"], ["--json", "m.pt", "input"]),
    ("export: --out is the checkpoint", ["export", *CKPT, "--out", "{w}/m.pt", "--overwrite"],
     ["--out", "m.pt", "input"]),
    ("localize: --rrd and --json the same file", ["localize", *CKPT, "--sequence", "{w}/seq", "--rrd", "{w}/x.rrd",
                                                  "--json", "{w}/x.rrd", *SEQ_ARGS], ["x.rrd", "same file"]),
    ("train: --out is the config", ["train", "--preset", "paper", "--config", "{w}/tiny.yaml", "--data", COLORS,
                                    "--out", "{w}/tiny.yaml", "--overwrite", "--no-progress"], ["tiny.yaml", "input"]),
    # a directory or a file in the way
    ("evaluate: --json is a directory", ["evaluate", *CKPT, "--data", COLORS + "&n=2", "--json", "{w}/a_dir",
                                         "--overwrite"], ["--json", "a_dir", "directory"]),
    ("localize: --figure under a file", ["localize", *CKPT, "--sequence", "{w}/seq", "--figure",
                                         "{w}/a_file/f.png", *SEQ_ARGS], ["--figure", "a_file", "not a folder"]),
    ("train: --out is a directory", ["train", "--preset", "paper", "--config", "{w}/tiny.yaml", "--data", COLORS,
                                     "--out", "{w}/a_dir", "--overwrite", "--no-progress"], ["a_dir", "directory"]),
    ("demo: --out is a file", ["demo", "--out", "{w}/a_file", "--no-progress"], ["--out", "a_file"]),
    # diverged or broken models
    ("train: a learning rate that diverges", ["train", "--preset", "paper", "--config", "{w}/nanlr.yaml", "--data",
                                              COLORS, "--out", "{w}/new.pt", "--iters", "6", "--no-progress"],
     ["iteration", "new.pt"]),
    ("evaluate: checkpoint with NaN weights", ["evaluate", "--checkpoint", "{w}/nan.pt", "--data", COLORS + "&n=2",
                                               "--json", "{w}/e.json"], ["nan.pt"]),
    ("sample: checkpoint with NaN weights", ["sample", "--checkpoint", "{w}/nan.pt", "--data", "{w}/seq", "--out",
                                             "{w}/s.npz"], ["nan.pt"]),
    # resume mismatches
    ("train: resume with other --data", ["train", "--data", "synthetic:colors?repeats=3&image_size=16", "--out",
                                         "{w}/m.pt", "--resume", "--iters", "4", "--no-progress"], ["--data"]),
    ("train: resume with other --method", ["train", "--data", COLORS, "--out", "{w}/m.pt", "--resume", "--method",
                                           "mdn", "--iters", "4", "--no-progress"], ["--method"]),
    ("train: resume from weights only", ["train", "--data", COLORS, "--out", "{w}/weights.pt", "--resume",
                                         "--iters", "4", "--no-progress"], ["weights.pt"]),
    # argument values and resource limits, refused before any work
    ("sample: --n too large for memory", ["sample", *CKPT, "--data", "{w}/seq", "--out", "{w}/s.npz", "--n",
                                          "100000000000"], ["--n"]),
    ("localize: --particles too large for memory", ["localize", *CKPT, "--sequence", "{w}/seq", "--particles",
                                                    "10000000000", "--samples", "50", "--no-progress"],
     ["--particles"]),
    ("localize: negative --frames", ["localize", *CKPT, "--sequence", "{w}/seq", "--frames", "-3", *SEQ_ARGS],
     ["--frames"]),
    ("scene: negative --rate", ["scene", "colors", "--rate", "-3", "--out", "{w}/new_seq"], ["--rate"]),
    ("scene: --set with a wrong type", ["scene", "ceiling", "--set", "n_landmarks=abc", "--out", "{w}/new_seq"],
     ["n_landmarks"]),
    ("localize: a reader option of the wrong type", ["localize", *CKPT, "--sequence",
                                                     "synthetic:colors?image_size=16&frames=abc", *SEQ_ARGS],
     ["frames"]),
    ("sample: --frame past the end", ["sample", *CKPT, "--data", "{w}/seq", "--frame", "50", "--out",
                                      "{w}/s.npz"], ["--frame"]),
    ("kidnap: --runs 0", ["kidnap", *CKPT, "--scene", "colors", "--runs", "0", "--json", "{w}/k.json"], ["--runs"]),
    ("evaluate: --gamma above 1", ["evaluate", *CKPT, "--data", COLORS + "&n=2", "--json", "{w}/e.json", "--gamma",
                                   "2"], ["--gamma"]),
    ("localize: --samples 0", ["localize", *CKPT, "--sequence", "{w}/seq", "--samples", "0", "--no-progress"],
     ["--samples"]),
    ("sample: --importance-factor 0", ["sample", *CKPT, "--data", "{w}/seq", "--out", "{w}/s.npz",
                                       "--importance-factor", "0"], ["--importance-factor"]),
    # unusable inputs
    ("evaluate: missing checkpoint", ["evaluate", "--checkpoint", "{w}/nope.pt", "--data", COLORS + "&n=2",
                                      "--json", "{w}/e.json"], ["nope.pt"]),
    ("localize: missing sequence", ["localize", *CKPT, "--sequence", "{w}/nope", *SEQ_ARGS], ["nope"]),
    ("train: broken --config YAML", ["train", "--preset", "paper", "--config", "{w}/bad.yaml", "--data", COLORS,
                                     "--out", "{w}/new.pt", "--no-progress"], ["bad.yaml"]),
]


@pytest.mark.parametrize("argv, names", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_refused_in_one_line_and_nothing_changes(work, capsys, argv, names):
    before = snapshot(work)
    rc, err = run_inprocess([a.format(w=work) for a in argv], capsys)
    assert rc == 2, err
    check_one_line(err, *names)
    assert snapshot(work) == before


# --- faults that need a child process ----------------------------------------------------------------------

def _file_size_limit(n_bytes: int):
    def set_limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (n_bytes, resource.RLIM_INFINITY))
    return set_limit


@pytest.mark.parametrize("argv, limit, names", [
    (["localize", *CKPT, "--sequence", "{w}/seq", "--rrd", "{w}/out/a.rrd", "--json", "{w}/out/a.json", *SEQ_ARGS],
     200_000, ["--rrd", "a.rrd", "space"]),
    (["evaluate", *CKPT, "--data", COLORS + "&n=2", "--json", "{w}/out/e.json", "--n", "20", "--no-progress"], 100,
     ["--json", "e.json", "file too large"]),
    (["train", "--preset", "paper", "--config", "{w}/tiny.yaml", "--data", COLORS, "--out", "{w}/out/t.pt", "--iters",
      "1", "--no-progress"], 50_000, ["t.pt", "cannot write"]),
    (["sample", *CKPT, "--data", "{w}/seq", "--out", "{w}/out/s.npz", "--n", "2000"], 1000,
     ["--out", "s.npz", "file too large"]),
], ids=["localize --rrd", "evaluate --json", "train --out", "sample --out"])
def test_a_full_disk_is_one_line_and_leaves_nothing(work, argv, limit, names):
    (work / "out").mkdir()
    before = snapshot(work)
    rc, err = run_child([a.format(w=work) for a in argv], work, preexec=_file_size_limit(limit))
    assert rc == 2, err
    check_one_line(err, *names)
    assert snapshot(work) == before


def _can_mount_tmpfs() -> bool:
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    probe = Path("/tmp") / f"tmpfs-probe-{os.getpid()}"
    probe.mkdir(exist_ok=True)
    mount = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(probe)], capture_output=True)
    ok = mount.returncode == 0
    if ok:
        subprocess.run(["umount", str(probe)], check=True)
    probe.rmdir()
    return ok


@pytest.mark.skipif(not _can_mount_tmpfs(), reason="mounting a tmpfs needs root here")
@pytest.mark.parametrize("fill", [False, True], ids=["nearly full", "no space at all"])
def test_a_small_tmpfs_fills_up_without_a_hang_or_a_truncated_recording(work, fill):
    disk = work / "disk"
    disk.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], check=True)
    try:
        if fill:
            with open(disk / "filler", "wb") as f, pytest.raises(OSError):
                f.write(b"\0" * 2_000_000)
        before = snapshot(work)
        rc, err = run_child(["localize", "--checkpoint", str(work / "m.pt"), "--sequence", LONG_SEQ,
                             "--rrd", str(disk / "a.rrd"), "--json", str(disk / "a.json"), *SEQ_ARGS], work,
                            timeout=120)
        assert rc == 2, err
        check_one_line(err, "--rrd", "a.rrd", "space")
        assert snapshot(work) == before
    finally:
        subprocess.run(["umount", str(disk)], check=True)


def _no_dac_override() -> list[str]:
    """Root ignores permission bits; without CAP_DAC_OVERRIDE it obeys them like any user."""
    if os.geteuid() != 0:
        return []
    if not shutil.which("setpriv"):
        pytest.skip("running as root without setpriv: a read-only folder cannot be simulated")
    return ["setpriv", "--bounding-set", "-dac_override,-dac_read_search"]


@pytest.mark.parametrize("argv, names", [
    (["localize", *CKPT, "--sequence", "{w}/seq", "--rrd", "{w}/ro/a.rrd", *SEQ_ARGS], ["--rrd", "ro", "permission"]),
    (["train", "--preset", "paper", "--config", "{w}/tiny.yaml", "--data", COLORS, "--out", "{w}/ro/t.pt", "--iters",
      "1", "--no-progress"], ["--out", "ro", "permission"]),
    (["scene", "colors", "--frames", "3", "--out", "{w}/ro/s", "--no-progress"], ["ro", "permission"]),
], ids=["localize --rrd", "train --out", "scene --out"])
def test_a_read_only_folder_is_refused_before_any_work(work, argv, names):
    (work / "ro").mkdir()
    (work / "ro").chmod(0o555)
    try:
        before = snapshot(work)
        t0 = time.perf_counter()
        rc, err = run_child([a.format(w=work) for a in argv], work, prefix=_no_dac_override())
        assert rc == 2, err
        check_one_line(err, *names)
        assert snapshot(work) == before
        assert time.perf_counter() - t0 < 60
    finally:
        (work / "ro").chmod(0o755)


# --- signals ----------------------------------------------------------------------------------------------

def _start(argv: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "reloc.cli", *argv], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=child_env())


def _wait_for(cond, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    t0 = time.perf_counter()
    while not cond():
        assert proc.poll() is None, proc.communicate()
        assert time.perf_counter() - t0 < timeout, "the condition never came"
        time.sleep(0.02)


def _stop(proc: subprocess.Popen, sig: int, *names: str) -> None:
    """Send ``sig``; the command must end as a shell reports it (128 + the signal) with one line naming it."""
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=60)
    err = [ln for ln in stderr.splitlines() if ln.strip()]
    assert proc.returncode == 128 + sig, err
    check_one_line(err, "interrupted", signal.Signals(sig).name, *names)


def _temps(d: Path) -> list[Path]:
    return [p for p in d.rglob(".*") if ".tmp-" in p.name]


@pytest.mark.parametrize("sig, point", [
    (signal.SIGTERM, "recording opened"), (signal.SIGINT, "mid-run"), (signal.SIGTERM, "mid-run"),
], ids=["SIGTERM at the first frame", "SIGINT mid-run", "SIGTERM mid-run"])
def test_localize_interrupted_leaves_nothing(work, sig, point):
    out = work / "out"
    out.mkdir()
    before = snapshot(work)
    proc = _start(["localize", "--checkpoint", str(work / "m.pt"), "--sequence", LONG_SEQ, "--rrd", str(out / "a.rrd"),
                   "--json", str(out / "a.json"), "--tum", str(out / "a.tum"), "--figure", str(out / "a.png"),
                   *SEQ_ARGS], work)
    if point == "recording opened":
        _wait_for(lambda: any(p.suffix == ".rrd" for p in _temps(out)), proc)
    else:
        _wait_for(lambda: any(p.stat().st_size > 200_000 for p in _temps(out) if p.is_file()), proc)
    _stop(proc, sig)
    assert snapshot(work) == before


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_train_interrupted_keeps_only_complete_checkpoints(work, sig):
    """Before its first checkpoint a training leaves nothing; after one, that checkpoint (complete, resumable)
    and nothing else."""
    # no --preset: the machine's recipe (cpu here), whose one line "recipe: ..." marks the early point
    cfg = {**TINY, "train": {**TINY["train"], "ckpt_every": 20, "ambiguous_fraction": 0.0}}
    (work / "slow.yaml").write_text(yaml.safe_dump(cfg))
    out = work / "out"
    out.mkdir()
    before = snapshot(work)
    argv = ["train", "--config", str(work / "slow.yaml"), "--data", COLORS, "--out", str(out / "t.pt"), "--iters",
            "100000", "--device", "cpu", "--no-progress"]
    # early: the recipe line is printed after the arguments are checked, before the data and the model are made
    proc = _start(argv, work)
    _wait_for(lambda: proc.stdout.readline().startswith("recipe:"), proc)
    _stop(proc, sig)
    assert snapshot(work) == before
    # mid-run: once the first checkpoint is written
    proc = _start(argv, work)
    _wait_for(lambda: (out / "t.pt.yaml").exists(), proc)
    _stop(proc, sig, "t.pt")
    assert _temps(work) == []
    assert sorted(p.name for p in out.iterdir()) == ["t.pt", "t.pt.yaml"]
    ck = torch.load(out / "t.pt", weights_only=False)
    assert ck["iteration"] % 20 == 0 and np.isfinite(ck["iteration"])
