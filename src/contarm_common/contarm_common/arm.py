"""Arm configuration: one YAML file describes an arm for every package.

Keys follow DESIGN.md ("Arm configuration"), SI units. `load_config` validates
every value and raises `ConfigError` with the offending key; unknown keys are
reported as warnings (extra keys are allowed).
"""
from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml


class ConfigError(ValueError):
    """The arm configuration is invalid; the message names the key."""


@dataclass(frozen=True)
class Tendon:
    name: str          # s<section>_t<k>, 1-based
    section: int       # 0-based index of the section where it ends
    offset: float      # m, radial distance from the backbone
    angle: float       # rad, from +x toward +y in the body frame
    end_s: float       # m, arc length where it ends (end of its section)

    @property
    def position(self) -> np.ndarray:
        """Routing point r_i in the body frame (constant: parallel routing)."""
        return np.array([self.offset * math.cos(self.angle), self.offset * math.sin(self.angle), 0.0])


@dataclass(frozen=True)
class Damping:
    """The rod's damping in the dynamic model (all 0: none).

    bending: Kelvin-Voigt B_bt of bending [N m^2 s] (torsion with the same retardation time);
    shear: B_se of shear [N s] (extension alike); drag: quadratic air drag per length,
    f = -drag |v| v [N/m for v in m/s, so N s^2/m^3]."""
    bending: float = 0.0
    shear: float = 0.0
    drag: float = 0.0


@dataclass(frozen=True)
class Dynamics:
    """Time integration of the dynamic rod: time_step [s] (a sub-step of the sample time) and the
    BDF-alpha parameter alpha in [-0.5, 0] (-0.5: trapezoidal, 0: BDF2)."""
    time_step: float = 0.005
    alpha: float = -0.2


@dataclass(frozen=True)
class Backbone:
    area: float                 # m^2
    second_moment: float        # m^4, I (bending about x and y)
    polar_moment: float         # m^4, J (torsion)
    youngs_modulus: float       # Pa
    shear_modulus: float        # Pa
    density: float              # kg/m^3
    shear_coefficient: float = 1.0  # Timoshenko factor on G A
    damping: Damping = Damping()    # used by the dynamic model only

    @property
    def bending_stiffness(self) -> np.ndarray:
        """K_bt = diag(EI, EI, GJ) [N m^2]."""
        ei = self.youngs_modulus * self.second_moment
        return np.array([ei, ei, self.shear_modulus * self.polar_moment])

    @property
    def shear_stiffness(self) -> np.ndarray:
        """K_se = diag(kGA, kGA, EA) [N]."""
        gak = self.shear_coefficient * self.shear_modulus * self.area
        return np.array([gak, gak, self.youngs_modulus * self.area])

    @property
    def mass_per_length(self) -> float:
        return self.density * self.area


@dataclass(frozen=True)
class ServoSpec:
    """Actuator dynamics (DESIGN.md `actuation.servo`): the AX-12's speed limit [rpm], its compliance
    margin [ticks] (dead band around the goal) and the backlash [rad at the spool]."""
    max_speed_rpm: float = 59.0
    compliance_margin: float = 1.0
    backlash: float = 0.0

    @property
    def backlash_ticks(self) -> float:
        return self.backlash / (math.radians(300.0) / 1023.0)   # AX-12: 1023 ticks over 300 degrees


