"""The dynamic rod against closed forms: Euler-Bernoulli cantilever frequencies (with and without a
tip mass), the Kelvin-Voigt damping ratio, energy over 50 periods, settling to the static solver's
shape, and the rod's momentum balance from positions differenced in time."""
import dataclasses

import numpy as np
import pytest
from contarm_common.arm import load_config
from scipy.optimize import brentq, least_squares

from contarm_sim.dynamics import DynamicRod, DynamicsSettings
from contarm_sim.solver import ConvergenceError, Loads, StaticSolver

BETA_L = (1.8751040687, 4.6940911330)    # roots of 1 + cos(bL) cosh(bL) = 0


@pytest.fixture(scope="module")
def cantilever():
    """roboarm_1section's 295 mm, 1 mm steel rod alone: no spacers (gravity off in the loads)."""
    return dataclasses.replace(load_config("roboarm_1section"), spacer_spacing=0.0, spacer_mass=0.0)


def euler_bernoulli(config, beta_l: float) -> float:
    bb, L = config.backbone, config.length
    return beta_l ** 2 / (2 * np.pi * L ** 2) * np.sqrt(bb.bending_stiffness[0] / bb.mass_per_length)


def released(config, settings, tip_force, tip_moment=(0.0, 0.0, 0.0), tip_mass=0.0, duration=0.4, nodes=40):
    """Tip x [m] over time after the static shape under the tip load is let go (no gravity)."""
    rod = DynamicRod(config, settings, step=config.length / nodes)
    n = config.n_tendons
    rod.rest(Loads(np.zeros(n), np.array(tip_force, float), np.array(tip_moment, float), tip_mass, gravity=False))
    free = Loads(np.zeros(n), np.zeros(3), np.zeros(3), tip_mass, gravity=False)
    steps = int(round(duration / settings.time_step))
    x = np.array([rod.step(free).tip_position[0] for _ in range(steps)])
    return np.arange(1, steps + 1) * settings.time_step, x, rod, free


def fit_modes(t, x, guesses, decay=False):
    """Least-squares sum of (damped) cosines; returns [(amplitude, f [Hz], zeta)] per mode."""
    def model(q):
        out = np.full_like(t, q[-1])
        for k in range(len(guesses)):
            a, f, phase, zeta = q[4 * k:4 * k + 4]
            out += a * np.exp(-zeta * 2 * np.pi * f * t if decay else 0.0) * np.cos(2 * np.pi * f * t + phase)
        return out
    start = np.concatenate([[x[0], f, 0.0, 0.0] for f in guesses] + [[0.0]])
    start[0::4][:len(guesses)] = [x[0]] + [0.1 * x[0]] * (len(guesses) - 1)
    fit = least_squares(lambda q: model(q) - x, start)
    return [tuple(fit.x[4 * k:4 * k + 4][[0, 1, 3]]) for k in range(len(guesses))]


def trapezoid_frequency_factor(f, dt):
    """The trapezoidal rule's frequency for an undamped oscillator: 2 arctan(w dt / 2) / dt."""
    w = 2 * np.pi * f
    return 2 * np.arctan(w * dt / 2) / (w * dt)


def test_the_first_two_cantilever_frequencies_are_euler_bernoullis(cantilever):
    settings = DynamicsSettings(time_step=0.001, alpha=-0.5)
    t, x, _, _ = released(cantilever, settings, [0.002, 0, 0], [0, -0.0006, 0])
    f1, f2 = (euler_bernoulli(cantilever, b) for b in BETA_L)
    (a1, g1, _), (a2, g2, _) = fit_modes(t, x, [f1, f2])
    assert abs(a2) > 0.1 * abs(a1)                      # the second mode is really excited
    assert abs(g1 / f1 - 1) < 0.01 and abs(g2 / f2 - 1) < 0.01, (g1 / f1 - 1, g2 / f2 - 1)
    # beyond the time discretisation's own, known shift (0.85 % at f2 with dt = 1 ms): 0.05 %
    assert abs(g2 / (f2 * trapezoid_frequency_factor(f2, settings.time_step)) - 1) < 5e-4
    assert abs(g1 / (f1 * trapezoid_frequency_factor(f1, settings.time_step)) - 1) < 5e-4


