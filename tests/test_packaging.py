"""The installed package: console scripts are the same programs as ``python -m PACKAGE``."""

import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


@pytest.mark.parametrize("script, package", [
    ("ukwial-autopilot", "autopilot"), ("ukwial-sim", "sim_bridge"), ("ukwial-mission", "mission"),
])
def test_console_script_is_python_dash_m(script, package):
    via_script = subprocess.run([str(BIN / script), "--help"], capture_output=True, text=True,
                                timeout=60)
    via_module = subprocess.run([sys.executable, "-m", package, "--help"], capture_output=True,
                                text=True, timeout=60)
    assert via_script.returncode == via_module.returncode == 0
    assert via_script.stdout == via_module.stdout
    assert script in via_script.stdout


def test_vehicle_descriptions_and_scenarios_are_package_data():
    from importlib import resources
    assert resources.files("hal").joinpath("vehicles", "ukwial.toml").is_file()
    assert any(p.name.endswith(".toml")
               for p in resources.files("sim_bridge").joinpath("scenarios").iterdir())
