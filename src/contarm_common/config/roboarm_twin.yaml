# The RoboArm twin: roboarm.yaml (the same rod, damping, tendon friction, dynamics block) with the
# AX-12 servo dynamics in place of the first-order lag, so the simulated arm is as hard as the real one:
# rod inertia and ringing, hysteresis from tendon friction, and servos that reach a goal no faster
# than their no-load speed, stop within their compliance margin (0, as roboarm_node writes it: within
# half an encoder tick) and turn through the gear backlash.
# `cosserat_node -p config:=roboarm_twin -p dynamics:=true`, `datagen --config roboarm_twin --dynamics`.
# Keep it in step with roboarm.yaml (src/contarm_sim/test/test_actuation.py checks that only the name and the servo
# block differ).
#
# RoboArm (Parvaresh & Moosavian, Robotica 2021, Table I): two 295 mm sections,
# three tendons each (RoboArm numbering 1,3,5 in section 1 and 2,4,6 in section 2),
# 1 mm backbone with E = 203 GPa, spacers every 30 mm.
#
# Given by the paper: section lengths, tendon count and 120-degree spacing,
# backbone diameter, Young's modulus, spacer spacing.
# ASSUMED (the paper does not give them): steel's shear modulus and density,
# tendon radial offset 12 mm, spacer mass 0.5 g, gravity along +z (the arm hangs from its actuation box),
# the actuation limits and pre-tension, the spool radius and series stiffness,
# and the actuator time constant.
name: roboarm_twin
gravity: [0.0, 0.0, 9.81]           # m/s^2 in contarm_base: z runs down the hanging arm (assumed; an upright
                                    # 1 mm rod buckles under the paper's 10 g tip load: pi^2 EI / (4 L^2) = 7 g)
base:
  position: [0.0, 0.0, 0.0]         # m, clamp in contarm_base
  rpy: [0.0, 0.0, 0.0]              # rad, roll-pitch-yaw of the clamp frame
backbone:
  diameter: 0.001                   # m, solid round rod (paper)
  youngs_modulus: 203.0e9           # Pa (paper)
  shear_modulus: 78.0e9             # Pa (assumed: steel)
  density: 7850.0                   # kg/m^3 (assumed: steel)
  damping:                          # dynamic model only (assumed; the paper gives none)
    bending: 1.2e-4                 # N m^2 s: the first mode (1.3 Hz hanging, with spacers) at ~5 % of
                                    # critical, B = 2 EI zeta / w1; Kelvin-Voigt damps mode n ~ w_n (mode 2 ~30 %)
    shear: 0.0                      # N s
    drag: 2.0e-3                    # N s^2/m^3: 1/2 rho_air C_d d of the 1 mm rod (7e-4) and more for the spacers
dynamics:                           # time integration of the dynamic model
  time_step: 0.005                  # s: 6 sub-steps per 0.03 s sample; resolves the first three modes
                                    # (1.3, ~8, ~22 Hz; w dt <= 0.7) and damps what aliases above 100 Hz
  alpha: -0.2                       # BDF-alpha: a little numerical damping of the highest modes
spacers:
  spacing: 0.030                    # m (paper)
  mass: 0.0005                      # kg each (assumed)
sections:                           # base to tip; each tendon ends at the end of its section
  - length: 0.295                   # m (paper)
    friction: 0.1                   # tendon-spacer mu, dynamic model only (assumed: steel on a drilled disk)
    tendons:                        # offset [m] (assumed 12 mm), angle from +x toward +y
      - {offset: 0.012, angle_deg: 0}
      - {offset: 0.012, angle_deg: 120}
      - {offset: 0.012, angle_deg: 240}
  - length: 0.295                   # m (paper)
    friction: 0.1                   # (assumed)
    tendons:                        # section 2 offset by 60 degrees (DESIGN.md)
      - {offset: 0.012, angle_deg: 60}
      - {offset: 0.012, angle_deg: 180}
      - {offset: 0.012, angle_deg: 300}
actuation:
  pretension: 0.05                  # N, least tension of any tendon (assumed)
  tension_max: 4.0                  # N (assumed; about 80 degrees of bending per section)
  spool_radius: 0.010               # m (assumed)
  tendon_stiffness: 200.0           # N/m, low-stiffness spring in series (assumed: 0..4 N spans ~390 servo ticks)
  time_constant: 0.02               # s, first-order actuator lag (assumed: a servo settles within a sample)
  servo:                            # actuator dynamics in place of the lag (contarm_common.servo.ServoMotion)
    max_speed_rpm: 59.0             # AX-12A no-load speed at 12 V (e-Manual); under load it is slower
    compliance_margin: 0            # ticks: roboarm_node writes 0 at start (the factory CW/CCW margin is 1, e-Manual)
    backlash: 0.005                 # rad at the spool (assumed: about one tick, 0.29 deg, of gear play)
