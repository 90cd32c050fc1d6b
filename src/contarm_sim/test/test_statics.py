"""Validation of the static solver against closed forms, published tables and equilibrium."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml
from contarm_common.arm import load_config, parse_config, resolve_config_path
from contarm_sim.solver import ConvergenceError, Loads, StaticSolver, equilibrium_error
from scipy.linalg import expm

E3 = np.array([0.0, 0.0, 1.0])


def shipped(name):
    return yaml.safe_load(resolve_config_path(name).read_text())


def plain_rod(length=0.5, tendons=()):
    """A straight steel rod with no spacers and no gravity, optional tendons in one section."""
    data = shipped("roboarm_1section")
    data["gravity"] = [0.0, 0.0, 0.0]
    data["spacers"] = {"spacing": 0.0, "mass": 0.0}
    data["sections"] = [{"length": length, "tendons": list(tendons)}]
    data["actuation"]["tension_min"] = 0.0
    return parse_config(data)


def closed_form_tip(config, tensions, inextensible):
    """Product of the sections' arcs: constant u_j = K_bt^-1 sum tau_i (e3 x r_i), v_j = e3 - sum tau_i e3 / EA."""
    kbt, kse = config.backbone.bending_stiffness, config.backbone.shear_stiffness
    T = np.eye(4)
    T[:3, :3] = config.base_rotation
    T[:3, 3] = config.base_position
    for j, length in enumerate(config.section_lengths):
        through = [i for i, t in enumerate(config.tendons) if t.section >= j]
        u = sum((tensions[i] * np.cross(E3, config.tendons[i].position) for i in through), np.zeros(3)) / kbt
        v = E3 if inextensible else E3 * (1 - sum(tensions[i] for i in through) / kse[2])
        twist = np.zeros((4, 4))
        twist[:3, :3] = [[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]]
        twist[:3, 3] = v
        T = T @ expm(twist * length)
    return T[:3, 3], T[:3, :3]


TENSION_SETS = [
    [1.0, 0.05, 0.05],
    [0.05, 3.9, 0.05],
    [2.0, 1.0, 0.05],
    [4.0, 4.0, 4.0],
]


@pytest.mark.parametrize("inextensible", [False, True])
@pytest.mark.parametrize("tensions", TENSION_SETS)
def test_closed_form_one_section(tensions, inextensible):
    config = load_config("roboarm_1section")
    solver = StaticSolver(config, inextensible=inextensible)
    solution = solver.solve(Loads(np.array(tensions), gravity=False))
    tip, rotation = closed_form_tip(config, tensions, inextensible)
    assert np.linalg.norm(solution.tip_position - tip) < 1e-6
    assert np.abs(solution.tip_rotation - rotation).max() < 1e-6


@pytest.mark.parametrize("inextensible", [False, True])
@pytest.mark.parametrize("seed", range(5))
def test_closed_form_two_sections(seed, inextensible):
    config = load_config("roboarm")
    tensions = np.random.default_rng(seed).uniform(0.05, 4.0, 6)
    solution = StaticSolver(config, inextensible=inextensible).solve(Loads(tensions, gravity=False))
    tip, rotation = closed_form_tip(config, tensions, inextensible)
    assert np.linalg.norm(solution.tip_position - tip) < 1e-6
    assert np.abs(solution.tip_rotation - rotation).max() < 1e-6
    # every spacer lies on the arcs too
    for s, p in zip(solution.spacer_s, solution.spacer_positions):
        partial = copy.copy(config)
        ends = np.minimum(np.maximum(s - np.concatenate([[0], config.section_ends[:-1]]), 0), config.section_lengths)
        object.__setattr__(partial, "section_lengths", tuple(ends))
        assert np.linalg.norm(p - closed_form_tip(partial, tensions, inextensible)[0]) < 1e-6


def test_three_section_closed_form():
    config = load_config("roboarm_3section")
    tensions = np.random.default_rng(7).uniform(0.05, 2.0, 9)
    solution = StaticSolver(config).solve(Loads(tensions, gravity=False))
    assert np.linalg.norm(solution.tip_position - closed_form_tip(config, tensions, False)[0]) < 1e-6


@pytest.mark.parametrize("moment", [0.002, 0.01, -0.02])
def test_pure_tip_moment_gives_an_arc_of_curvature_m_over_ei(moment):
    length = 0.4
    config = plain_rod(length)
    ei = config.backbone.bending_stiffness[0]
    solution = StaticSolver(config).solve(Loads(np.zeros(0), tip_moment=np.array([0.0, moment, 0.0])))
    kappa = moment / ei
    expected = np.array([(1 - math.cos(kappa * length)) / kappa, 0.0, math.sin(kappa * length) / kappa])
    assert np.linalg.norm(solution.tip_position - expected) < 1e-6
    assert np.allclose(solution.curvature[:, 1], kappa, rtol=1e-9)


