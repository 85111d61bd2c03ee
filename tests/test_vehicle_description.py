"""The vehicle description loader: shipped frames, the paper's T, and errors that name the field."""

import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from hal.vehicle import (
    VehicleDescriptionError,
    available_vehicles,
    load_vehicle,
    load_vehicle_file,
    parse_vehicle,
)

PAPER_T = np.array([
    [0.875, 0.875, -0.875, -0.875],
    [0.485, -0.485, 0.485, -0.485],
    [0.332, -0.332, -0.332, 0.332],
])


def _ukwial_data() -> dict:
    text = resources.files("hal").joinpath("vehicles", "ukwial.toml").read_text()
    return tomllib.loads(text)


def test_both_frames_are_shipped():
    assert {"ukwial", "bluerov2_heavy"} <= set(available_vehicles())


def test_ukwial_horizontal_rows_reproduce_the_papers_T_to_three_decimals():
    B = load_vehicle("ukwial").configuration_matrix()
    T = B[[0, 1, 5]][:, :4]
    np.testing.assert_allclose(np.round(T, 3), PAPER_T, atol=1e-12)


def test_ukwial_limits_are_750_n_both_ways():
    low, high = load_vehicle("ukwial").thrust_limits_n
    assert np.all(low == -750.0) and np.all(high == 750.0)


def test_bluerov2_heavy_has_eight_asymmetric_t200_thrusters_spanning_six_dof():
    v = load_vehicle("bluerov2_heavy")
    assert len(v.thrusters) == 8
    low, high = v.thrust_limits_n
    assert np.all(high > -low)
    assert np.linalg.matrix_rank(v.configuration_matrix()) == 6


def test_thrust_curve_round_trips_through_the_esc_command():
    t = load_vehicle("bluerov2_heavy").thrusters[0]
    for thrust in (-40.2, -10.0, 0.0, 3.0, 51.5):
        command = t.command_for_thrust(thrust)
        assert -8191 <= command <= 8191
        assert math.isclose(t.thrust_for_command(command), thrust, abs_tol=0.02)
    assert t.command_for_thrust(1e6) == 8191
    assert t.command_for_thrust(-1e6) == -8191


def test_a_file_is_loaded_by_path(tmp_path: Path):
    path = tmp_path / "copy.toml"
    path.write_text(resources.files("hal").joinpath("vehicles", "ukwial.toml").read_text())
    assert load_vehicle(path).name == "ukwial"


def test_the_supply_resistance_is_the_frames_and_an_ideal_supply_without_it():
    """A 300 V tether's 0.5 Ω on Ukwiał, a battery's leads on BlueROV2 Heavy (0.5 Ω there would
    collapse its 16 V bus and trip the monitor's over-current rule in the simulator)."""
    assert load_vehicle("ukwial").supply_resistance_ohm == 0.5
    assert load_vehicle("bluerov2_heavy").supply_resistance_ohm == 0.02
    data = _ukwial_data()
    data.pop("supply_resistance_ohm")
    assert parse_vehicle(data, "ideal.toml").supply_resistance_ohm == 0.0


def _mutate(data: dict, edit) -> dict:
    edit(data)
    return data


@pytest.mark.parametrize("edit, field", [
    (lambda d: d["rigid_body"].pop("net_buoyancy_n"), "rigid_body.net_buoyancy_n"),
    (lambda d: d["thrusters"][2].update(direction=[0.0, 0.0, 0.0]), "thrusters[2].direction"),
    (lambda d: d["thrusters"][1].update(max_forward_n=float("nan")), "thrusters[1].max_forward_n"),
    (lambda d: d["thrusters"][3].update(esc_index=0), "thrusters[3].esc_index"),
    (lambda d: d["thrusters"][0].update(colour="red"), "thrusters[0].colour"),
    (lambda d: d.update(frame_class=2), "frame_class"),
    (lambda d: d["hydrodynamics"].update(linear_damping=[1.0]), "hydrodynamics.linear_damping"),
    (lambda d: d["thrusters"][0].update(position_m=[0.0, "a", 0.0]), "thrusters[0].position_m[1]"),
    (lambda d: d["thrusters"][4].update(node_id=200), "thrusters[4].node_id"),
    (lambda d: d.update(supply_resistance_ohm=-0.1), "supply_resistance_ohm"),
])
def test_a_bad_description_names_the_file_and_the_field(edit, field):
    data = _mutate(_ukwial_data(), edit)
    with pytest.raises(VehicleDescriptionError) as info:
        parse_vehicle(data, "bad.toml")
    assert info.value.field == field
    assert str(info.value).startswith("bad.toml: ")


def test_a_syntax_error_names_the_file(tmp_path: Path):
    path = tmp_path / "broken.toml"
    path.write_text("name = [unterminated\n")
    with pytest.raises(VehicleDescriptionError, match="broken.toml"):
        load_vehicle_file(path)


def test_an_unknown_frame_name_lists_the_shipped_ones():
    with pytest.raises(VehicleDescriptionError, match="ukwial"):
        load_vehicle("no_such_frame")