@dataclass(frozen=True)
class Actuation:
    pretension: float          # N
    tension_min: float         # N, least commandable tension
    tension_max: float         # N
    spool_radius: float        # m
    tendon_stiffness: float    # N/m
    time_constant: float       # s, first-order actuator lag (0: none)
    servo: ServoSpec | None = None   # actuator dynamics in place of the lag (None: the lag)

    @property
    def tension_rate(self) -> float | None:
        """[N/s] the fastest a tendon's tension can change with servo dynamics: the no-load speed wound
        through the spool into the series spring, k r w_max (the twin: 200 N/m x 10 mm x 59 rpm = 12.4 N/s,
        0.37 N a 30 ms sample); None without `servo` (the lag follows any step)."""
        if self.servo is None:
            return None
        return self.tendon_stiffness * self.spool_radius * self.servo.max_speed_rpm * 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class ArmConfig:
    name: str
    gravity: np.ndarray              # m/s^2 in contarm_base
    base_position: np.ndarray        # m
    base_rotation: np.ndarray        # 3x3, clamp frame in contarm_base
    backbone: Backbone
    spacer_spacing: float            # m (0: no spacers)
    spacer_mass: float               # kg
    section_lengths: tuple[float, ...]
    tendons: tuple[Tendon, ...]
    actuation: Actuation
    dynamics: Dynamics = Dynamics()  # time stepping of the dynamic model
    section_friction: tuple[float, ...] = ()   # tendon-spacer friction coefficient mu per section (dynamics)
    source: str = ""                 # the YAML text it was read from
    path: str = ""
    warnings: tuple[str, ...] = field(default=())

    @property
    def length(self) -> float:
        """Total arm length L [m] (normalised errors are in % of L)."""
        return float(sum(self.section_lengths))

    @property
    def section_ends(self) -> np.ndarray:
        return np.cumsum(self.section_lengths)

    @property
    def tendon_names(self) -> list[str]:
        return [t.name for t in self.tendons]

    @property
    def n_tendons(self) -> int:
        return len(self.tendons)

    def spacer_positions(self) -> np.ndarray:
        """Arc lengths of the spacers: every `spacing` and at every section end (tendon disks)."""
        points = set(np.round(self.section_ends, 12))
        if self.spacer_spacing > 0:
            k = 1
            while k * self.spacer_spacing < self.length - 1e-9:
                points.add(round(k * self.spacer_spacing, 12))
                k += 1
        return np.array(sorted(points))

    def tendons_of_section(self, section: int) -> list[int]:
        return [i for i, t in enumerate(self.tendons) if t.section == section]

    def check_tensions(self, tensions, what: str = "tensions") -> np.ndarray:
        """Validated tension vector (N); raises ValueError with the reason."""
        values = np.asarray(tensions, dtype=float)
        if values.shape != (self.n_tendons,):
            raise ValueError(f"{what}: expected {self.n_tendons} values ({', '.join(self.tendon_names)}), "
                             f"got {values.size}")
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{what}: not finite: {values.tolist()}")
        low, high = self.actuation.tension_min, self.actuation.tension_max
        bad = [(n, v) for n, v in zip(self.tendon_names, values) if not low - 1e-12 <= v <= high + 1e-12]
        if bad:
            listed = ", ".join(f"{n}={v:g}" for n, v in bad)
            raise ValueError(f"{what}: outside the limits [{low:g}, {high:g}] N: {listed}")
        return values


KNOWN_KEYS = {
    "": {"name", "gravity", "base", "backbone", "spacers", "sections", "actuation", "dynamics"},
    "base": {"position", "rpy"},
    "backbone": {"diameter", "area", "second_moment", "polar_moment", "youngs_modulus", "shear_modulus",
                 "poisson_ratio", "density", "shear_coefficient", "damping"},
    "damping": {"bending", "shear", "drag"},
    "dynamics": {"time_step", "alpha"},
    "spacers": {"spacing", "mass"},
    "section": {"length", "tendons", "friction"},
    "tendon": {"offset", "angle_deg", "angle"},
    "actuation": {"pretension", "tension_min", "tension_max", "spool_radius", "tendon_stiffness",
                  "time_constant", "servo"},
    "servo": {"max_speed_rpm", "compliance_margin", "backlash"},
}


def _number(value: Any, key: str, *, positive=False, non_negative=False) -> float:
    # PyYAML (YAML 1.1) reads 203.0e9, without a sign in the exponent, as a string.
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise ConfigError(f"{key}: expected a number, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{key}: must be finite, got {value}")
    if positive and value <= 0:
        raise ConfigError(f"{key}: must be > 0, got {value}")
    if non_negative and value < 0:
        raise ConfigError(f"{key}: must be >= 0, got {value}")
    return value


def _vector(value: Any, key: str, size: int = 3) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise ConfigError(f"{key}: expected a list of {size} numbers, got {value!r}")
    return np.array([_number(v, f"{key}[{i}]") for i, v in enumerate(value)])


def _mapping(value: Any, key: str) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(f"{key}: expected a mapping, got {value!r}")
    return value


