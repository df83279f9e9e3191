"""gift_core.atomic: a write killed at any point leaves the old content or the new one, never neither."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gift_core.atomic import recover_dir, replace_dir, write_file

ROOT = Path(__file__).resolve().parent.parent

# Runs replace_dir in a child that dies (os._exit: no cleanup runs) at one step of the swap.
CRASHING_CHILD = textwrap.dedent("""
    import os, shutil, sys
    from pathlib import Path
    import gift_core.atomic as atomic
    out, step = Path(sys.argv[1]), sys.argv[2]
    renames, real_rename, real_rmtree = [], os.rename, shutil.rmtree
    def rename(source, target):
        renames.append(source)
        if (step, len(renames)) in (("aside", 1), ("swap", 2)):
            os._exit(9)
        real_rename(source, target)
    def rmtree(path, **kwargs):
        if step == "delete" and str(path).endswith(".old"):
            os._exit(9)
        real_rmtree(path, **kwargs)
    atomic.os.rename, atomic.shutil.rmtree = rename, rmtree
    with atomic.replace_dir(out) as tmp:
        (tmp / "value.txt").write_text("new")
        if step == "build":
            os._exit(9)
""")


def _folder_value(out: Path) -> str | None:
    return (out / "value.txt").read_text() if (out / "value.txt").exists() else None


# dies while building, before moving the old folder aside, before moving the new one in, before deleting the old
@pytest.mark.parametrize("step", ["build", "aside", "swap", "delete"])
def test_folder_replace_killed_at_each_step_never_leaves_neither(tmp_path, step):
    out = tmp_path / "dataset"
    with replace_dir(out) as tmp:
        (tmp / "value.txt").write_text("old")
    child = subprocess.run([sys.executable, "-c", CRASHING_CHILD, str(out), step], cwd=ROOT,
                           env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True)
    assert child.returncode == 9, child.stderr
    left = sorted(p.name for p in tmp_path.iterdir())
    assert out.exists() or (tmp_path / "dataset.old").exists(), left
    recover_dir(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dataset"], left
    assert _folder_value(out) == ("new" if step == "delete" else "old")
    with replace_dir(out) as tmp:   # the next write works as usual
        (tmp / "value.txt").write_text("next")
    assert _folder_value(out) == "next" and sorted(p.name for p in tmp_path.iterdir()) == ["dataset"]


def test_folder_replace_failure_keeps_old(tmp_path):
    out = tmp_path / "split"
    with replace_dir(out) as tmp:
        (tmp / "value.txt").write_text("old")
    with pytest.raises(RuntimeError):
        with replace_dir(out) as tmp:
            (tmp / "value.txt").write_text("half")
            raise RuntimeError("crash")
    assert _folder_value(out) == "old" and [p.name for p in tmp_path.iterdir()] == ["split"]


def test_a_killed_file_write_leaves_the_old_content_and_its_temp_is_removed_by_the_next(tmp_path):
    path = tmp_path / "goal.png"
    write_file(path, b"old")
    code = ("import os, sys; from gift_core.atomic import write_file\n"
            "def die(tmp):\n    tmp.write_bytes(b'half'); os._exit(9)\n"
            "write_file(sys.argv[1], die)")
    child = subprocess.run([sys.executable, "-c", code, str(path)], cwd=ROOT,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert child.returncode == 9
    assert path.read_bytes() == b"old" and len(list(tmp_path.iterdir())) == 2   # the old file and a dead temp
    write_file(path, b"new")
    assert path.read_bytes() == b"new" and [p.name for p in tmp_path.iterdir()] == ["goal.png"]


def test_file_write_failure_leaves_old_content(tmp_path):
    path = tmp_path / "metrics.json"
    write_file(path, '{"a": 1}')

    def half_then_fail(tmp: Path):
        tmp.write_text('{"a": ')
        raise OSError("disk full")

    with pytest.raises(OSError):
        write_file(path, half_then_fail)
    assert path.read_text() == '{"a": 1}'
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]
    write_file(path, b"raw")
    assert path.read_bytes() == b"raw"


def half_then_fail(path: Path, data: bytes) -> None:
    """A crash mid-write: half of `data` reaches `path`, then the writer dies."""
    Path(path).open("wb").write(data[:len(data) // 2])
    raise OSError("killed mid-write")


def test_use_profile_killed_mid_write_leaves_the_old_params(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from tasks.cli import app

    (tmp_path / "profiles").mkdir()
    (tmp_path / "params.yaml").write_text((ROOT / "params.yaml").read_text())
    (tmp_path / "profiles" / "paper.yaml").write_text((ROOT / "profiles" / "paper.yaml").read_text())
    old = (tmp_path / "params.yaml").read_text()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(Path, "write_text", lambda self, text, *a, **k: half_then_fail(self, text.encode()))
    monkeypatch.setattr(Path, "write_bytes", lambda self, data: half_then_fail(self, data))
    done = CliRunner().invoke(app, ["use-profile", "paper"])
    assert isinstance(done.exception, OSError)
    assert (tmp_path / "params.yaml").read_text() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.yaml", "profiles"]
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)
    assert CliRunner().invoke(app, ["use-profile", "paper"]).exit_code == 0
    assert "profile: paper" in (tmp_path / "params.yaml").read_text()


def test_a_loss_plot_killed_mid_write_leaves_the_old_figure(tmp_path, monkeypatch):
    import io

    from matplotlib.figure import Figure

    from gift_core.loss_plots import overlay

    curve = tmp_path / "loss.csv"
    curve.write_text("step,loss\n0,1.0\n1,0.5\n")
    out = overlay({"a": curve}, tmp_path / "plots" / "loss.png", "loss")
    old = out.read_bytes()
    real = Figure.savefig

    def crash(self, fname, **kwargs):
        buffer = io.BytesIO()
        real(self, buffer, **{**kwargs, "format": "png"})
        half_then_fail(fname, buffer.getvalue())

    monkeypatch.setattr(Figure, "savefig", crash)
    curve.write_text("step,loss\n0,2.0\n1,0.1\n")
    with pytest.raises(OSError, match="mid-write"):
        overlay({"a": curve}, out, "loss")
    assert out.read_bytes() == old and [p.name for p in out.parent.iterdir()] == ["loss.png"]