def test_large_deflection_cantilever_matches_the_elastica_table():
    """Tip load P perpendicular to the rod, alpha = P L^2 / EI = 1, inextensible (Bisshopp & Drucker)."""
    length = 0.5
    config = plain_rod(length)
    ei = config.backbone.bending_stiffness[0]
    load = ei / length ** 2
    solver = StaticSolver(config, inextensible=True, step=0.005)
    solution = solver.solve(Loads(np.zeros(0), tip_force=np.array([load, 0.0, 0.0])))
    tip = solution.tip_position
    assert abs(tip[0] / length - 0.30172) < 1e-3
    assert abs((length - tip[2]) / length - 0.05643) < 1e-3


def test_extensible_model_reaches_the_inextensible_limit():
    """Raise EA and GA (a larger area with the same I, J and weight): the shape tends to v = e3's."""
    tensions = np.array([2.0, 0.05, 0.5, 0.05, 1.5, 0.05])
    config = load_config("roboarm")
    limit = StaticSolver(config, inextensible=True).solve(Loads(tensions)).tip_position
    bb = config.backbone
    gaps = []
    for factor in (1.0, 100.0, 10000.0):
        data = shipped("roboarm")
        data["backbone"] = {"area": bb.area * factor, "second_moment": bb.second_moment,
                            "polar_moment": bb.polar_moment, "youngs_modulus": bb.youngs_modulus,
                            "shear_modulus": bb.shear_modulus, "density": bb.density / factor}
        stiffer = parse_config(data)
        gaps.append(np.linalg.norm(StaticSolver(stiffer).solve(Loads(tensions)).tip_position - limit))
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] < 1e-7
    assert gaps[0] < 1e-3  # a 1 mm steel rod is nearly inextensible already


@pytest.mark.parametrize("gravity", [True, False])
def test_equilibrium_of_every_solution(gravity):
    config = load_config("roboarm")
    solver = StaticSolver(config)
    rng = np.random.default_rng(3)
    for _ in range(8):
        loads = Loads(rng.uniform(0.05, 4.0, 6), tip_force=rng.normal(0, 0.02, 3), tip_mass=0.002, gravity=gravity)
        solution = solver.solve(loads)
        force_error, moment_error = equilibrium_error(solution, config)
        assert force_error < 1e-12
        assert moment_error < 1e-7
        # the rod's weight moment from the solved shape, by the trapezoid rule over the nodes
        if gravity:
            qg = config.backbone.mass_per_length * config.gravity
            arm = solution.positions - solution.positions[0]
            weight = np.trapezoid(np.cross(arm, qg), solution.s, axis=0)
            assert np.linalg.norm(weight - solution.weight_moment) < 1e-3 * np.linalg.norm(weight)  # O(h^2)


def corner_tension_sets(n, low, high):
    sets = [np.full(n, low), np.full(n, high)]
    for i in range(n):
        one = np.full(n, low)
        one[i] = high
        sets.append(one)
    for i in range(n):
        for j in range(i + 1, n):
            two = np.full(n, low)
            two[[i, j]] = high
            sets.append(two)
    return sets


@pytest.mark.parametrize("gravity", [True, False])
def test_converges_over_the_whole_tension_range(gravity):
    config = load_config("roboarm")
    low, high = config.actuation.tension_min, config.actuation.tension_max
    sets = corner_tension_sets(6, low, high) + list(np.random.default_rng(11).uniform(low, high, (20, 6)))
    warm = StaticSolver(config)
    for tensions in sets:
        cold = StaticSolver(config).solve(Loads(tensions, gravity=gravity), warm=False)
        assert cold.residual < StaticSolver(config).tolerance
        from_previous = warm.solve(Loads(tensions, gravity=gravity))  # jumps across the range
        assert np.linalg.norm(from_previous.tip_position - cold.tip_position) < 1e-6


def test_warm_start_gives_the_cold_answer_with_fewer_integrations():
    config = load_config("roboarm")
    solver = StaticSolver(config)
    tensions = np.array([1.0, 0.05, 0.4, 0.8, 0.05, 0.05])
    solver.solve(Loads(tensions))
    nearby = tensions + np.array([0.01, 0.0, -0.005, 0.0, 0.004, 0.0])
    warm = solver.solve(Loads(nearby))
    cold = StaticSolver(config).solve(Loads(nearby), warm=False)
    assert np.linalg.norm(warm.tip_position - cold.tip_position) < 1e-6
    assert warm.iterations < cold.iterations