def test_a_tip_mass_lowers_the_first_frequency_as_the_frequency_equation_says(cantilever):
    bb, L = cantilever.backbone, cantilever.length
    mass = 0.5 * bb.mass_per_length * L                 # half the rod's mass at the tip
    ratio = mass / (bb.mass_per_length * L)

    def frequency_equation(b):
        return 1 + np.cos(b) * np.cosh(b) + ratio * b * (np.cos(b) * np.sinh(b) - np.sin(b) * np.cosh(b))

    beta_1 = brentq(frequency_equation, 0.5, BETA_L[0])
    expected = euler_bernoulli(cantilever, beta_1)
    settings = DynamicsSettings(time_step=0.001, alpha=-0.5)
    t, x, _, _ = released(cantilever, settings, [0.002, 0, 0], tip_mass=mass, duration=0.5)
    (_, got, _), = fit_modes(t, x, [expected])
    assert abs(got / expected - 1) < 0.01, got / expected - 1
    assert expected < euler_bernoulli(cantilever, BETA_L[0])


def test_kelvin_voigt_damping_gives_the_first_mode_its_damping_ratio(cantilever):
    """zeta_1 = B_bt w_1 / (2 EI), from a fit of a decaying cosine (the log decrement)."""
    EI = cantilever.backbone.bending_stiffness[0]
    f1 = euler_bernoulli(cantilever, BETA_L[0])
    zeta = 0.03
    damping = 2 * EI * zeta / (2 * np.pi * f1)
    settings = DynamicsSettings(time_step=0.001, alpha=-0.5, bending_damping=damping)
    t, x, _, _ = released(cantilever, settings, [0.002, 0, 0], duration=0.6, nodes=30)
    keep = t > 0.05                                      # the higher modes (zeta ~ w) are gone by then
    (_, f, got), = fit_modes(t[keep], x[keep], [f1], decay=True)
    assert abs(got / zeta - 1) < 0.05, got / zeta
    # the damped frequency w_1 sqrt(1 - zeta^2)
    assert abs(f / (f1 * np.sqrt(1 - zeta ** 2) * trapezoid_frequency_factor(f1, 0.001)) - 1) < 2e-3


def test_energy_holds_over_fifty_periods_without_damping_and_only_falls_with_it(cantilever):
    settings = DynamicsSettings(time_step=0.005, alpha=-0.5)
    periods = 50 / euler_bernoulli(cantilever, BETA_L[0])
    rod = DynamicRod(cantilever, settings, step=cantilever.length / 20)
    n = cantilever.n_tendons
    rod.rest(Loads(np.zeros(n), np.array([0.003, 0.0, 0.0]), gravity=False))
    free = Loads(np.zeros(n), gravity=False)
    start = rod.energy(Loads(np.zeros(n), np.array([0.003, 0.0, 0.0]), gravity=False))["elastic"]
    energy = []
    for _ in range(int(periods / settings.time_step)):
        rod.step(free)
        energy.append(rod.energy(free)["total"])
    energy = np.array(energy)
    # the release itself: the trapezoidal rule ramps the tip force off over the first step, whose
    # work takes (w dt)^2 / 2 ~ 3 % of the energy here; from then on the energy is conserved
    assert abs(energy[0] / start - 1) < 0.05
    assert np.abs(energy / energy[0] - 1).max() < 0.01, np.abs(energy / energy[0] - 1).max()
    damped = DynamicRod(cantilever, dataclasses.replace(settings, time_step=0.002, bending_damping=2e-5),
                        step=cantilever.length / 20)
    damped.rest(Loads(np.zeros(n), np.array([0.003, 0.0, 0.0]), gravity=False))
    totals = []
    for _ in range(300):
        damped.step(free)
        totals.append(damped.energy(free)["total"])
    totals = np.array(totals)
    # damping only takes energy out: never above the start, and falling period after period
    assert np.all(totals <= totals[0] * (1 + 1e-6)) and totals[-1] < 0.5 * totals[0]
    per_period = int(round(1 / euler_bernoulli(cantilever, BETA_L[0]) / 0.002))
    assert np.all(np.diff(totals[::per_period]) < 0)


