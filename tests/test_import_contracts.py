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


def _lint_with(tmp_path: Path, added: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """The contracts over a copy of the tree with ``added`` import lines (by module file)."""
    root = _copy(tmp_path)
    for module, line in added.items():
        with open(root / module, "a") as source:
            source.write(f"\n{line}  # noqa: E402,F401\n")
    return _lint(root)


def test_a_forbidden_import_breaks_its_contract(tmp_path: Path) -> None:
    """The simulator importing the autopilot, hal importing mission and the mission library
    importing a tool, each named."""
    done = _lint_with(tmp_path, {"sim_bridge/plant.py": "import autopilot.allocation",
                                 "hal/frames.py": "from mission import items",
                                 "mission/store.py": "import mission.tools.runner"})
    assert done.returncode != 0
    assert "the simulator imports hal only BROKEN" in done.stdout
    assert "hal imports nothing of ours BROKEN" in done.stdout
    assert "the mission library never imports the ground-station tools BROKEN" in done.stdout
    assert "the autopilot never imports the simulator or the ground-station tools BROKEN" \
        in done.stdout                  # through the mission store it imports
    assert "sim_bridge.plant -> autopilot.allocation" in done.stdout
    assert "4 broken" in done.stdout


def test_only_the_one_process_runner_reaches_the_two_sides_and_only_their_command_lines(
        tmp_path: Path) -> None:
    """mission.tools.one_process may import ``autopilot.__main__`` and ``sim_bridge.__main__``
    (the set-up both command lines run); the scenario runner importing the autopilot, or the
    one-process runner importing a part of the simulator beside its command line, breaks the
    mission contract, each named."""
    done = _lint_with(tmp_path, {"mission/tools/runner.py": "import autopilot.vehicle",
                                 "mission/tools/one_process.py": "import sim_bridge.plant"})
    assert done.returncode != 0
    assert "mission runs the autopilot and simulator as commands BROKEN" in done.stdout
    assert "mission.tools.runner -> autopilot.vehicle" in done.stdout
    assert "mission.tools.one_process -> sim_bridge.plant" in done.stdout
    assert "1 broken" in done.stdout
