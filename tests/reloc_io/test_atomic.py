"""The output policy: outputs checked up front, written under temporary names, renamed into place together."""

import os
import resource
import subprocess
import sys

import pytest

from reloc_io import OutputError, OutputExistsError, OutputSet, atomic_output, check_output


def listing(d):
    return sorted((p.relative_to(d).as_posix(), p.stat().st_size) for p in d.rglob("*"))


def test_outputs_appear_together_or_not_at_all(tmp_path):
    with OutputSet({"--a": tmp_path / "a.json", "--b": tmp_path / "b.txt"}) as outs:
        outs.tmp("--a").write_text("1")
        outs.tmp("--b").write_text("2")
        assert listing(tmp_path) != [] and not (tmp_path / "a.json").exists()  # only temporaries so far
        outs.commit()
    assert [n for n, _ in listing(tmp_path)] == ["a.json", "b.txt"]

    with pytest.raises(ZeroDivisionError), OutputSet({"--c": tmp_path / "c.json"}) as outs:
        outs.tmp("--c").write_text("half")
        raise ZeroDivisionError
    assert [n for n, _ in listing(tmp_path)] == ["a.json", "b.txt"]


def test_an_interrupt_removes_every_temporary(tmp_path):
    with pytest.raises(KeyboardInterrupt), OutputSet({"--a": tmp_path / "a", "--b": tmp_path / "b"}) as outs:
        outs.tmp("--a").write_text("x")
        outs.tmp("--b").write_text("y")
        raise KeyboardInterrupt
    assert listing(tmp_path) == []


@pytest.mark.parametrize("case", ["exists", "input", "inside-input", "directory", "same-twice", "parent-is-file"])
def test_refused_before_any_work_naming_the_flag(tmp_path, case):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "seq.json").write_text("{}")
    (tmp_path / "old.json").write_text("keep")
    (tmp_path / "dir.json").mkdir()
    (tmp_path / "file").write_text("")
    before = listing(tmp_path)
    outputs, inputs, match = {
        "exists": ({"--json": tmp_path / "old.json"}, {}, "--json .*old.json: already exists"),
        "input": ({"--out": tmp_path / "in" / "seq.json"}, {"--checkpoint": tmp_path / "in" / "seq.json"},
                  "--out .*: is an input of this run \\(--checkpoint"),
        "inside-input": ({"--json": tmp_path / "in" / "new.json"}, {"--sequence": tmp_path / "in"},
                         "is an input of this run \\(--sequence"),
        "directory": ({"--json": tmp_path / "dir.json"}, {}, "--json .*dir.json: a directory is in the way"),
        "same-twice": ({"--json": tmp_path / "x.rrd", "--rrd": tmp_path / "x.rrd"}, {},
                       "--rrd .*x.rrd: the same file as --json"),
        "parent-is-file": ({"--json": tmp_path / "file" / "x.json"}, {}, "--json .*: .*file is not a folder"),
    }[case]
    with pytest.raises(OutputError, match=match):
        OutputSet(outputs, inputs=inputs)
    assert listing(tmp_path) == before


def test_an_input_is_refused_even_with_overwrite(tmp_path):
    ck = tmp_path / "t.pt"
    ck.write_bytes(b"weights")
    with pytest.raises(OutputError, match="is an input"):
        check_output(ck, flag="--out", overwrite=True, inputs={"--checkpoint": ck})
    assert ck.read_bytes() == b"weights"
    assert isinstance(OutputExistsError("x"), OutputError)


def test_non_path_inputs_are_ignored(tmp_path):
    check_output(tmp_path / "a.json", flag="--json", inputs={"--checkpoint": "oracle",
                                                              "--sequence": "synthetic:ceiling?frames=3"})


@pytest.mark.skipif(os.geteuid() == 0 and not os.path.exists("/usr/bin/setpriv"), reason="root writes anywhere")
def test_an_unwritable_folder_is_refused_up_front(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    code = ("import sys; from reloc_io import check_output\n"
            "try:\n    check_output(sys.argv[1], flag='--json')\nexcept Exception as e:\n    print(e)")
    cmd = [sys.executable, "-c", code, str(ro / "a.json")]
    if os.geteuid() == 0:  # without CAP_DAC_OVERRIDE root obeys the permission bits too
        cmd = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search", *cmd]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    ro.chmod(0o755)
    assert "--json" in out and "cannot write to" in out and "permission denied" in out
    assert listing(ro) == []


def _limit_file_size():
    resource.setrlimit(resource.RLIMIT_FSIZE, (1000, resource.RLIM_INFINITY))


def test_a_failed_write_is_one_error_naming_the_final_path_and_leaves_nothing(tmp_path):
    """ulimit -f stands in for a full disk: the write fails with EFBIG (Python ignores SIGXFSZ)."""
    code = ("import sys\nfrom reloc_io import OutputSet, atomic_output\n"
            "try:\n    with OutputSet({'--json': sys.argv[1]}) as o:\n"
            "        o.tmp('--json').write_bytes(b'x' * 5000)\n"
            "        o.commit()\nexcept Exception as e:\n    print(type(e).__name__, e)\n"
            "try:\n    with atomic_output(sys.argv[2]) as t:\n        t.write_bytes(b'x' * 5000)\n"
            "except Exception as e:\n    print(type(e).__name__, e)\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "a.json"), str(tmp_path / "b.bin")],
                         capture_output=True, text=True, check=True, preexec_fn=_limit_file_size).stdout.splitlines()
    assert out[0].startswith("OutputError --json ")
    assert out[0].endswith("a.json: cannot write: file too large (the file-size limit, ulimit -f, or the filesystem's)")
    assert out[1].startswith("OutputError ") and "b.bin: cannot write: file too large" in out[1]
    assert listing(tmp_path) == []


def test_atomic_output_replaces_only_when_complete(tmp_path):
    p = tmp_path / "x.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(p) as tmp:
        tmp.write_text("new, half")
        raise RuntimeError
    assert p.read_text() == "old" and listing(tmp_path) == [("x.txt", 3)]
    with atomic_output(p) as tmp:
        tmp.write_text("new")
    assert p.read_text() == "new"