def test_a_damped_arm_under_tensions_and_gravity_settles_on_the_static_shape():
    """roboarm_1section with its spacers (point masses) and gravity: from straight, the tendons
    pulled at once; after the ringing the tip rests where the static solver puts it."""
    config = load_config("roboarm_1section")
    settings = DynamicsSettings(time_step=0.004, alpha=-0.2, bending_damping=5e-4)
    rod = DynamicRod(config, settings, step=0.01)
    pre = config.actuation.pretension
    rod.rest(Loads(np.full(3, pre)))
    pulled = Loads(np.array([1.2, pre, 0.4]))
    tips = [rod.step(pulled).tip_position for _ in range(300)]
    static = StaticSolver(config, step=0.01).solve(pulled)
    assert np.linalg.norm(tips[0] - static.tip_position) > 0.01       # it had somewhere to go
    assert np.linalg.norm(tips[-1] - static.tip_position) < 1e-6, np.linalg.norm(tips[-1] - static.tip_position)


def test_forces_and_moments_balance_with_inertia_at_every_step():
    """A swinging arm with spacers: at every step the base reaction -N(0), -M(0), gravity and the
    d'Alembert forces -m a balance (forces, and moments about the base). The accelerations come
    from the node positions alone, by the trapezoidal rule that alpha = -0.5 is
    (v(k+1) = 2 (p(k+1) - p(k)) / dt - v(k), a(k+1) = 2 (v(k+1) - v(k)) / dt - a(k), at rest at 0),
    with trapezoid weights for the rod's line mass: nothing of the solver's records."""
    config = load_config("roboarm_1section")
    dt = 0.002
    rod = DynamicRod(config, DynamicsSettings(time_step=dt, alpha=-0.5), step=0.005)
    n = config.n_tendons
    rod.rest(Loads(np.zeros(n), np.array([0.004, 0.0, 0.0])))
    loads = Loads(np.zeros(n))
    g, rho_a = config.gravity, config.backbone.mass_per_length
    states = [rod.state] + [rod.step(loads) for _ in range(60)]
    ds = np.diff(states[0].s)
    masses = rho_a * (np.concatenate([[0.0], ds]) + np.concatenate([ds, [0.0]])) / 2   # trapezoid [kg]
    masses += rod._node_mass
    masses[-1] += rod._tip_spacer                         # spacers and the tip's disk: point masses
    velocity = np.zeros_like(states[0].positions)
    acceleration = np.zeros_like(velocity)
    worst_force = worst_moment = inertia = 0.0
    for before, now in zip(states[:-1], states[1:]):
        new_velocity = 2 * (now.positions - before.positions) / dt - velocity
        acceleration = 2 * (new_velocity - velocity) / dt - acceleration
        velocity = new_velocity
        dalembert = masses[:, None] * (g - acceleration)
        inertia = max(inertia, float(np.abs(masses @ acceleration).max()))
        worst_force = max(worst_force, float(np.abs(dalembert.sum(axis=0) - now.base_force).max()))
        arm = now.positions - config.base_position
        worst_moment = max(worst_moment, float(np.abs(np.cross(arm, dalembert).sum(axis=0) - now.base_moment).max()))
    weight = float(np.linalg.norm(masses.sum() * g))
    assert inertia > 0.1 * weight                         # the swing is no small correction [N]
    assert worst_force < 1e-3 * inertia and worst_moment < 1e-3 * inertia * config.length, \
        (worst_force, worst_moment, inertia)


def test_bad_settings_and_a_step_before_rest_are_refused(cantilever):
    with pytest.raises(ValueError, match="alpha"):
        DynamicsSettings(alpha=0.2)
    with pytest.raises(ValueError, match="time_step"):
        DynamicsSettings(time_step=0.0)
    with pytest.raises(ValueError, match="bending_damping"):
        DynamicsSettings(bending_damping=-1.0)
    with pytest.raises(RuntimeError, match="rest"):
        DynamicRod(cantilever).step(Loads(np.zeros(cantilever.n_tendons)))
    assert issubclass(ConvergenceError, RuntimeError)


