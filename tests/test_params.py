"""Parameter loading and validation (controller/model/params.py).

The defaults must be the paper's tables number for number (Tables 2 and 3 of the AIRGAIT paper)
plus the project's reference numbers (docs/conventions.md); impossible values must be refused
with a ParameterError that names the dotted field path and the reason.
"""

from __future__ import annotations

import copy
import math
import tomllib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.model.params import (
    MUSCLE_NAMES,
    OrthosisParams,
    ParameterError,
    default_params,
    default_params_text,
    params_from_dict,
)
from controller.runtime.files import load_params

HALF_PI = math.pi / 2.0

# paper Table 2: coefficients a1..a9 of the PAM force polynomial F(x, y)
PAPER_TABLE_2 = (-7.0, 2384.0, -1135.0, -467.0, -12480.0, 8682.0, 4160.0, 13290.0, -15960.0)

# paper Table 3: link data (I11, I22 [kg m^2], m1, m2 [kg], d1, d2, d21, dT2 [m])
PAPER_TABLE_3 = {
    "thigh_inertia_kgm2": 0.052,  # I11
    "shank_inertia_kgm2": 0.032,  # I22
    "thigh_mass_kg": 1.34,  # m1
    "shank_mass_kg": 0.97,  # m2
    "thigh_com_m": 0.20,  # d1
    "shank_com_m": 0.15,  # d2
    "thigh_length_m": 0.40,  # d21
    "shank_length_m": 0.37,  # dT2
}

# docs/conventions.md (REFERENCE) muscle table: name, origin (segment, point), insertion, rest length
REFERENCE_MUSCLES = (
    ("hip_flexor", ("pelvis", (0.10, 0.04)), ("thigh", (0.30, 0.06)), 0.391),
    ("hip_extensor", ("pelvis", (-0.10, 0.04)), ("thigh", (0.30, -0.06)), 0.391),
    ("knee_flexor", ("thigh", (0.10, -0.05)), ("shank", (0.06, -0.045)), 0.367),
    ("knee_extensor", ("thigh", (0.12, 0.08)), ("shank", (0.03, 0.08)), 0.382),
    ("bi_flexor", ("pelvis", (0.09, 0.06)), ("shank", (0.04, 0.07)), 0.591),
    ("bi_extensor", ("pelvis", (-0.08, 0.06)), ("shank", (0.06, -0.04)), 0.562),
)


def default_dict() -> dict:
    """The default parameter file as a plain mapping, ready to be edited."""
    return tomllib.loads(default_params_text())


def rejection_message(data: dict) -> str:
    with pytest.raises(ParameterError) as info:
        params_from_dict(data)
    return str(info.value)


# ----------------------------------------------------------------------------- defaults
def test_load_params_none_gives_the_reference_orthosis():
    loaded = load_params(None)
    assert isinstance(loaded, OrthosisParams)
    assert loaded == default_params()


def test_pam_coefficients_are_paper_table_2():
    assert default_params().pam.coefficients == PAPER_TABLE_2
    assert default_params().pam.characterized_pressure_max_mpa == 0.5
    assert default_params().pam.characterized_contraction_max == 0.3


def test_links_are_paper_table_3():
    links = default_params().links
    for field, value in PAPER_TABLE_3.items():
        assert getattr(links, field) == value, field
    assert links.gravity_mps2 == 9.81


def test_muscles_are_the_reference_table_in_order():
    muscles = default_params().muscles
    assert tuple(m.name for m in muscles) == MUSCLE_NAMES
    for muscle, (name, origin, insertion, rest) in zip(muscles, REFERENCE_MUSCLES):
        assert muscle.name == name
        assert (muscle.origin.segment, muscle.origin.point_m) == origin
        assert (muscle.insertion.segment, muscle.insertion.point_m) == insertion
        assert muscle.rest_length_m == rest


def test_pneumatics_joints_sensors_and_loop_are_the_reference_numbers():
    p = default_params()
    assert p.pneumatics.pressure_min_mpa == 0.0
    assert p.pneumatics.pressure_max_mpa == 0.5
    assert p.pneumatics.time_constant_s == 0.05
    assert p.pneumatics.dead_time_s == 0.0
    assert p.joints.hip_damping_nms_per_rad == 0.3
    assert p.joints.knee_damping_nms_per_rad == 0.1
    assert p.joints.hip_end_stops_rad == pytest.approx((HALF_PI - 0.7, HALF_PI + 0.7), abs=1e-15)
    assert p.joints.knee_end_stops_rad == (-0.05, 1.3)
    assert p.joints.hip_rom_rad == pytest.approx((HALF_PI - 0.6, HALF_PI + 0.6), abs=1e-15)
    assert p.joints.knee_rom_rad == (0.0, 1.25)
    assert p.sensors.potentiometer_noise_rad == 0.002
    assert p.control.rate_hz == 200.0
    assert p.control.base_force_n == 60.0


