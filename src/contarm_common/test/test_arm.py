"""Arm configuration files: the shipped ones load, bad ones fail with the key named."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml
from contarm_common.arm import ConfigError, load_config, parse_config, resolve_config_path


@pytest.fixture
def roboarm():
    return yaml.safe_load(resolve_config_path("roboarm").read_text())


def test_roboarm_matches_the_paper():
    config = load_config("roboarm")
    assert config.section_lengths == (0.295, 0.295)
    assert config.length == pytest.approx(0.59)
    assert config.tendon_names == ["s1_t1", "s1_t2", "s1_t3", "s2_t1", "s2_t2", "s2_t3"]
    assert config.backbone.youngs_modulus == 203e9
    assert config.backbone.second_moment == pytest.approx(math.pi * 1e-12 / 64)
    assert [math.degrees(t.angle) for t in config.tendons] == pytest.approx([0, 120, 240, 60, 180, 300])
    assert [t.end_s for t in config.tendons] == pytest.approx([0.295] * 3 + [0.59] * 3)
    spacers = config.spacer_positions()
    assert spacers[0] == pytest.approx(0.03) and spacers[-1] == pytest.approx(0.59)
    assert 0.295 in np.round(spacers, 6)
    assert "ASSUMED" in config.source


@pytest.mark.parametrize("name, sections, tendons", [("roboarm_1section", 1, 3), ("roboarm_3section", 3, 9)])
def test_variants(name, sections, tendons):
    config = load_config(name)
    assert len(config.section_lengths) == sections and config.n_tendons == tendons
    assert config.backbone == load_config("roboarm").backbone


def test_the_dynamic_blocks_are_read_and_optional(roboarm):
    config = parse_config(roboarm)
    assert (config.backbone.damping.bending, config.backbone.damping.drag) == (1.2e-4, 2.0e-3)
    assert (config.dynamics.time_step, config.dynamics.alpha) == (0.005, -0.2)
    data = copy.deepcopy(roboarm)
    data.pop("dynamics")
    data["backbone"].pop("damping")
    bare = parse_config(data)            # without them: no damping, the default stepping
    assert bare.backbone.damping.bending == 0.0 and bare.dynamics.time_step == 0.005 and not bare.warnings


def test_the_fastest_tension_change_is_the_servo_speed_through_spool_and_spring():
    # AX-12A no-load speed 59 rpm (e-Manual) = 6.18 rad/s at the spool; 10 mm spool, 200 N/m spring: 12.36 N/s
    twin = load_config("roboarm_twin")
    assert twin.actuation.tension_rate == pytest.approx(200.0 * 0.010 * 59.0 * 2 * math.pi / 60.0, rel=1e-12)
    assert twin.actuation.tension_rate * 0.03 == pytest.approx(0.3707, abs=1e-4)
    assert load_config("roboarm").actuation.tension_rate is None      # the first-order lag: no speed limit


def test_alternative_keys(roboarm):
    data = copy.deepcopy(roboarm)
    data["backbone"] = {"area": 7.85e-7, "second_moment": 4.9e-14, "youngs_modulus": 200e9,
                        "poisson_ratio": 0.25, "density": 8000.0}
    config = parse_config(data)
    assert config.backbone.shear_modulus == pytest.approx(200e9 / 2.5)
    assert config.backbone.polar_moment == pytest.approx(9.8e-14)
    data["base"] = {"position": [0.0, 0.0, 1.0], "rpy": [math.pi, 0.0, 0.0]}  # hanging arm
    config = parse_config(data)
    assert np.allclose(config.base_rotation @ [0, 0, 1], [0, 0, -1])


def test_unknown_keys_warn(roboarm):
    data = copy.deepcopy(roboarm)
    data["colour"] = "blue"
    data["backbone"]["stiffnes"] = 1
    with pytest.warns(UserWarning, match="unknown key"):
        config = parse_config(data)
    assert len(config.warnings) == 2


@pytest.mark.parametrize("edit, complaint", [
    (lambda d: d.pop("backbone"), "missing key 'backbone'"),
    (lambda d: d["backbone"].update(diameter=-0.001), r"backbone.diameter: must be > 0"),
    (lambda d: d["backbone"].update(youngs_modulus="stiff"), r"backbone.youngs_modulus: expected a number"),
    (lambda d: d["backbone"].update(poisson_ratio=0.3), "either 'shear_modulus' or 'poisson_ratio'"),
    (lambda d: d.update(gravity=[0, 0]), r"gravity: expected a list of 3 numbers"),
    (lambda d: d.update(sections=[]), "sections: expected a non-empty list"),
    (lambda d: d["sections"][1].pop("length"), r"sections\[1\]: missing key 'length'"),
    (lambda d: d["sections"][0]["tendons"][2].update(offset=0), r"sections\[0\].tendons\[2\].offset: must be > 0"),
    (lambda d: d["sections"][0]["tendons"][0].pop("angle_deg"), r"missing key 'angle_deg'"),
    (lambda d: d["actuation"].update(pretension=5.0), "tension_min <= pretension < tension_max"),
    (lambda d: d["actuation"].update(tension_max=float("nan")), "must be finite"),
    (lambda d: d["spacers"].update(spacing=2.0), "longer than the arm"),
    (lambda d: d["backbone"]["damping"].update(bending=-1.0), r"backbone.damping.bending: must be >= 0"),
    (lambda d: d["dynamics"].update(alpha=0.3), r"dynamics.alpha: must be within \[-0.5, 0\]"),
    (lambda d: d["dynamics"].update(time_step=0.0), r"dynamics.time_step: must be > 0"),
    (lambda d: d["dynamics"].update(time_step=0.5), r"dynamics.time_step: .* no sub-step"),
])
def test_invalid_configs_name_the_key(roboarm, edit, complaint):
    data = copy.deepcopy(roboarm)
    edit(data)
    with pytest.raises(ConfigError, match=complaint):
        parse_config(data)


def test_load_errors(tmp_path):
    with pytest.raises(ConfigError, match="no arm configuration file"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("sections: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)


def test_tension_checks():
    config = load_config("roboarm")
    assert config.check_tensions([0.05] * 6).shape == (6,)
    with pytest.raises(ValueError, match="expected 6 values"):
        config.check_tensions([1.0] * 5)
    with pytest.raises(ValueError, match="not finite"):
        config.check_tensions([1.0] * 5 + [math.inf])
    with pytest.raises(ValueError, match=r"outside the limits \[0.05, 4\] N: s2_t3=4.5"):
        config.check_tensions([1.0] * 5 + [4.5])
