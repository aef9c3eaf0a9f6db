"""The vehicle TOML file: defaults (SPEC §2 Table 1), round trip, and errors that name the key and file."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from sitl_sim.vehicle import (
    VehicleFileError,
    VehicleParams,
    default_vehicle_text,
    load_vehicle,
    vehicle_from_dict,
)


def test_default_vehicle_is_the_papers_quadrotor():
    v = load_vehicle()
    b, r = v.body, v.rotors
    # SPEC §2 Table 1
    assert b.mass == 2.33 and b.gravity == 9.8
    assert b.inertia == (0.16, 0.16, 0.32)
    assert b.drag_translational == (0.01, 0.01, 0.01)
    assert b.drag_rotational == (0.015, 0.015, 0.015)
    assert r.arm_length == 0.4 and r.yaw_coefficient == 0.05
    # hover thrust m g / (4 kappa omega_max^2) is about one half
    expected = b.mass * b.gravity / (4.0 * r.thrust_coefficient * r.omega_max**2)
    assert v.hover_thrust == pytest.approx(expected, rel=1e-12)
    assert v.hover_thrust == pytest.approx(0.5, abs=0.01)
    assert v.thrust_max == pytest.approx(4.0 * r.thrust_coefficient * r.omega_max**2)
    assert "builtin" in v.source


def test_default_matches_dataclass_defaults_and_packaged_text():
    v = load_vehicle()
    d = VehicleParams()
    assert v.body == d.body and v.rotors == d.rotors and v.autopilot == d.autopilot
    assert "[body]" in default_vehicle_text() and "mass" in default_vehicle_text()


def test_mixer_matrix_geometry():
    """'+' layout FLU: rotor 1 front (+x), 2 left (+y), 3 back, 4 right; tau = r x (f e_z), yaw ±c f."""
    v = load_vehicle()
    l, c = v.rotors.arm_length, v.rotors.yaw_coefficient
    positions = np.array([[l, 0, 0], [0, l, 0], [-l, 0, 0], [0, -l, 0]])
    spin = np.array([1.0, -1.0, 1.0, -1.0])  # 1 and 3 turn one way
    M = np.zeros((4, 4))
    for i in range(4):
        M[0, i] = 1.0
        M[1:3, i] = np.cross(positions[i], [0, 0, 1.0])[:2]
        M[3, i] = c * spin[i]
    assert np.allclose(v.mixer, M)
    assert np.allclose(v.torque_max, [l * v.rotor_thrust_max, l * v.rotor_thrust_max, 2 * c * v.rotor_thrust_max])


def test_to_toml_round_trip(tmp_path):
    v0 = load_vehicle()
    # a vehicle that differs from the defaults everywhere it can
    v = dataclasses.replace(
        v0,
        name="heavy-quad",
        body=dataclasses.replace(v0.body, mass=3.1, inertia=(0.2, 0.21, 0.4), drag_translational=(0.0, 0.02, 0.03)),
        rotors=dataclasses.replace(v0.rotors, thrust_coefficient=1.9e-5, omega_min=50.0, time_constant=0.035),
        autopilot=dataclasses.replace(v0.autopilot, attitude_p=(5.0, 5.5, 2.5), tilt_max=0.45),
    )
    p = tmp_path / "heavy.toml"
    p.write_text(v.to_toml())
    back = load_vehicle(p)
    assert back.name == v.name
    assert back.body == v.body
    assert back.rotors == v.rotors
    assert back.autopilot == v.autopilot
    assert back.source == str(p)
    # and the text is stable
    assert back.to_toml() == v.to_toml()


def test_default_round_trip(tmp_path):
    v = load_vehicle()
    p = tmp_path / "v.toml"
    p.write_text(v.to_toml())
    back = load_vehicle(p)
    assert (back.name, back.body, back.rotors, back.autopilot) == (v.name, v.body, v.rotors, v.autopilot)


def test_partial_file_keeps_defaults(tmp_path):
    p = tmp_path / "light.toml"
    p.write_text('name = "light"\n[body]\nmass = 2.0\n')
    v = load_vehicle(p)
    assert v.name == "light" and v.body.mass == 2.0
    assert v.body.inertia == VehicleParams().body.inertia and v.rotors == VehicleParams().rotors


# ----------------------------------------------------------------------------- errors
def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


BASE = VehicleParams().to_toml()


@pytest.mark.parametrize(
    "label, text, must_name",
    [
        ("bad toml", BASE + "\nmass = = 3\n", ["not valid TOML"]),
        ("empty", "", ["is empty", "--print-vehicle"]),
        ("only a comment", "# my airframe\n", ["is empty"]),
        ("unclosed table", "[body\nmass = 2.0\n", ["not valid TOML"]),
        ("unknown key", _edit(BASE, "mass = 2.33", "masss = 2.33"), ["masss", "[body]"]),
        ("unknown section", BASE + "\n[motors]\nx = 1.0\n", ["motors"]),
        ("negative mass", _edit(BASE, "mass = 2.33", "mass = -2.33"), ["mass", "[body]"]),
        ("zero mass", _edit(BASE, "mass = 2.33", "mass = 0.0"), ["mass"]),
        ("string mass", _edit(BASE, "mass = 2.33", 'mass = "heavy"'), ["mass"]),
        ("bool mass", _edit(BASE, "mass = 2.33", "mass = true"), ["mass"]),
        ("short vector", _edit(BASE, "inertia = [0.16, 0.16, 0.32]", "inertia = [0.16, 0.16]"), ["inertia"]),
        ("long vector", _edit(BASE, "inertia = [0.16, 0.16, 0.32]", "inertia = [0.16, 0.16, 0.32, 1.0]"), ["inertia"]),
        ("scalar vector", _edit(BASE, "inertia = [0.16, 0.16, 0.32]", "inertia = 0.16"), ["inertia"]),
        ("non-positive inertia", _edit(BASE, "inertia = [0.16, 0.16, 0.32]", "inertia = [0.16, 0.0, 0.32]"), ["inertia"]),
        ("negative drag", _edit(BASE, "drag_rotational = [0.015, 0.015, 0.015]", "drag_rotational = [0.015, -0.1, 0.015]"),
         ["drag_rotational"]),
        ("nan", _edit(BASE, "mass = 2.33", "mass = nan"), ["mass"]),
        ("inf vector", _edit(BASE, "rate_max = [3.5, 3.5, 2.0]", "rate_max = [3.5, inf, 2.0]"), ["rate_max"]),
        ("section not a table", 'body = 3.0\n', ["[body]"]),
        ("omega_min >= omega_max", _edit(BASE, "omega_min = 0.0", "omega_min = 900.0"), ["omega_min"]),
        ("too heavy to hover", _edit(BASE, "mass = 2.33", "mass = 5.0"), ["hover thrust"]),
    ],
)
def test_corrupt_files_raise_vehicle_file_error(tmp_path, label, text, must_name):
    p = tmp_path / "bad_vehicle.toml"
    p.write_text(text)
    with pytest.raises(VehicleFileError) as exc:
        load_vehicle(p)
    msg = str(exc.value)
    assert str(p) in msg, (label, msg)  # names the file
    for word in must_name:
        assert word in msg, (label, msg)  # names the key / the problem


def test_missing_file_names_the_file(tmp_path):
    p = tmp_path / "does_not_exist.toml"
    with pytest.raises(VehicleFileError, match=re.escape(str(p))):
        load_vehicle(p)


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(VehicleFileError, match=re.escape(str(tmp_path))):
        load_vehicle(tmp_path)


def test_vehicle_file_error_is_a_value_error():
    assert issubclass(VehicleFileError, ValueError)
    with pytest.raises(VehicleFileError, match="unknown top-level"):
        vehicle_from_dict({"name": "x", "bodyy": {}}, source="test")


# ----------------------------------------------------------------------------- found bugs, fixed
@pytest.mark.parametrize("value", ['["a", 0.16, 0.32]', "[[1.0], 0.16, 0.32]"])
def test_non_numeric_vector_element_names_the_key(tmp_path, value):
    p = tmp_path / "v.toml"
    p.write_text(_edit(BASE, "inertia = [0.16, 0.16, 0.32]", f"inertia = {value}"))
    with pytest.raises(VehicleFileError) as exc:
        load_vehicle(p)
    assert "inertia" in str(exc.value) and str(p) in str(exc.value)


def test_boolean_vector_element_rejected(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text(_edit(BASE, "inertia = [0.16, 0.16, 0.32]", "inertia = [true, 0.16, 0.32]"))
    with pytest.raises(VehicleFileError, match="inertia"):
        load_vehicle(p)


@pytest.mark.parametrize("name", ['my "fast" quad', "C:\\drones\\quad"])
def test_to_toml_escapes_name(tmp_path, name):
    v = dataclasses.replace(load_vehicle(), name=name)
    p = tmp_path / "v.toml"
    p.write_text(v.to_toml())
    assert load_vehicle(p).name == name


def test_json_vehicle_file_reads_like_toml(tmp_path):
    import json
    import tomllib

    v = load_vehicle()
    p = tmp_path / "v.json"
    p.write_text(json.dumps(tomllib.loads(v.to_toml())))
    w = load_vehicle(p)
    assert (w.body, w.rotors, w.autopilot) == (v.body, v.rotors, v.autopilot)
    p.write_text("{not json")
    with pytest.raises(VehicleFileError, match="not valid JSON"):
        load_vehicle(p)


def test_every_packaged_vehicle_file_loads_and_hovers_within_its_thrust():
    from importlib import resources

    files = sorted(p.name for p in resources.files("sitl_sim.vehicles").iterdir() if p.name.endswith(".toml"))
    assert {"paper_quad.toml", "px4_sih_quadx.toml", "ardupilot_quad.toml"} <= set(files)
    for name in files:
        v = load_vehicle(str(resources.files("sitl_sim.vehicles").joinpath(name)))
        assert 0.2 < v.body.mass * v.body.gravity / v.thrust_max < 0.7, name  # hovers with margin both ways