def test_load_stepping_and_clear_failure():
    config = load_config("roboarm")
    loads = Loads(np.full(6, 0.05), tip_force=np.array([0.05, 0.0, 0.0]))
    reference = StaticSolver(config).solve(loads, warm=False)
    assert reference.load_steps == 1
    # with few Newton iterations allowed, the lateral tip load is too far from straight at once
    stepped = StaticSolver(config, max_iterations=4).solve(loads, warm=False)
    assert stepped.load_steps > 1
    assert np.linalg.norm(stepped.tip_position - reference.tip_position) < 1e-6
    assert equilibrium_error(stepped, config)[1] < 1e-7
    with pytest.raises(ConvergenceError, match="did not converge"):
        StaticSolver(config, max_iterations=1).solve(Loads(np.full(6, 0.05), tip_force=np.array([0.1, 0, 0])))


def test_results_carry_forces_moments_and_tendon_lengths():
    config = load_config("roboarm")
    tensions = np.array([1.0, 0.05, 0.05, 0.05, 0.05, 0.05])
    solution = StaticSolver(config).solve(Loads(tensions, gravity=False))
    n = len(solution.s)
    assert solution.positions.shape == (n, 3) and solution.rotations.shape == (n, 3, 3)
    assert solution.internal_force.shape == solution.internal_moment.shape == (n, 3)
    assert len(solution.spacer_positions) == len(config.spacer_positions())
    for R in solution.rotations:
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    # no external load: the backbone carries the tendons' compression and bending moment
    assert np.allclose(np.linalg.norm(solution.combined_force, axis=1), 0.0)
    section1 = solution.s < config.section_ends[0] - 1e-9
    axial = np.einsum("ni,ni->n", solution.internal_force, solution.rotations[:, :, 2])
    assert np.allclose(axial[section1], -tensions.sum(), rtol=1e-9)
    # tendon path lengths: r_i kappa shortening on the inside of the bend (tendon 1 is inside)
    u = sum(t * np.cross(E3, tendon.position) for t, tendon in zip(tensions, config.tendons))
    u = u / config.backbone.bending_stiffness
    v3 = 1 - tensions.sum() / config.backbone.shear_stiffness[2]
    expected = config.section_lengths[0] * (v3 + np.cross(u, config.tendons[0].position)[2])  # |v + u x r|
    assert solution.tendon_lengths[0] == pytest.approx(expected, rel=1e-9)
    assert np.all(solution.tendon_lengths[3:] > solution.tendon_lengths[0])


def test_bad_loads_are_refused():
    solver = StaticSolver(load_config("roboarm"))
    with pytest.raises(ValueError, match="expected 6 tensions"):
        solver.solve(Loads(np.ones(5)))
    with pytest.raises(ValueError, match="not finite"):
        solver.solve(Loads(np.array([1, 1, 1, 1, 1, np.nan])))
    with pytest.raises(ValueError, match="cannot push"):
        solver.solve(Loads(np.array([1, 1, 1, 1, 1, -1.0])))


def test_quaternion_from_matrix_agrees_with_scipy_on_every_branch():
    from scipy.spatial.transform import Rotation

    from contarm_sim.solver import quaternion_from_matrix

    rng = np.random.default_rng(4)
    # random rotations, and the half turns that take Shepperd's other branches (trace <= 0)
    rotations = [*Rotation.random(200, random_state=rng),
                 *(Rotation.from_rotvec(np.pi * np.eye(3)[i]) for i in range(3)),
                 Rotation.from_rotvec([np.pi * 0.999, 0.01, 0.0])]
    for rotation in rotations:
        x, y, z, w = rotation.as_quat()            # scipy: scalar last
        q = quaternion_from_matrix(rotation.as_matrix())
        assert np.isclose(np.linalg.norm(q), 1.0)
        assert min(np.abs(q - [w, x, y, z]).max(), np.abs(q + [w, x, y, z]).max()) < 1e-12  # q and -q: one rotation


def test_a_trial_strain_that_folds_a_tendon_onto_itself_fails_cleanly():
    """The constitutive solve at strains where a tendon's tangent v + u x r vanishes (u1 = 1/r0 for a tendon
    at r = (r0, 0, 0) on the inextensible rod, v = e3): a failure the solvers reject (-1: the trial step is
    halved), not a division by zero inside the compiled kernel (it raised ZeroDivisionError from the dynamic
    rod's quasi-Newton iterations under a large trial step)."""
    from contarm_sim.rod import solve_strains

    r0 = 0.01
    x = np.array([0.0, 1.0 / r0, 0.0, 0.0, 0.0, 1.0])
    status = solve_strains(np.zeros(3), np.zeros(3), np.array([[r0, 0.0, 0.0]]), np.array([1.0]),
                           np.array([True]), np.array([0.05, 0.05, 0.02]), np.array([1e4, 1e4, 1e5]), True, x,
                           np.zeros((6, 6)), np.zeros(6), np.zeros(1), np.zeros((3, 3)), np.zeros((3, 3)))
    assert status == -1