def _unknown(data: dict, kind: str, where: str, found: list[str]) -> None:
    for key in data:
        if key not in KNOWN_KEYS[kind]:
            found.append(f"unknown key {where}{key!r} ignored")


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (REP 103 fixed-axis roll, pitch, yaw)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def parse_config(data: Any, source: str = "", path: str = "") -> ArmConfig:
    """Validate a parsed YAML document into an ArmConfig."""
    root = _mapping(data, "configuration")
    found: list[str] = []
    _unknown(root, "", "", found)
    for required in ("backbone", "sections", "actuation"):
        if required not in root:
            raise ConfigError(f"missing key {required!r}")
    name = str(root.get("name", Path(path).stem if path else "arm"))
    gravity = _vector(root.get("gravity", [0.0, 0.0, -9.81]), "gravity")

    base = _mapping(root.get("base", {}), "base")
    _unknown(base, "base", "base.", found)
    base_position = _vector(base.get("position", [0.0, 0.0, 0.0]), "base.position")
    base_rotation = rpy_matrix(*_vector(base.get("rpy", [0.0, 0.0, 0.0]), "base.rpy"))

    bb = _mapping(root["backbone"], "backbone")
    _unknown(bb, "backbone", "backbone.", found)
    if "diameter" in bb:
        d = _number(bb["diameter"], "backbone.diameter", positive=True)
        area, second, polar = math.pi * d ** 2 / 4, math.pi * d ** 4 / 64, math.pi * d ** 4 / 32
    else:
        missing = [k for k in ("area", "second_moment") if k not in bb]
        if missing:
            raise ConfigError(f"backbone: give 'diameter', or 'area' and 'second_moment' (missing {missing})")
        area = _number(bb["area"], "backbone.area", positive=True)
        second = _number(bb["second_moment"], "backbone.second_moment", positive=True)
        polar = 2 * second
    if "area" in bb and "diameter" in bb:
        raise ConfigError("backbone: give either 'diameter' or 'area'/'second_moment', not both")
    if "polar_moment" in bb:
        polar = _number(bb["polar_moment"], "backbone.polar_moment", positive=True)
    if "youngs_modulus" not in bb:
        raise ConfigError("missing key 'backbone.youngs_modulus'")
    e = _number(bb["youngs_modulus"], "backbone.youngs_modulus", positive=True)
    if "shear_modulus" in bb and "poisson_ratio" in bb:
        raise ConfigError("backbone: give either 'shear_modulus' or 'poisson_ratio', not both")
    if "shear_modulus" in bb:
        g = _number(bb["shear_modulus"], "backbone.shear_modulus", positive=True)
    elif "poisson_ratio" in bb:
        nu = _number(bb["poisson_ratio"], "backbone.poisson_ratio")
        if not -1.0 < nu < 0.5:
            raise ConfigError(f"backbone.poisson_ratio: must be in (-1, 0.5), got {nu}")
        g = e / (2 * (1 + nu))
    else:
        raise ConfigError("backbone: give 'shear_modulus' or 'poisson_ratio'")
    density = _number(bb.get("density", 0.0), "backbone.density", non_negative=True)
    shear_k = _number(bb.get("shear_coefficient", 1.0), "backbone.shear_coefficient", positive=True)
    damping_keys = _mapping(bb.get("damping", {}), "backbone.damping")
    _unknown(damping_keys, "damping", "backbone.damping.", found)
    damping = Damping(*(_number(damping_keys.get(key, 0.0), f"backbone.damping.{key}", non_negative=True)
                        for key in ("bending", "shear", "drag")))
    backbone = Backbone(area, second, polar, e, g, density, shear_k, damping)
    dyn = _mapping(root.get("dynamics", {}), "dynamics")
    _unknown(dyn, "dynamics", "dynamics.", found)
    dynamics = Dynamics(_number(dyn.get("time_step", Dynamics.time_step), "dynamics.time_step", positive=True),
                        _number(dyn.get("alpha", Dynamics.alpha), "dynamics.alpha"))
    if not -0.5 <= dynamics.alpha <= 0.0:
        raise ConfigError(f"dynamics.alpha: must be within [-0.5, 0], got {dynamics.alpha}")
    if dynamics.time_step > 0.1:
        raise ConfigError(f"dynamics.time_step: {dynamics.time_step} s is no sub-step of a sample (at most 0.1 s)")

    spacers = _mapping(root.get("spacers", {}), "spacers")
    _unknown(spacers, "spacers", "spacers.", found)
    spacing = _number(spacers.get("spacing", 0.0), "spacers.spacing", non_negative=True)
    spacer_mass = _number(spacers.get("mass", 0.0), "spacers.mass", non_negative=True)

    sections = root["sections"]
    if not isinstance(sections, list) or not sections:
        raise ConfigError("sections: expected a non-empty list of sections")
    lengths, tendons, frictions = [], [], []
    end = 0.0
    for j, section in enumerate(sections):
        where = f"sections[{j}]"
        section = _mapping(section, where)
        _unknown(section, "section", where + ".", found)
        if "length" not in section:
            raise ConfigError(f"{where}: missing key 'length'")
        length = _number(section["length"], f"{where}.length", positive=True)
        end += length
        lengths.append(length)
        frictions.append(_number(section.get("friction", 0.0), f"{where}.friction", non_negative=True))
        listed = section.get("tendons", [])
        if not isinstance(listed, list):
            raise ConfigError(f"{where}.tendons: expected a list")
        for k, tendon in enumerate(listed):
            tw = f"{where}.tendons[{k}]"
            tendon = _mapping(tendon, tw)
            _unknown(tendon, "tendon", tw + ".", found)
            offset = _number(tendon.get("offset"), f"{tw}.offset", positive=True)
            if "angle_deg" in tendon and "angle" in tendon:
                raise ConfigError(f"{tw}: give either 'angle_deg' or 'angle', not both")
            if "angle_deg" in tendon:
                angle = math.radians(_number(tendon["angle_deg"], f"{tw}.angle_deg"))
            elif "angle" in tendon:
                angle = _number(tendon["angle"], f"{tw}.angle")
            else:
                raise ConfigError(f"{tw}: missing key 'angle_deg'")
            tendons.append(Tendon(f"s{j + 1}_t{k + 1}", j, offset, angle, end))
    if spacing and spacing > sum(lengths):
        raise ConfigError(f"spacers.spacing: {spacing} m is longer than the arm ({sum(lengths)} m)")

    act = _mapping(root["actuation"], "actuation")
    _unknown(act, "actuation", "actuation.", found)
    for required in ("pretension", "tension_max"):
        if required not in act:
            raise ConfigError(f"missing key 'actuation.{required}'")
    pretension = _number(act["pretension"], "actuation.pretension", non_negative=True)
    tension_min = _number(act.get("tension_min", pretension), "actuation.tension_min", non_negative=True)
    tension_max = _number(act["tension_max"], "actuation.tension_max", positive=True)
    if not tension_min <= pretension < tension_max:
        raise ConfigError(f"actuation: need tension_min <= pretension < tension_max, got "
                          f"{tension_min}, {pretension}, {tension_max}")
    actuation = Actuation(
        pretension, tension_min, tension_max,
        _number(act.get("spool_radius", 0.01), "actuation.spool_radius", positive=True),
        _number(act.get("tendon_stiffness", 2000.0), "actuation.tendon_stiffness", positive=True),
        _number(act.get("time_constant", 0.0), "actuation.time_constant", non_negative=True),
        _servo_spec(act.get("servo"), found),
    )
    for message in found:
        warnings.warn(f"{path or name}: {message}", stacklevel=3)
    return ArmConfig(name, gravity, base_position, base_rotation, backbone, spacing, spacer_mass,
                     tuple(lengths), tuple(tendons), actuation, dynamics, tuple(frictions), source, path,
                     tuple(found))