# -- tendon friction --------------------------------------------------------------------------------
def one_section(mu, spacers=False):
    config = load_config("roboarm_1section")
    if not spacers:
        config = dataclasses.replace(config, spacer_spacing=0.0, spacer_mass=0.0)
    return dataclasses.replace(config, section_friction=(mu,))


def pulled_then(config, settings, ramp, gravity=False):
    rod = DynamicRod(config, settings, step=0.01)
    pre = config.actuation.pretension
    rod.rest(Loads(np.full(3, pre), gravity=gravity))
    states = [rod.step(Loads(np.array([tension, pre, pre]), gravity=gravity)) for tension in ramp]
    return rod, states


def test_mu_zero_is_the_frictionless_model():
    settings = DynamicsSettings(time_step=0.005, bending_damping=5e-4)
    ramp = np.linspace(0.05, 1.2, 60)
    _, frictionless = pulled_then(one_section(0.0, spacers=True), settings, ramp, gravity=True)
    plain = dataclasses.replace(load_config("roboarm_1section"), section_friction=())
    _, reference = pulled_then(plain, settings, ramp, gravity=True)
    assert max(np.abs(a.positions - b.positions).max() for a, b in zip(frictionless, reference)) < 1e-9


@pytest.mark.parametrize("direction", ["pull", "release"])
def test_steady_sliding_tension_follows_the_capstan_law(direction):
    """One tendon sliding steadily over a planar bend: the tension at its far end is
    tau_0 exp(-mu theta) pulled in, tau_0 exp(+mu theta) let out, theta the turning of its tangent
    from base to tip, measured from the solved shape (the angle between the two end tangents)."""
    mu = 0.25
    ramp = np.linspace(0.05, 1.5, 200) if direction == "pull" else np.linspace(1.5, 0.6, 200)
    settings = DynamicsSettings(time_step=0.01, alpha=-0.2, bending_damping=5e-4)
    config = one_section(mu)
    rod = DynamicRod(config, settings, step=0.01)
    pre = config.actuation.pretension
    rod.rest(Loads(np.array([ramp[0], pre, pre]), gravity=False))
    for tension in ramp:
        state = rod.step(Loads(np.array([tension, pre, pre]), gravity=False))
    tensions = rod.tendon_tensions()[:, 0]
    tangent_base, tangent_tip = state.rotations[0][:, 2], state.rotations[-1][:, 2]
    theta = float(np.arccos(np.clip(tangent_base @ tangent_tip, -1.0, 1.0)))
    sign = 1.0 if direction == "pull" else -1.0
    assert theta > 0.2
    assert abs(tensions[-1] / tensions[0] / np.exp(-sign * mu * theta) - 1) < 0.01


def test_friction_makes_pull_and_release_a_loop_that_widens_with_mu():
    """A slow (quasi-static: 0.2 s steps) pull to 1.5 N and release: the tip against the tendon's
    displacement at the spool (its path shortening plus the series spring's stretch) traces a loop
    of no width without friction and a wider one with more."""
    base = one_section(0.0)
    pre, spring = base.actuation.pretension, base.actuation.tendon_stiffness
    ramp = np.concatenate([np.linspace(pre, 1.5, 25), np.linspace(1.5, pre, 25)])
    widths = []
    for mu in (0.0, 0.1, 0.2, 0.3):
        rod = DynamicRod(one_section(mu), DynamicsSettings(time_step=0.2, alpha=-0.2), step=0.01)
        rod.rest(Loads(np.full(3, pre), gravity=False))
        start = rod.tendon_lengths()[0]
        displacement, tip = [], []
        for tension in ramp:
            state = rod.step(Loads(np.array([tension, pre, pre]), gravity=False))
            displacement.append(start - rod.tendon_lengths()[0] + (tension - pre) / spring)
            tip.append(state.tip_position[0])
        d, x = np.array(displacement), np.array(tip)
        up, down = slice(0, 25), slice(25, 50)
        grid = np.linspace(*np.percentile(d[up], [10, 90]), 40)
        order = np.argsort(d[down])
        widths.append(float(np.abs(np.interp(grid, d[up], x[up]) - np.interp(grid, d[down][order],
                                                                              x[down][order])).max()))
    assert widths[0] < 5e-5, widths                     # [m]: no friction, no loop
    assert widths[1] > 10 * widths[0] and np.all(np.diff(widths) > 0), widths


