"""The import rules of DESIGN.md as import-linter contracts (``setup.cfg``, ``[importlinter]``):
kept by the tree as it is, and broken by a forbidden import, so the contract file is the one in
force and says what it should."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("hal", "mission", "autopilot", "sim_bridge")
LINT_IMPORTS = str(Path(sys.executable).with_name("lint-imports"))


def _lint(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([LINT_IMPORTS, "--config", str(root / "setup.cfg"), "--no-cache"],
                          cwd=root, capture_output=True, text=True,
                          env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"})


def test_the_tree_keeps_every_contract() -> None:
    done = _lint(REPO)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "5 kept, 0 broken" in done.stdout


def _copy(tmp_path: Path) -> Path:
    for name in PACKAGES:
        shutil.copytree(REPO / name, tmp_path / name,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "setup.cfg", tmp_path / "setup.cfg")
    return tmp_path


def test_a_forbidden_import_breaks_its_contract(tmp_path: Path) -> None:
    """The simulator importing the autopilot, hal importing mission and the mission library
    importing a tool, each named."""
    root = _copy(tmp_path)
    with open(root / "sim_bridge" / "plant.py", "a") as plant:
        plant.write("\nimport autopilot.allocation  # noqa: E402,F401\n")
    with open(root / "hal" / "frames.py", "a") as frames:
        frames.write("\nfrom mission import items  # noqa: E402,F401\n")
    with open(root / "mission" / "store.py", "a") as store:
        store.write("\nimport mission.tools.runner  # noqa: E402,F401\n")
    done = _lint(root)
    assert done.returncode != 0
    assert "the simulator imports hal only BROKEN" in done.stdout
    assert "hal imports nothing of ours BROKEN" in done.stdout
    assert "the mission library never imports the ground-station tools BROKEN" in done.stdout
    assert "the autopilot never imports the simulator or the ground-station tools BROKEN" \
        in done.stdout                  # through the mission store it imports
    assert "sim_bridge.plant -> autopilot.allocation" in done.stdout
    assert "4 broken" in done.stdout
