"""Every command refuses a bad argument or reader option before any work: one stderr line naming the flag, exit
status 2, nothing written. Checkpoints named here do not exist: the arguments are refused before one is loaded."""

import pytest

from reloc.cli import main
from reloc.cli.args import available_memory, format_bytes
from sequences.mcap_bag import write_mcap
from sequences.sevenscenes import SevenScenesSequence
from sequences.synthetic import ConfigFieldError, make_scene
from tests.sequences._helpers import make_sevenscenes

COLORS = "synthetic:colors?image_size=16"
NO_CKPT = "{d}/none.pt"


@pytest.fixture(scope="module")
def readable(tmp_path_factory):
    """A 7-Scenes folder and an MCAP bag, outside the tmp_path each case checks."""
    root = tmp_path_factory.mktemp("readable")
    make_sevenscenes(root / "scene")
    write_mcap(SevenScenesSequence(root / "scene"), root / "s.mcap", progress=False)
    return root


def listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def run_cli(argv, capsys) -> tuple[int, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse refuses a value while parsing
        rc = exc.code
    return rc, capsys.readouterr().err


CASES = [
    # sample
    (["sample", "--checkpoint", NO_CKPT, "--image", "{d}/x.png", "--out", "{d}/o/s.npz", "--n", "0"], "--n"),
    (["sample", "--checkpoint", NO_CKPT, "--image", "{d}/x.png", "--out", "{d}/o/s.npz", "--n", "abc"], "--n"),
    (["sample", "--checkpoint", NO_CKPT, "--image", "{d}/x.png", "--out", "{d}/o/s.npz", "--n", "1000000000"],
     "--n 1000000000: needs about"),
    (["sample", "--checkpoint", NO_CKPT, "--data", COLORS, "--out", "{d}/o/s.npz", "--frame", "-1"], "--frame"),
    (["sample", "--checkpoint", NO_CKPT, "--data", COLORS + "&n=3", "--out", "{d}/o/s.npz", "--frame", "3"],
     "--frame 3: expected a frame index in 0..2"),
    (["sample", "--checkpoint", NO_CKPT, "--image", "{d}/x.png", "--out", "{d}/o/s.npz", "--frame", "2"],
     "--frame 2: only with --data"),
    (["sample", "--checkpoint", NO_CKPT, "--image", "{d}/x.png", "--out", "{d}/o/s.npz", "--axes", "x"],
     "--axes x: only with --plot"),
    (["sample", "--checkpoint", NO_CKPT, "--image", "{d}/x.png", "--out", "{d}/o/s.npz", "--plot", "{d}/o/p.png",
      "--axes", "q,w"], "--axes"),
    (["sample", "--checkpoint", NO_CKPT, "--image", "{d}/x.png", "--out", "{d}/o/s.npz", "--seed", "-1"], "--seed"),
    (["sample", "--checkpoint", NO_CKPT, "--image", "{d}/x.png", "--out", "{d}/o/s.npz", "--importance-factor", "0"],
     "--importance-factor"),
    (["sample", "--checkpoint", NO_CKPT, "--data", "synthetic:colors?n=abc", "--out", "{d}/o/s.npz"], "option n:"),
    (["sample", "--checkpoint", NO_CKPT, "--image", "{d}/x.png", "--data", COLORS, "--out", "{d}/o/s.npz"],
     "--data"),
    # evaluate
    (["evaluate", "--checkpoint", NO_CKPT, "--data", COLORS, "--json", "{d}/o/e.json", "--gamma", "2"], "--gamma"),
    (["evaluate", "--checkpoint", NO_CKPT, "--data", COLORS, "--json", "{d}/o/e.json", "--gamma", "0"], "--gamma"),
    (["evaluate", "--checkpoint", NO_CKPT, "--data", COLORS, "--json", "{d}/o/e.json", "--batch-size", "0"],
     "--batch-size"),
    (["evaluate", "--checkpoint", NO_CKPT, "--data", COLORS, "--json", "{d}/o/e.json", "--n", "100000000",
      "--batch-size", "100"], "--n 100000000 with --batch-size 100: needs about"),
    (["evaluate", "--checkpoint", NO_CKPT, "--data", COLORS + "&repeats=x", "--json", "{d}/o/e.json"],
     "option repeats: expected an integer"),
    # localize
    (["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling", "--frames", "-3"], "--frames"),
    (["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling", "--particles", "10000000"],
     "--particles"),
    (["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling", "--particles", "0"], "--particles"),
    (["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling", "--samples", "0"], "--samples"),
    (["localize", "--checkpoint", NO_CKPT, "--sequence", "synthetic:ceiling", "--samples", "1000000000"],
     "--samples 1000000000: needs about"),
    (["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling?frames=abc"], "option frames"),
    (["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling?frames=10&kidnap_at=10"],
     "option kidnap_at: expected an integer in 1..9, got 10"),
    (["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling?rate_hz=-1"], "option rate_hz"),
    (["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling?n_landmarks=abc"],
     "option n_landmarks: expected an integer, got 'abc'"),
    (["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling", "--importance-factor", "2"],
     "--importance-factor"),
    (["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling", "--proposal", "bogus"],
     "--proposal: invalid choice"),
    (["localize", "--checkpoint", "oracle"], "--sequence"),
    # kidnap
    (["kidnap", "--checkpoint", "oracle", "--json", "{d}/o/k.json", "--runs", "0"], "--runs"),
    (["kidnap", "--checkpoint", "oracle", "--json", "{d}/o/k.json", "--frames", "1"], "--frames"),
    (["kidnap", "--checkpoint", "oracle", "--json", "{d}/o/k.json", "--kidnap-at", "300"],
     "--kidnap-at 300: expected a frame in 1..299"),
    (["kidnap", "--checkpoint", "oracle", "--json", "{d}/o/k.json", "--kidnap-at", "0"], "--kidnap-at"),
    (["kidnap", "--checkpoint", "oracle", "--json", "{d}/o/k.json", "--first-seed", "-5"], "--first-seed"),
    (["kidnap", "--checkpoint", "oracle", "--json", "{d}/o/k.json", "--layout-seed", "-1"], "--layout-seed"),
    (["kidnap", "--checkpoint", "oracle", "--json", "{d}/o/k.json", "--particles", "2000000"], "--particles"),
    # scene
    (["scene", "ceiling", "--out", "{d}/o/seq", "--rate", "-3"], "--rate"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--rate", "0"], "--rate"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--frames", "0"], "--frames"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--frames", "2000000"], "--frames"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--frames", "40", "--kidnap-at", "40"], "--kidnap-at 40"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--set", "n_landmarks=abc"],
     "--set n_landmarks=abc: expected an integer, got 'abc'"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--set", "nosuchfield=1"], "--set nosuchfield=1: unknown"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--set", "n_landmarks=99"], "--set n_landmarks=99: expected"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--set", "px_per_m=1000"], "--set px_per_m=1000"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--set", "image_size"], "--set image_size: expected FIELD=VALUE"),
    (["scene", "colors", "--out", "{d}/o/seq", "--training", "--kidnap-at", "5"], "--kidnap-at"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--layout-seed", "-1"], "--layout-seed"),
    (["scene", "kitchen", "--out", "{d}/o/seq"], "name: invalid choice: 'kitchen'"),
    (["scene", "ceiling", "--out", "{d}/o/seq", "--bogus"], "unrecognized arguments: --bogus"),
    # info: reader options
    (["info", "{r}/scene", "-o", "rate_hz=abc"], "option rate_hz: expected a number > 0, got 'abc'"),
    (["info", "{r}/s.mcap", "-o", "max_time_gap_s=abc"], "option max_time_gap_s"),
    (["info", "{r}/s.mcap", "-o", "image_topic=5"], "option image_topic"),
    (["info", "{r}/s.mcap", "-o", "nosuch=1"], "takes no option nosuch"),
    (["info", "{r}/scene", "-o", "odometry_seed=-1"], "option odometry_seed"),
    (["info", "{r}/scene", "-o", 'intrinsics={{"fx": 1}}'], "option intrinsics"),
    (["info", "{r}/scene", "-o", "noequals"], "-o/--option"),
    (["info", "{r}/scene", "--split", "train", "-o", "split=test"], "split"),
    # demo, train (the parser's one line)
    (["demo", "--out", "{d}/o/demo", "--iters", "0"], "--iters"),
    (["demo", "--out", "{d}/o/demo", "--iters", "5"], "--iters 5: only with --retrain"),
    (["train", "--data", COLORS, "--out", "{d}/o/m.pt", "--iters", "abc"], "--iters"),
]


