"""The allocation demo's --vehicle: a folder, a missing file or an unknown name gets one line."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.parametrize(("value", "expected"), [
    ("FOLDER", "is a folder; expected a vehicle description .toml file"),
    ("missing/frame.toml", "missing/frame.toml: (file): cannot read: No such file or directory"),
    ("submarine", "submarine: (name): no such vehicle; shipped frames: bluerov2_heavy, ukwial"),
])
def test_a_bad_vehicle_gets_one_line_exit_2_and_nothing_else(value, expected, tmp_path):
    (tmp_path / "FOLDER").mkdir()
    value = value.replace("FOLDER", str(tmp_path / "FOLDER"))
    result = subprocess.run([sys.executable, "-m", "autopilot.allocation_demo", "--vehicle", value],
                            capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("allocation_demo.py: error: argument --vehicle: ")
    assert expected in lines[0]
    assert result.stdout == ""
    assert [p.name for p in tmp_path.iterdir()] == ["FOLDER"]