def _servo_spec(block, found: list[str]) -> ServoSpec | None:
    if block is None:
        return None
    block = _mapping(block, "actuation.servo")
    _unknown(block, "servo", "actuation.servo.", found)
    return ServoSpec(_number(block.get("max_speed_rpm", ServoSpec.max_speed_rpm), "actuation.servo.max_speed_rpm",
                             positive=True),
                     _number(block.get("compliance_margin", ServoSpec.compliance_margin),
                             "actuation.servo.compliance_margin", non_negative=True),
                     _number(block.get("backlash", ServoSpec.backlash), "actuation.servo.backlash", non_negative=True))


def resolve_config_path(name_or_path: str | os.PathLike[str]) -> Path:
    """A config file path, or the name of a config shipped with contarm_common ('roboarm')."""
    path = Path(name_or_path).expanduser()
    if path.is_file():
        return path
    candidates = [Path(__file__).resolve().parent.parent / "config"]  # source tree
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / "contarm_common" / "config")
    stem = path.name[:-5] if path.name.endswith(".yaml") else path.name
    if len(path.parts) == 1:
        for directory in candidates:
            shipped = directory / f"{stem}.yaml"
            if shipped.is_file():
                return shipped
    raise ConfigError(f"no arm configuration file {str(name_or_path)!r} (a path, or a shipped name like 'roboarm')")


def load_config(name_or_path: str | os.PathLike[str]) -> ArmConfig:
    path = resolve_config_path(name_or_path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ConfigError(f"cannot read {path}: {error}") from None
    return config_from_text(text, str(path), path=str(path))


def config_from_text(text: str, where: str = "config text", path: str = "") -> ArmConfig:
    """A config from its YAML text (a file's, or the copy a dataset carries in its metadata)."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ConfigError(f"{where}: not valid YAML: {error}") from None
    try:
        return parse_config(data, source=text, path=path)
    except ConfigError as error:
        raise ConfigError(f"{where}: {error}") from None
