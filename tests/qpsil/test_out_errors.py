"""Every verb's output option on a place it cannot write (a file where a
folder goes, a folder under a file, a folder where the file goes, a
read-only folder) is a one-line error, exit 2, before any work; gains the
autopilot's table refuses fail ``push --dry-run`` and ``validate`` before
anything connects or flies."""

from __future__ import annotations

import os
import subprocess

import pytest

from qpsil.cli import main
from tests.sil.fake_session import record_session

from ..tuner.synthmodels import write_model_file


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("inputs")
    log = d / "session.mcap"
    record_session(log, metadata={"scenario_name": "fake", "seed": "7"})
    model = write_model_file(d / "model.json", {"quad/roll": "arx"})
    afile = d / "afile"
    afile.write_text("x")
    return {"log": str(log), "model": str(model), "file": str(afile), "dir": str(d)}


@pytest.fixture(scope="module")
def read_only(tmp_path_factory):
    """A folder nobody may write in: chmod for a user, a read-only tmpfs for
    root (whom permission bits do not stop); skipped where neither works."""
    d = tmp_path_factory.mktemp("ro")
    if os.geteuid() != 0:
        d.chmod(0o555)
        yield str(d)
        d.chmod(0o755)
        return
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(d)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot make a read-only folder as root here: {r.stderr.decode().strip()}")
    try:
        yield str(d)
    finally:
        subprocess.run(["umount", str(d)], capture_output=True)


def _verbs(i: dict, place: str, kind: str) -> list[list[str]]:
    """Command lines whose output (a folder for kind "dir", a file for
    "file") is ``place``."""
    if kind == "dir":
        return [["run", "hover", "--quiet", "--no-gcs", "--out", place],
                ["autotune", "--out", place],
                ["validate", i["gains"], "--no-predict", "--quiet", "--out", place],
                ["log", "export", i["log"], "--csv", place],
                ["tune", i["model"], "-o", i["dir"] + "/g.toml", "--quiet", "--population", "5",
                 "--generations", "1", "--plots", place]]
    return [["sysid", i["log"], "-o", place],
            ["tune", i["model"], "-o", place, "--quiet", "--population", "5", "--generations", "1"],
            ["log", "plot", i["log"], "-o", place],
            ["log", "recover", i["log"], "--force", "-o", place]]


def _gains(tmp_path, kd: str = "0.07") -> str:
    p = tmp_path / "gains.toml"
    p.write_text(f'format = "qpsil-gains"\nversion = 1\n\n[provenance]\ntool = "test"\n\n[[gains]]\n'
                 f'mode = "quad"\naxis = "roll"\nkp = 1.8\nki = 0.25\nkd = {kd}\n')
    return str(p)


def _one_line_error(capsys, code: int) -> str:
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert "Traceback" not in err and len(err.splitlines()) == 1 and ": error: " in err, err
    return err


@pytest.mark.parametrize("case", ["file-for-dir", "dir-under-file", "read-only-dir", "dir-for-file",
                                  "file-under-file", "file-in-read-only"])
def test_unwritable_outputs_are_one_line_errors(inputs, read_only, tmp_path, capsys, case):
    i = {**inputs, "gains": _gains(tmp_path)}
    place, kind, words = {
        "file-for-dir": (i["file"], "dir", "is a file, not a directory"),
        "dir-under-file": (i["file"] + "/sub", "dir", "Not a directory"),
        "read-only-dir": (read_only + "/sub", "dir", "Read-only file system" if os.geteuid() == 0
                          else "Permission denied"),
        "dir-for-file": (i["dir"], "file", "is a directory, not a file"),
        "file-under-file": (i["file"] + "/out.json", "file", "is a file, not a directory"),
        "file-in-read-only": (read_only + "/out.json", "file", "cannot write in"),
    }[case]
    for argv in _verbs(i, place, kind):
        err = _one_line_error(capsys, main(argv))
        assert words in err and place in err, (argv, err)


def test_gains_outside_the_autopilot_ranges_fail_before_connecting_or_flying(tmp_path, capsys):
    gains = _gains(tmp_path, kd="1e300")
    # push --dry-run: refused before any connection (nobody listens on port 9)
    err = _one_line_error(capsys, main(["push", gains, "--to", "udp:127.0.0.1:9", "--dry-run",
                                        "--heartbeat-timeout", "30"]))
    assert "Q_RLL_D" in err and "1e+300" in err and "0..2" in err
    out = tmp_path / "v"
    err = _one_line_error(capsys, main(["validate", gains, "--no-predict", "--quiet", "--out", str(out)]))
    assert "Q_RLL_D" in err and not (out / "tuned").exists()  # nothing flew
    big = _gains(tmp_path, kd="5")  # finite, float32, but above Q_RLL_D's max
    err = _one_line_error(capsys, main(["push", big, "--to", "udp:127.0.0.1:9", "--dry-run"]))
    assert "above max" in err
