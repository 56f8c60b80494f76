import json

from reloc.cli import main
from sequences.mcap_bag import write_mcap
from sequences.sevenscenes import SevenScenesSequence
from tests.sequences._helpers import make_sevenscenes


def listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_info_on_a_dataset(tmp_path, capsys):
    make_sevenscenes(tmp_path / "scene")
    before = listing(tmp_path)
    assert main(["info", str(tmp_path / "scene"), "--split", "train", "-o", "rate_hz=10"]) == 0
    out = capsys.readouterr().out
    assert "format: 7scenes" in out and "frames: 3" in out and "rate_hz: 10.000" in out
    assert "duration_s: 0.200" in out and "intrinsics: fx=29.25 fy=29.25 cx=16.00 cy=12.00 32x24" in out
    assert "trajectory_length_m:" in out
    assert listing(tmp_path) == before  # info writes nothing


def test_info_on_a_bag_lists_topics_and_json(tmp_path, capsys):
    make_sevenscenes(tmp_path / "scene")
    bag = write_mcap(SevenScenesSequence(tmp_path / "scene"), tmp_path / "s.mcap", progress=False)
    assert main(["info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "topics:" in out and "/camera/image/compressed  sensor_msgs/CompressedImage  (5 messages)" in out
    assert main(["info", str(bag), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 5 and summary["topics"]["/odom"]["type"] == "nav_msgs/Odometry"


def test_errors_are_one_line_and_exit_2(tmp_path, capsys):
    make_sevenscenes(tmp_path / "scene")
    bad = tmp_path / "scene" / "seq-01" / "frame-000001.pose.txt"
    bad.write_text("1 0 0\n")
    before = listing(tmp_path)
    assert main(["info", str(tmp_path / "scene")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("reloc info: error: ") and f"{bad}:1:" in err
    assert main(["info", str(tmp_path / "nowhere")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    assert main(["info", str(tmp_path)]) == 2  # a folder of no known format
    assert "looked for" in capsys.readouterr().err
    assert main(["info", str(tmp_path / "scene"), "-o", "bogus=1"]) == 2
    assert "takes no option bogus" in capsys.readouterr().err
    assert listing(tmp_path) == before


def test_info_takes_reader_options_in_the_spec_and_intrinsics_as_text(tmp_path, capsys):
    make_sevenscenes(tmp_path / "scene")
    spec = f"{tmp_path / 'scene'}?rate_hz=10&intrinsics=585,585,320,240,640,480"
    assert main(["info", spec]) == 0
    out = capsys.readouterr().out
    assert "rate_hz: 10.000" in out and "intrinsics: fx=585.00 fy=585.00 cx=320.00 cy=240.00 640x480" in out
    assert main(["info", f"{tmp_path / 'scene'}?intrinsics=585,585,320,240"]) == 2
    err = capsys.readouterr().err.strip()
    assert "option intrinsics" in err and "fx,fy,cx,cy,width,height" in err and "got 4 values" in err
    assert main(["info", f"{tmp_path / 'scene'}?rate_hz=10", "-o", "rate_hz=5"]) == 2
    assert "given twice" in capsys.readouterr().err


def test_a_bag_cut_short_is_one_warning_line_and_the_gap_is_listed(tmp_path, capsys):
    from tests.sequences.test_mcap_field import robot_events, write_bag

    whole = write_bag(tmp_path / "whole.mcap", robot_events(60, ground_truth=lambda k: True), chunk_size=16000)
    cut = tmp_path / "run.mcap"
    cut.write_bytes(whole.read_bytes()[: int(0.9 * whole.stat().st_size)])
    assert main(["info", str(cut)]) == 0
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"reloc info: warning: {cut}: truncated at byte")
    assert "frames up to the last complete message" in err[0]
    assert "ground_truth: all" in captured.out and "odometry gaps: none" in captured.out


def test_info_lists_an_odometry_stall(tmp_path, capsys):
    from tests.sequences.test_mcap_field import robot_events, write_bag

    bag = write_bag(tmp_path / "stall.mcap", robot_events(120, odometry=lambda k: not 40 <= k < 90))
    assert main(["info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "ground_truth: none" in out and "odometry gaps: 1" in out
    assert "frames 40-89  (2.333-3.967 s, 1.667 s without odometry)" in out