# -- contact with a rigid obstacle ---------------------------------------------------------------------
def test_the_tip_sticks_to_an_obstacle_settles_on_the_static_contact_and_lets_go():
    """roboarm_1section, damped: one tendon ramped up swings the tip into a sphere on its free path,
    held, ramped down. The tip never enters the sphere; once it stays, it stays where it met it; the
    settled contact force and shape are the static equilibrium with the tip held at that point (found
    independently: scipy's least_squares on a dead tip force through the static solver); relaxed,
    the arm is released and settles on the free static shape."""
    from contarm_sim.contact import SphereObstacle

    config = load_config("roboarm_1section")
    pre = config.actuation.pretension

    def pulled(amount):
        return Loads(np.array([pre + amount, pre, pre]))

    static = StaticSolver(config, step=0.01)
    free_start, free_end = (static.solve(pulled(a)).tip_position.copy() for a in (0.0, 1.0))
    direction = (free_end - free_start) / np.linalg.norm(free_end - free_start)
    radius = 0.015
    ball = SphereObstacle(tuple(0.5 * (free_start + free_end) + radius * direction), radius)
    rod = DynamicRod(config, DynamicsSettings(time_step=0.004, alpha=-0.2, bending_damping=5e-4), step=0.01)
    rod.rest(pulled(0.0))
    rod.obstacle = ball
    tips, held, forces = [], [], []
    for k in range(700):       # 0.2 s up, held to 1.4 s, 0.2 s down, 1.0 s to settle
        amount = min(1.0, k / 50) if k < 350 else max(0.0, 1.0 - (k - 350) / 50)
        tips.append(rod.step(pulled(amount)).tip_position.copy())
        held.append(rod.in_contact)
        forces.append(rod.contact_force)
        if k == 349:
            settled = rod.state
    tips, held = np.array(tips), np.array(held)
    depth = radius - np.linalg.norm(tips - np.asarray(ball.center), axis=1)
    assert depth.max() < 1e-6, depth.max()
    assert held[100:350].all() and not held[-1]
    # held from the last touch on, at one point (the first touches may bounce off: no adhesion)
    last_touch = np.flatnonzero(~held[:350])[-1] + 1
    assert np.abs(tips[last_touch:350] - tips[349]).max() < 1e-6
    assert np.linalg.norm(free_end - tips[349]) > 0.01          # the free arm would have gone on

    def miss(force):
        return (static.solve(Loads(pulled(1.0).tensions, np.asarray(force))).tip_position - tips[349]) * 1e3

    fit = least_squares(miss, np.zeros(3), diff_step=1e-4, xtol=1e-12, ftol=1e-12, gtol=1e-12)
    expected = static.solve(Loads(pulled(1.0).tensions, fit.x))
    assert np.linalg.norm(fit.fun) < 1e-5                        # the static reference holds the tip [mm]
    assert np.linalg.norm(forces[349] - fit.x) < 1e-3 * np.linalg.norm(fit.x), (forces[349], fit.x)
    assert np.abs(settled.positions - expected.positions).max() < 1e-5
    assert forces[349] @ ball.normal(tips[349]) > 0                # the obstacle pushes
    np.testing.assert_allclose(tips[-1], free_start, atol=1e-6)