def test_default_file_round_trips_to_the_default_model():
    parsed = params_from_dict(tomllib.loads(default_params_text()))
    assert parsed == default_params()
    # and the model's own dump validates back to the same model
    assert params_from_dict(default_params().model_dump()) == default_params()


# --------------------------------------------------------------------------- files
def test_toml_file_in_tmp_path_loads(tmp_path):
    path = tmp_path / "orthosis.toml"
    path.write_text(default_params_text(), encoding="utf-8")
    assert load_params(path) == default_params()
    assert load_params(str(path)) == default_params()


def test_edited_toml_file_loads_the_edited_value(tmp_path):
    text = default_params_text()
    assert "thigh_mass_kg = 1.34" in text
    path = tmp_path / "heavy.toml"
    path.write_text(text.replace("thigh_mass_kg = 1.34", "thigh_mass_kg = 2.5"), encoding="utf-8")
    loaded = load_params(path)
    assert loaded.links.thigh_mass_kg == 2.5
    assert loaded.links.shank_mass_kg == default_params().links.shank_mass_kg


def test_invalid_toml_file_is_rejected_with_reason(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[links\nthigh_mass_kg = = 1.0\n", encoding="utf-8")
    with pytest.raises(ParameterError) as info:
        load_params(path)
    message = str(info.value)
    assert "not valid TOML" in message
    assert str(path) in message


def test_missing_file_is_rejected_with_reason(tmp_path):
    path = tmp_path / "does_not_exist.toml"
    with pytest.raises(ParameterError) as info:
        load_params(path)
    message = str(info.value)
    assert "cannot read" in message
    assert str(path) in message


def test_file_with_bad_value_names_field_and_file(tmp_path):
    path = tmp_path / "negative.toml"
    path.write_text(default_params_text().replace("shank_mass_kg = 0.97", "shank_mass_kg = -0.97"), encoding="utf-8")
    with pytest.raises(ParameterError) as info:
        load_params(path)
    message = str(info.value)
    assert "links.shank_mass_kg" in message
    assert "greater than" in message
    assert str(path) in message


def test_file_with_unknown_key_is_rejected(tmp_path):
    path = tmp_path / "colour.toml"
    path.write_text(default_params_text().replace("[links]\n", '[links]\ncolour = "red"\n'), encoding="utf-8")
    with pytest.raises(ParameterError) as info:
        load_params(path)
    assert "links.colour" in str(info.value)
    assert "unknown key" in str(info.value)


# ---------------------------------------------------------------------- rejections
@pytest.mark.parametrize(
    "field",
    ["thigh_mass_kg", "shank_mass_kg", "thigh_inertia_kgm2", "shank_inertia_kgm2"],
)
def test_negative_mass_or_inertia_is_rejected_naming_the_field(field):
    data = default_dict()
    data["links"][field] = -1.0
    message = rejection_message(data)
    assert f"links.{field}" in message
    assert "greater than" in message


@settings(max_examples=200, deadline=None)
@given(
    field=st.sampled_from(["thigh_mass_kg", "shank_mass_kg", "thigh_inertia_kgm2", "shank_inertia_kgm2"]),
    value=st.one_of(
        st.floats(max_value=0.0, allow_nan=False),  # zero or negative: no real link
        st.just(math.nan),
        st.just(math.inf),
    ),
)
def test_every_non_positive_or_non_finite_mass_or_inertia_is_rejected(field, value):
    data = default_dict()
    data["links"][field] = value
    with pytest.raises(ParameterError) as info:
        params_from_dict(data)
    assert f"links.{field}" in str(info.value)


def test_rest_length_shorter_than_longest_path_is_rejected():
    data = default_dict()
    data["muscles"][0]["rest_length_m"] = 0.30
    message = rejection_message(data)
    assert "muscles.0.rest_length_m" in message
    assert "shorter than" in message
    assert "hip_flexor" in message


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(index=st.integers(0, 5), fraction=st.floats(0.05, 0.995))
def test_any_rest_length_below_the_longest_path_in_range_is_rejected(index, fraction):
    # The longest path in the software range of motion, from the default geometry.
    from controller.model.geometry import MuscleGeometry

    p = default_params()
    longest = MuscleGeometry.from_params(p).longest_paths_in_range(p.joints.hip_rom_rad, p.joints.knee_rom_rad)
    data = default_dict()
    data["muscles"][index]["rest_length_m"] = fraction * longest[index][0]
    message = rejection_message(data)
    assert f"muscles.{index}.rest_length_m" in message
    assert "shorter than" in message


def test_pressure_limit_above_half_a_megapascal_is_rejected():
    data = default_dict()
    data["pneumatics"]["pressure_max_mpa"] = 0.6
    message = rejection_message(data)
    assert "pneumatics.pressure_max_mpa" in message
    assert "less than or equal to 0.5" in message


def test_negative_pressure_limit_is_rejected():
    data = default_dict()
    data["pneumatics"]["pressure_min_mpa"] = -0.1
    message = rejection_message(data)
    assert "pneumatics.pressure_min_mpa" in message
    assert "greater than or equal to 0" in message


@settings(max_examples=200, deadline=None)
@given(
    which=st.sampled_from(["pressure_min_mpa", "pressure_max_mpa"]),
    value=st.one_of(st.floats(max_value=-1e-9), st.floats(min_value=0.5 + 1e-9)),
)
def test_any_pressure_limit_outside_zero_to_half_a_megapascal_is_rejected(which, value):
    data = default_dict()
    data["pneumatics"][which] = value
    with pytest.raises(ParameterError) as info:
        params_from_dict(data)
    assert f"pneumatics.{which}" in str(info.value)


def test_pressure_limits_out_of_order_are_rejected():
    data = default_dict()
    data["pneumatics"]["pressure_min_mpa"] = 0.4
    data["pneumatics"]["pressure_max_mpa"] = 0.2
    message = rejection_message(data)
    assert "pressure_min_mpa" in message
    assert "not below" in message


def test_unknown_key_is_rejected_naming_it():
    data = default_dict()
    data["links"]["colour"] = "red"
    message = rejection_message(data)
    assert "links.colour" in message
    assert "unknown key" in message


def test_unknown_top_level_section_is_rejected():
    data = default_dict()
    data["paint"] = {"colour": "red"}
    message = rejection_message(data)
    assert "paint" in message
    assert "unknown key" in message


def test_missing_required_key_is_rejected_naming_it():
    data = default_dict()
    del data["links"]["thigh_mass_kg"]
    message = rejection_message(data)
    assert "links.thigh_mass_kg" in message
    assert "missing" in message


def test_wrong_muscle_order_is_rejected():
    data = default_dict()
    data["muscles"][0], data["muscles"][1] = data["muscles"][1], data["muscles"][0]
    message = rejection_message(data)
    assert "muscles" in message
    assert "order" in message


def test_wrong_number_of_muscles_is_rejected():
    data = default_dict()
    data["muscles"] = data["muscles"][:5]
    message = rejection_message(data)
    assert "muscles" in message


def test_wrong_pam_coefficient_count_is_rejected():
    data = default_dict()
    data["pam"]["coefficients"] = list(PAPER_TABLE_2[:8])
    message = rejection_message(data)
    assert "pam.coefficients" in message


def test_validation_reports_every_bad_field_at_once():
    data = default_dict()
    data["links"]["thigh_mass_kg"] = -1.0
    data["pneumatics"]["pressure_max_mpa"] = 0.6
    message = rejection_message(data)
    assert "links.thigh_mass_kg" in message
    assert "pneumatics.pressure_max_mpa" in message


def test_centre_of_mass_beyond_the_segment_is_rejected():
    data = default_dict()
    data["links"]["thigh_com_m"] = 0.5  # thigh is 0.40 m long
    message = rejection_message(data)
    assert "thigh_com_m" in message
    assert "beyond" in message


def test_range_of_motion_beyond_end_stops_is_rejected():
    data = default_dict()
    data["joints"]["knee_rom_rad"] = [0.0, 1.4]  # knee end stop at 1.3 rad
    message = rejection_message(data)
    assert "knee_rom_rad" in message
    assert "end stops" in message


def test_editing_the_dict_does_not_change_the_defaults():
    data = default_dict()
    edited = copy.deepcopy(data)
    edited["links"]["thigh_mass_kg"] = 3.0
    assert params_from_dict(edited).links.thigh_mass_kg == 3.0
    assert default_params().links.thigh_mass_kg == 1.34
    assert params_from_dict(data) == default_params()