@pytest.mark.parametrize("argv, names", CASES, ids=[" ".join(a[:1] + a[-2:]) for a, _ in CASES])
def test_a_bad_argument_is_one_line_exit_2_and_writes_nothing(argv, names, tmp_path, readable, capsys):
    before = listing(tmp_path)
    argv = [a.format(d=tmp_path, r=readable) for a in argv]
    rc, err = run_cli(argv, capsys)
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].strip(), err
    assert lines[0].startswith(f"reloc {argv[0]}: error: "), lines[0]
    assert names in lines[0], lines[0]
    assert "Traceback" not in err
    assert listing(tmp_path) == before


def test_memory_estimates_name_the_flag_and_both_amounts(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("reloc.cli.args.available_memory", lambda: 100_000_000)
    rc, err = run_cli(["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling", "--particles",
                       "500000"], capsys)
    assert rc == 2 and err.strip() == "reloc localize: error: --particles 500000: needs about 512 MB, 100 MB available"
    rc, err = run_cli(["sample", "--checkpoint", str(tmp_path / "none.pt"), "--image", str(tmp_path / "x.png"),
                       "--out", str(tmp_path / "s.npz"), "--n", "100000"], capsys)
    assert rc == 2 and "--n 100000: needs about 286 MB, 100 MB available" in err
    assert listing(tmp_path) == []


def test_memory_helpers():
    assert available_memory() > 0  # MemAvailable here; sysconf elsewhere
    assert [format_bytes(b) for b in (512e6, 41.2e9, 2.5e9, 3e3)] == ["512 MB", "41 GB", "2.5 GB", "3 kB"]


def test_scene_fields_take_their_type_and_range():
    scene = make_scene("ceiling", hfov_deg=90, layout_seed=2)  # an int is fine for a float field
    assert isinstance(scene.config.hfov_deg, float) and scene.config.layout_seed == 2
    with pytest.raises(ConfigFieldError, match="n_landmarks: expected an integer, got 'abc'"):
        make_scene("ceiling", n_landmarks="abc")
    with pytest.raises(ConfigFieldError, match="image_size: expected an integer in 8..2048, got 4"):
        make_scene("colors", image_size=4)
    with pytest.raises(ConfigFieldError, match="hfov_deg: expected a number, got True"):
        make_scene("ceiling", hfov_deg=True)


def test_help_still_works(capsys):
    for argv in (["--help"], ["sample", "--help"], ["scene", "--help"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0
        assert "usage: reloc" in capsys.readouterr().out