def test_forces_and_moments_balance_with_inertia_and_the_obstacles_force_at_every_step():
    """The swinging arm of the balance test hits a sphere on its way: at every step, the impact's
    included, the base reaction balances gravity, the d'Alembert forces and the obstacle's force on
    the tip (forces, and moments about the base), accelerations differenced from positions alone."""
    from contarm_sim.contact import SphereObstacle

    config = load_config("roboarm_1section")
    dt = 0.002
    rod = DynamicRod(config, DynamicsSettings(time_step=dt, alpha=-0.5), step=0.005)
    n = config.n_tendons
    start = rod.rest(Loads(np.zeros(n), np.array([0.004, 0.0, 0.0]))).tip_position.copy()
    radius = 0.01
    rod.obstacle = SphereObstacle((-0.5 * start[0] - radius, 0.0, start[2]), radius)   # met halfway across
    loads = Loads(np.zeros(n))
    states, forces = [rod.state], [np.zeros(3)]
    for _ in range(150):
        states.append(rod.step(loads))
        forces.append(rod.contact_force)
    g, rho_a = config.gravity, config.backbone.mass_per_length
    ds = np.diff(states[0].s)
    masses = rho_a * (np.concatenate([[0.0], ds]) + np.concatenate([ds, [0.0]])) / 2
    masses += rod._node_mass
    masses[-1] += rod._tip_spacer
    velocity = np.zeros_like(states[0].positions)
    acceleration = np.zeros_like(velocity)
    worst_force = worst_moment = inertia = 0.0
    for before, now, force in zip(states[:-1], states[1:], forces[1:]):
        new_velocity = 2 * (now.positions - before.positions) / dt - velocity
        acceleration = 2 * (new_velocity - velocity) / dt - acceleration
        velocity = new_velocity
        dalembert = masses[:, None] * (g - acceleration)
        inertia = max(inertia, float(np.abs(masses @ acceleration).max()))
        worst_force = max(worst_force, float(np.abs(dalembert.sum(axis=0) + force - now.base_force).max()))
        arm = now.positions - config.base_position
        moments = np.cross(arm, dalembert).sum(axis=0) + np.cross(arm[-1], force)
        worst_moment = max(worst_moment, float(np.abs(moments - now.base_moment).max()))
    assert max(np.linalg.norm(f) for f in forces) > 0.5 * inertia    # the impact is no small correction
    assert worst_force < 1e-3 * inertia and worst_moment < 1e-3 * inertia * config.length, \
        (worst_force, worst_moment, inertia)


def test_the_solution_converges_fast_in_the_spatial_step_where_tendons_end_mid_rod():
    """roboarm (two sections, the first section's tendons end at 0.295 m, where the strains jump): a
    section-1 tendon pulled over 0.1 s and held, 0.6 s at 5 ms steps, against the same at 3.75 mm
    steps. The tip agrees within 0.1 mm at 30 mm steps and the error falls more than fourfold per
    halving of the step (a history interpolated across the tendon end, or taken from its far side,
    made it first order: 2.5 mm at 30 mm, 1.2 mm at 15 mm)."""
    config = dataclasses.replace(load_config("roboarm"), section_friction=None)
    settings = DynamicsSettings.from_config(config, time_step=0.005)
    n = config.n_tendons

    def tips(step):
        rod = DynamicRod(config, settings, step=step, tolerance=1e-7)
        rest = np.full(n, 0.05)
        rod.rest(Loads(rest, gravity=False))
        out = []
        for k in range(120):
            tensions = rest.copy()
            tensions[0] += 0.6 * min(1.0, k / 20)
            out.append(rod.step(Loads(tensions, gravity=False)).tip_position.copy())
        return np.array(out)

    reference = tips(0.00375)
    coarse, finer = (np.abs(tips(step) - reference).max() for step in (0.03, 0.015))
    assert np.abs(reference - reference[0]).max() > 0.05               # the tip swings by centimetres
    assert coarse < 1e-4 and coarse > 4 * finer, (coarse, finer)


def test_rest_starts_afresh_whatever_ran_before():
    """roboarm (tendon friction on): a run, then rest() and the same run again, gives the same tips
    (a second rest once solved its equilibrium with the last run's friction directions: 0.4 mm
    apart here, 1.4 mm after 3 s of the identification excitation)."""
    config = load_config("roboarm")
    rod = DynamicRod(config, DynamicsSettings.from_config(config))
    pre = config.actuation.pretension
    pulls = [np.array([pre + 0.8 * np.sin(0.1 * k + 1) ** 2, pre, pre, pre, pre + 0.5 * np.sin(0.07 * k + 1) ** 2,
                       pre]) for k in range(60)]       # from a bent rest: friction matters there

    def run():
        rod.rest(Loads(pulls[0]))
        return np.array([rod.step(Loads(tensions)).tip_position.copy() for tensions in pulls])

    first = run()
    assert np.abs(rod._sigma).max() > 0.5              # the first run left its tendons sliding
    np.testing.assert_allclose(run(), first, rtol=0, atol=1e-6)   # the solve tolerance: 0.05 um
