"""cosserat_node at the topic level: commands in, the core's solution out, bad input refused."""
from __future__ import annotations

import time

import numpy as np
import pytest
from contarm_common.arm import load_config
from contarm_common.servo import ServoModel
from contarm_sim.solver import Loads, StaticSolver
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.duration import Duration
from rclpy.time import Time
from ros_harness import reliable
from sensor_msgs.msg import JointState

from contarm_interfaces.msg import ArmEvent, TendonCommand

pytestmark = pytest.mark.topic

CONFIG = load_config("roboarm")


def expected_tip(tensions, tip_mass=0.0):
    return StaticSolver(CONFIG).solve(Loads(np.asarray(tensions, float), tip_mass=tip_mass)).tip_position


def xyz(msg: PointStamped) -> np.ndarray:
    return np.array([msg.point.x, msg.point.y, msg.point.z])


@pytest.fixture
def sim(processes, probe):
    node = processes.start_node("contarm_sim", "cosserat_node",
                                params={"config": "roboarm", "rate": 50.0, "time_constant": 0.0, "dynamics": False},
                                label="cosserat")
    node.wait_for_log("simulating roboarm")
    topics = {
        "ee": probe.collector(PointStamped, "ee_position", reliable(100)),
        "state": probe.collector(JointState, "actuator_state", reliable(100)),
        "backbone": probe.collector(Path, "backbone", reliable(100)),
        "events": probe.collector(ArmEvent, "events", reliable(100)),
    }
    commands = probe.node.create_publisher(TendonCommand, "tendon_command", reliable(10))
    probe.wait_for_subscribers(commands)
    probe.spin_until(lambda: len(topics["ee"]) > 0, 20, "the first ee_position")
    # the node's reader has matched ours once it refuses a bad command with an event (until then what we
    # send is dropped: tests that send one command and judge its answer need this)
    probe.publish_until(commands, TendonCommand(values=[1.0]),
                        lambda: any(e.kind == ArmEvent.KIND_COMMAND_REFUSED for e in topics["events"]), 20,
                        "the node's refusal of a handshake command", every=0.2)
    probe.spin_for(0.5)   # the refusals of any sent meanwhile come too
    topics["events"].clear()
    return node, commands, topics


def settle_on(probe, received, target, what, tol=1e-6):
    """Spin until the latest ee_position is within tol of target."""
    probe.spin_until(lambda: received and np.linalg.norm(xyz(received[-1]) - target) < tol, 20, what)


@pytest.mark.untimed
def test_publishes_the_core_solution_for_commands(sim, probe):
    node, commands, topics = sim
    home = expected_tip([CONFIG.actuation.pretension] * 6)
    settle_on(probe, topics["ee"], home, "the home position")
    assert topics["ee"][-1].header.frame_id == "contarm_base"

    tensions = [1.5, 0.05, 0.3, 0.05, 0.8, 0.05]
    commands.publish(TendonCommand(mode=TendonCommand.MODE_TENSION, values=tensions))
    settle_on(probe, topics["ee"], expected_tip(tensions), "ee_position of the tension command")
    probe.spin_until(lambda: topics["state"] and np.allclose(topics["state"][-1].effort, tensions), 10,
                     "actuator_state effort")
    state = topics["state"][-1]
    assert list(state.name) == CONFIG.tendon_names
    assert np.allclose(state.position, ServoModel(CONFIG).ticks_to_rad(ServoModel(CONFIG).ticks(tensions)))

    def backbone_tip():
        last = topics["backbone"][-1].poses[-1].pose.position
        return np.array([last.x, last.y, last.z])

    probe.spin_until(lambda: topics["backbone"] and np.linalg.norm(backbone_tip() - expected_tip(tensions)) < 1e-6, 10,
                     "the backbone ending at the tip")
    # base and every spacer (the tip one included)
    assert len(topics["backbone"][-1].poses) == len(CONFIG.spacer_positions()) + 1

    # by name, in another order
    named = TendonCommand(mode=TendonCommand.MODE_TENSION, names=list(reversed(CONFIG.tendon_names)),
                          values=list(reversed([0.05, 1.0, 0.05, 0.05, 0.05, 2.0])))
    commands.publish(named)
    settle_on(probe, topics["ee"], expected_tip([0.05, 1.0, 0.05, 0.05, 0.05, 2.0]), "the named command")

    # servo positions through the servo model
    ticks = [650.0, 500.0, 520.0, 500.0, 700.0, 500.0]
    commands.publish(TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=ticks))
    settle_on(probe, topics["ee"], expected_tip(ServoModel(CONFIG).tensions(ticks)), "the servo command")


BAD_COMMANDS = [
    (TendonCommand(values=[1.0] * 5), "expected 6 values"),
    (TendonCommand(values=[1.0] * 5 + [float("nan")]), "not finite"),
    (TendonCommand(values=[1.0] * 5 + [50.0]), "outside the limits"),
    (TendonCommand(mode=7, values=[1.0] * 6), "unknown mode"),
    (TendonCommand(names=["a"] * 6, values=[1.0] * 6), "not the arm's tendons"),
    (TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, values=[2000.0] * 6), "within"),
]


@pytest.mark.untimed
def test_bad_commands_are_refused_and_the_node_keeps_its_state(sim, probe):
    """Each bad command in turn on one node: refused with its reason, the shape of the good one kept."""
    node, commands, topics = sim
    good = [0.05, 2.0, 0.05, 0.05, 0.05, 0.05]
    commands.publish(TendonCommand(values=good))
    settle_on(probe, topics["ee"], expected_tip(good), "the good command")
    for bad, reason in BAD_COMMANDS:
        refused = [e for e in topics["events"] if e.kind == ArmEvent.KIND_COMMAND_REFUSED]
        commands.publish(bad)
        probe.spin_until(lambda: sum(e.kind == ArmEvent.KIND_COMMAND_REFUSED for e in topics["events"])
                         > len(refused), 10, f"a COMMAND_REFUSED event for {reason!r}")
        event = [e for e in topics["events"] if e.kind == ArmEvent.KIND_COMMAND_REFUSED][len(refused)]
        assert reason in event.message and event.source == "/cosserat", (reason, event.message)
        count = len(topics["ee"])
        probe.spin_until(lambda: len(topics["ee"]) >= count + 10, 10, f"more ee_position after {reason!r}")
        assert np.linalg.norm(xyz(topics["ee"][-1]) - expected_tip(good)) < 1e-6, reason
        assert node.running and reason in node.log()


def test_a_command_acts_from_the_first_sample_at_or_after_its_stamp(sim, probe):
    """DESIGN.md, "Stamps": a command stamped 0.4 s ahead leaves every ee_position stamped before that
    instant on the old shape and every one stamped at or after it on the new one."""
    node, commands, topics = sim
    home = expected_tip([CONFIG.actuation.pretension] * 6)
    settle_on(probe, topics["ee"], home, "the home position")
    pulled = [1.5, 0.05, 0.3, 0.05, 0.8, 0.05]
    act_at = probe.node.get_clock().now() + Duration(seconds=0.4)
    msg = TendonCommand(values=pulled)
    msg.header.stamp = act_at.to_msg()
    first = len(topics["ee"])
    commands.publish(msg)
    act_ns = act_at.nanoseconds

    def stamp_ns(m):
        return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec

    probe.spin_until(lambda: any(stamp_ns(m) > act_ns + 100_000_000 for m in topics["ee"][first:]), 10,
                     "ee_position stamped 0.1 s after the command's stamp")
    after = topics["ee"][first:]
    before = [m for m in after if stamp_ns(m) < act_ns]
    assert len(before) >= 10                       # 0.4 s at 50 Hz: the command waited for its stamp
    assert all(np.linalg.norm(xyz(m) - home) < 1e-9 for m in before)
    target = expected_tip(pulled)
    assert all(np.linalg.norm(xyz(m) - target) < 1e-6 for m in after if stamp_ns(m) >= act_ns)
    steps = np.diff([stamp_ns(m) for m in after]) * 1e-9
    assert np.all(steps > 0) and abs(float(np.median(steps)) - 0.02) < 0.002   # stamps are the sample instants


def test_a_command_later_than_its_instant_acts_from_the_next_and_is_logged(sim, probe):
    """A command stamped 50 ms ago (within max_command_age, 0.1 s) names a sample instant already simulated:
    it acts from the next one, and the node says so (a sender whose stamps race the arm's ticks has its
    path shifted by a sample, which a consumer judging by stamp would otherwise not see)."""
    node, commands, topics = sim
    home = expected_tip([CONFIG.actuation.pretension] * 6)
    settle_on(probe, topics["ee"], home, "the home position")
    pulled = [1.5, 0.05, 0.3, 0.05, 0.8, 0.05]
    msg = TendonCommand(values=pulled)
    msg.header.stamp = (probe.node.get_clock().now() - Duration(seconds=0.05)).to_msg()
    commands.publish(msg)
    settle_on(probe, topics["ee"], expected_tip(pulled), "the late command's shape")
    node.wait_for_log(r"a tendon_command stamped [\d.]+ ms before the last sample instant simulated came after it: "
                      r"it acts from the next instant, later than its stamp says \(1 so far\)")


@pytest.mark.untimed
def test_tip_mass_changes_at_run_time(sim, probe):
    node, commands, topics = sim
    tensions = [0.05, 0.05, 0.05, 1.0, 0.05, 0.05]
    commands.publish(TendonCommand(values=tensions))
    settle_on(probe, topics["ee"], expected_tip(tensions), "the command")
    client = probe.node.create_client(SetParameters, "/cosserat/set_parameters")
    probe.wait_for_service(client)

    def set_tip_mass(value):
        value_msg = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        return probe.call(client, SetParameters.Request(parameters=[Parameter(name="tip_mass", value=value_msg)]))

    assert set_tip_mass(0.005).results[0].successful
    settle_on(probe, topics["ee"], expected_tip(tensions, tip_mass=0.005), "the loaded position")
    refused = set_tip_mass(-1.0).results[0]
    assert not refused.successful


@pytest.mark.untimed
def test_bad_config_stops_with_one_line(processes, tmp_path):
    node = processes.start_node("contarm_sim", "cosserat_node", params={"config": str(tmp_path / "none.yaml")})
    assert node.wait() == 2
    assert "no arm configuration file" in node.log() and "Traceback" not in node.log()


def _set(probe, client, name, values):
    value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=list(values))
    return probe.call(client, SetParameters.Request(parameters=[Parameter(name=name, value=value)])).results[0]


@pytest.mark.untimed
def test_a_rigid_obstacle_holds_the_tip_where_it_met_it(sim, probe):
    node, commands, topics = sim
    start = [0.05] * 6
    bent = [0.45, 0.05, 0.05, 0.45, 0.05, 0.05]
    commands.publish(TendonCommand(values=start))
    settle_on(probe, topics["ee"], expected_tip(start), "the straight arm")
    free_start, free_bent = expected_tip(start), expected_tip(bent)
    # a ball half way along the swing, its centre on the chord
    centre = 0.5 * (free_start + free_bent)
    client = probe.node.create_client(SetParameters, "/cosserat/set_parameters")
    probe.wait_for_service(client)
    assert _set(probe, client, "obstacle", [*centre, 0.01]).successful
    for k in range(1, 21):  # swing there in 20 steps: the tip meets the ball on the way
        commands.publish(TendonCommand(values=list(np.array(start) + k / 20 * (np.array(bent) - start))))
        probe.spin_for(0.05)
    probe.spin_for(0.3)
    tip = xyz(topics["ee"][-1])
    assert abs(np.linalg.norm(tip - centre) - 0.01) < 1e-4   # held on the surface
    assert np.linalg.norm(tip - free_bent) > 0.01             # not where the free arm goes
    assert not _set(probe, client, "obstacle", [0.0, 0.0, 0.5]).successful
    assert _set(probe, client, "obstacle", [0.0, 0.0, 0.0, 0.0]).successful  # removed: the free shape again
    settle_on(probe, topics["ee"], free_bent, "the free arm once the obstacle is gone", tol=1e-5)


@pytest.mark.untimed
def test_measured_tensions_drive_the_rod(processes, probe):
    processes.start_node("contarm_sim", "cosserat_node", label="cosserat",
                         params={"config": "roboarm", "tension_source": "measured", "time_constant": 0.0,
                                 "lockstep": True, "dynamics": False},
                         remaps={"actuator_state": "sim/actuator_state"}).wait_for_log("simulating roboarm")
    ee = probe.collector(PointStamped, "ee_position", reliable(100))
    measured = probe.node.create_publisher(JointState, "measured_tensions", reliable(10))
    probe.wait_for_subscribers(measured)
    names = CONFIG.tendon_names
    tensions = [0.05, 0.8, 0.05, 0.05, 0.05, 0.3]
    order = [5, 4, 3, 2, 1, 0]  # by name, in any order
    msg = JointState(name=[names[i] for i in order], effort=[tensions[i] for i in order])
    msg.header.stamp = probe.node.get_clock().now().to_msg()
    # sent until answered (lockstep: one sample per message, each the same shape with no lag)
    sent = probe.publish_until(measured, msg, lambda: ee, 10, "the answer to the measured tensions", every=0.5)
    probe.spin_for(0.5)
    assert 1 <= len(ee) <= sent
    assert np.linalg.norm(xyz(ee[-1]) - expected_tip(tensions)) < 1e-6
    assert (ee[-1].header.stamp.sec, ee[-1].header.stamp.nanosec) == (msg.header.stamp.sec, msg.header.stamp.nanosec)
    answered = len(ee)
    measured.publish(JointState(name=names[:5], effort=[1.0] * 5))  # refused: a tendon missing
    probe.spin_for(0.5)
    assert len(ee) == answered


def test_a_stale_command_is_dropped_on_the_clock_with_an_event(sim, probe):
    """Commands 300 ms old (what an outage leaves queued) never move the simulated arm; a fresh one does."""
    import rclpy.duration

    node, commands, topics = sim
    home = expected_tip([CONFIG.actuation.pretension] * 6)
    settle_on(probe, topics["ee"], home, "the home position")
    # a stream of them until three were judged: the depth-1 subscription keeps only the newest, so on
    # a busy machine one may be overwritten before its callback runs (CI: 2 events for 3 commands)
    deadline = time.monotonic() + 10.0
    while sum(e.kind == ArmEvent.KIND_COMMAND_STALE for e in topics["events"]) < 3:
        assert time.monotonic() < deadline, "fewer than 3 COMMAND_STALE events in 10 s"
        stale = TendonCommand(mode=TendonCommand.MODE_TENSION, values=[1.5, 0.05, 0.3, 0.05, 0.8, 0.05])
        stale.header.stamp = (probe.node.get_clock().now() - rclpy.duration.Duration(seconds=0.3)).to_msg()
        commands.publish(stale)
        probe.spin_for(0.05)
    events = [e for e in topics["events"] if e.kind == ArmEvent.KIND_COMMAND_STALE]
    assert all(0.25 < e.values[0] < 1.0 and e.values[1] == pytest.approx(0.1) for e in events)
    probe.spin_for(0.2)
    assert np.linalg.norm(xyz(topics["ee"][-1]) - home) < 1e-6   # never applied
    fresh = TendonCommand(mode=TendonCommand.MODE_TENSION, values=[1.5, 0.05, 0.3, 0.05, 0.8, 0.05])
    fresh.header.stamp = probe.node.get_clock().now().to_msg()
    commands.publish(fresh)
    settle_on(probe, topics["ee"], expected_tip([1.5, 0.05, 0.3, 0.05, 0.8, 0.05]), "the fresh command")


REST_STAMP_NS = 1   # the stamp (0 s, 1 ns) of the rest commands: lockstep answers with the command's stamp


def answered_at_rest(probe, commands, answers: list, config) -> None:
    """Lockstep: rest commands (pretension, stamped REST_STAMP_NS) until one is answered. Our writer can
    match the node's reader before that reader has matched it, and a command sent then is lost (seen once:
    no answer to the first command in 20 s); one only slow is answered later, maybe after the pull began
    (seen in CI). Count the samples at rest by stamp when the run is over (`rest_samples`)."""
    for _ in range(20):
        rest = TendonCommand(mode=TendonCommand.MODE_TENSION, names=config.tendon_names,
                             values=[config.actuation.pretension] * config.n_tendons)
        rest.header.stamp.nanosec = REST_STAMP_NS
        commands.publish(rest)
        deadline = time.monotonic() + 1.0
        while not answers and time.monotonic() < deadline:
            probe.spin_for(0.02)
        if answers:
            return
    raise AssertionError("no answer to a rest command in 20 s")


def is_rest_answer(msg) -> bool:
    return msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == REST_STAMP_NS


def pull_answers(probe, commands, answers: list, config, tensions, first: int, count: int) -> np.ndarray:
    """Lockstep: commands first..first+count-1 (stamped k + 1 s), each awaited by its stamp; the tips
    answered to them, in order (the node answers in the order it accepted)."""
    for k in range(first, first + count):
        msg = TendonCommand(mode=TendonCommand.MODE_TENSION, names=config.tendon_names, values=tensions)
        msg.header.stamp.sec = k + 1
        commands.publish(msg)
        probe.spin_until(lambda: any(m.header.stamp.sec == k + 1 for m in answers), 20,
                         f"the answer to command {k}")
    pulled = [m for m in answers if first + 1 <= m.header.stamp.sec <= first + count]
    assert [m.header.stamp.sec for m in pulled] == list(range(first + 1, first + count + 1))
    return np.array([xyz(m) for m in pulled])


@pytest.mark.untimed
def test_dynamics_in_lockstep_answers_each_command_with_the_dynamic_rods_next_sample(processes, probe):
    """dynamics:=true: a tendon pulled at once makes the tip move over several samples and overshoot
    the static shape (it rings), each answer the core's DynamicRod after that many sub-steps."""
    from contarm_sim.dynamics import DynamicRod, DynamicsSettings

    config = load_config("roboarm_1section")
    node = processes.start_node("contarm_sim", "cosserat_node", label="cosserat",
                                params={"config": "roboarm_1section", "dynamics": True, "lockstep": True,
                                        "time_constant": 0.0, "rate": 1 / 0.03})
    node.wait_for_log("dynamics in 6 sub-steps of 5.00 ms")
    ee = probe.collector(PointStamped, "ee_position", reliable(100))
    commands = probe.node.create_publisher(TendonCommand, "tendon_command", reliable(100))
    probe.wait_for_subscribers(commands)
    probe.wait_for_matched_publishers("ee_position")   # an answer sent before the match would be lost
    rest = np.full(3, config.actuation.pretension)
    answered_at_rest(probe, commands, ee, config)
    tensions = [1.5, 0.05, 0.05]
    samples = 20
    got = pull_answers(probe, commands, ee, config, tensions, 0, samples)
    answered = sum(is_rest_answer(m) for m in ee)
    rod = DynamicRod(config, DynamicsSettings.from_config(config, time_step=0.005))   # the node's default step

    def reference(at_rest: int) -> np.ndarray:
        """The core's rod after `at_rest` samples at rest, then the pull."""
        rod.rest(Loads(rest))
        for _ in range(at_rest * 6):
            rod.step(Loads(rest))
        tips = []
        for _ in range(samples):
            for _ in range(6):
                state = rod.step(Loads(np.array(tensions)))
            tips.append(state.tip_position)
        return np.array(tips)

    # the node made a sample at rest for each rest command it took; how many is not this test's to know
    # (an answer sent before the node's writer matched our reader is lost; CI runs matched the core's
    # rod after 2 samples at rest with 1 heard, and another none of 1-5). After rod.rest() the rod moves by
    # < 0.3 um over the samples at rest, against centimetres of swing: 1 um tells the rod's answer
    # from any other, whatever that count
    expected = reference(answered)
    assert np.allclose(got, expected, rtol=0, atol=1e-6), (answered, np.abs(got - expected).max())
    static = StaticSolver(config).solve(Loads(np.array(tensions))).tip_position
    start = StaticSolver(config).solve(Loads(np.full(3, config.actuation.pretension))).tip_position
    travel = np.linalg.norm(static - start)
    assert np.linalg.norm(got[0] - start) < 0.5 * travel          # it takes time to get there
    assert max(np.dot(p - start, static - start) / travel for p in got) > 1.05 * travel   # and overshoots


@pytest.mark.untimed
def test_dynamics_with_an_obstacle_the_tip_stops_on_it_and_swings_on_once_it_is_removed(processes, probe):
    """dynamics (the default) with `obstacle` on the swing of a pulled tendon (lockstep): no answer shows the
    tip inside the sphere, it comes to rest on its surface far from the free static shape, and with
    the obstacle removed (`ros2 param set`) the tip swings on toward that shape."""
    config = load_config("roboarm_1section")
    tensions = [1.5, 0.05, 0.05]
    start = StaticSolver(config).solve(Loads(np.full(3, config.actuation.pretension))).tip_position
    free = StaticSolver(config).solve(Loads(np.array(tensions))).tip_position
    radius = 0.01
    centre = 0.5 * (start + free) + radius * (free - start) / np.linalg.norm(free - start)
    node = processes.start_node("contarm_sim", "cosserat_node", label="cosserat",   # dynamics: the default
                                params={"config": "roboarm_1section", "lockstep": True, "time_constant": 0.0,
                                        "rate": 1 / 0.03, "obstacle": [*centre, radius]})
    node.wait_for_log("dynamics in 6 sub-steps of 5.00 ms")
    ee = probe.collector(PointStamped, "ee_position", reliable(100))
    commands = probe.node.create_publisher(TendonCommand, "tendon_command", reliable(100))
    probe.wait_for_subscribers(commands)
    probe.wait_for_matched_publishers("ee_position")   # an answer sent before the match would be lost
    answered_at_rest(probe, commands, ee, config)

    def answers(first, count):
        return pull_answers(probe, commands, ee, config, tensions, first, count)

    held = answers(0, 40)                  # 1.2 s
    distance = np.linalg.norm(held - centre, axis=1)
    assert distance.min() > radius - 1e-6, radius - distance.min()
    assert abs(distance[-1] - radius) < 1e-6 and np.abs(held[-5:] - held[-1]).max() < 1e-6   # at rest on it
    assert np.linalg.norm(held[-1] - free) > 0.02
    client = probe.node.create_client(SetParameters, "/cosserat/set_parameters")
    probe.wait_for_service(client)
    assert _set(probe, client, "obstacle", [0.0, 0.0, 0.0, 0.0]).successful
    released = answers(40, 10)
    assert np.linalg.norm(released[-1] - free) < 0.5 * np.linalg.norm(held[-1] - free)


def test_dynamics_follows_measured_tensions_and_its_cameras_see_the_moving_tip(processes, probe):
    """The default dynamic rod with tension_source:=measured and cameras:=default (lockstep): each
    measured JointState advances the rod one sample (the core's DynamicRod after that many
    sub-steps), and both cameras' images of each sample carry its stamp with the LED where the rig
    projects the answered tip (the brightest pixel within 3 px): the cameras see the dynamic tip."""
    from contarm_sim.dynamics import DynamicRod, DynamicsSettings
    from contarm_vision.rig import default_rig
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    config = load_config("roboarm_1section")
    node = processes.start_node("contarm_sim", "cosserat_node", label="cosserat",
                                params={"config": "roboarm_1section", "tension_source": "measured",
                                        "time_constant": 0.0, "lockstep": True, "rate": 1 / 0.03,
                                        "cameras": "default"})
    node.wait_for_log("dynamics in 6 sub-steps")
    ee = probe.collector(PointStamped, "ee_position", reliable(100))
    images = {side: probe.collector(Image, f"camera/{side}/image_raw", qos_profile_sensor_data)
              for side in ("left", "right")}
    measured = probe.node.create_publisher(JointState, "measured_tensions", reliable(100))
    probe.wait_for_subscribers(measured)
    tensions = [1.2, 0.05, 0.3]
    for k in range(12):
        msg = JointState(name=config.tendon_names, effort=tensions)
        msg.header.stamp.sec = k + 1
        measured.publish(msg)
        probe.spin_until(lambda: len(ee) == k + 1, 20, f"the answer to measured tensions {k}")
    probe.spin_for(0.3)
    rod = DynamicRod(config, DynamicsSettings.from_config(config, time_step=0.005))
    rod.rest(Loads(np.full(3, config.actuation.pretension)))
    expected = []
    for _ in range(12):
        for _ in range(6):
            state = rod.step(Loads(np.array(tensions)))
        expected.append(state.tip_position.copy())
    got = np.array([xyz(m) for m in ee])
    assert np.allclose(got, expected, rtol=0, atol=1e-9)
    assert np.linalg.norm(got[-1] - got[0]) > 0.005                   # it moved over the samples
    rig = default_rig()
    tips = {m.header.stamp.sec: xyz(m) for m in ee}
    for side, camera in (("left", rig.left), ("right", rig.right)):
        seen = [m for m in images[side] if m.header.stamp.sec in tips]
        assert len(seen) >= 6, (side, len(seen))                      # best effort: most of the 12
        for m in seen:
            frame = np.frombuffer(bytes(m.data), np.uint8).reshape(m.height, m.width)
            row, col = np.unravel_index(np.argmax(frame), frame.shape)
            projected = camera.project(tips[m.header.stamp.sec][None])[0]
            assert np.hypot(col - projected[0], row - projected[1]) < 3.0, (side, m.header.stamp.sec)


def test_the_dynamic_rod_keeps_wall_time_through_a_stall_of_its_node(processes, probe):
    """A physical arm does not wait while its node is held up: the dynamic rod on its clock, pulled from
    a stamped instant, its process stopped (SIGSTOP) for 0.6 s = 20 samples mid-swing. After it resumes,
    every ee_position stamped t is the core's DynamicRod after the pull's (t - t_pull) / dt + 1 samples,
    to 10 um against centimetres of swing: the rod moved through the stall (it used to step once for
    the whole stall and so ran 19 samples behind wall time ever after); the samples of the stall are not
    published except the last 5 (a sensor's lost measurements, logged)."""
    import signal

    from contarm_sim.dynamics import DynamicRod, DynamicsSettings

    config = load_config("roboarm_1section")
    dt = 0.03
    node = processes.start_node("contarm_sim", "cosserat_node", label="cosserat",
                                params={"config": "roboarm_1section", "dynamics": True, "time_constant": 0.0,
                                        "rate": 1 / dt})
    node.wait_for_log("dynamics in 6 sub-steps of 5.00 ms")
    ee = probe.collector(PointStamped, "ee_position", reliable(1000))
    commands = probe.node.create_publisher(TendonCommand, "tendon_command", reliable(10))
    probe.wait_for_subscribers(commands)
    probe.spin_until(lambda: len(ee) > 0, 20, "the first ee_position")

    def stamp_ns(m):
        return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec

    tensions = [1.5, 0.05, 0.05]
    pull = TendonCommand(values=tensions)
    pull_ns = (probe.node.get_clock().now() + Duration(seconds=0.3)).nanoseconds
    pull.header.stamp = Time(nanoseconds=pull_ns).to_msg()
    # the same stamped command until the node's reader has it (sent again, it changes nothing)
    probe.publish_until(commands, pull, lambda: any(stamp_ns(m) >= pull_ns + 60_000_000 for m in ee), 10,
                        "samples stamped 60 ms after the pull's instant")
    node.send_signal(signal.SIGSTOP)
    try:
        time.sleep(0.6)
    finally:
        node.send_signal(signal.SIGCONT)
    probe.spin_until(lambda: any(stamp_ns(m) >= pull_ns + 1_500_000_000 for m in ee), 10,
                     "samples stamped 1.5 s after the pull's instant")
    after = [m for m in ee if stamp_ns(m) >= pull_ns]
    first_ns = stamp_ns(after[0])                      # the first sample instant at or after the stamp
    assert first_ns - pull_ns < dt * 1e9
    steps = np.round(np.diff([stamp_ns(m) for m in after]) / (dt * 1e9)).astype(int)
    assert steps.max() >= 10, steps                    # the stall: samples not published
    rod = DynamicRod(config, DynamicsSettings.from_config(config, time_step=dt / 6))
    rod.rest(Loads(np.full(3, config.actuation.pretension)))
    samples = round((stamp_ns(after[-1]) - first_ns) / (dt * 1e9)) + 1
    expected = []
    for _ in range(samples):
        for _ in range(6):
            state = rod.step(Loads(np.array(tensions)))
        expected.append(state.tip_position.copy())
    index = [round((stamp_ns(m) - first_ns) / (dt * 1e9)) for m in after]
    got = np.array([xyz(m) for m in after])
    error = np.linalg.norm(got - np.array(expected)[index], axis=1)
    assert error.max() < 1e-5, (error.max(), steps)
    swing = np.ptp(np.array(expected), axis=0).max()
    assert swing > 0.01                                # centimetres of swing: 10 um tells the instant
    node.wait_for_log(r"\d+ sample\(s\) simulated but not published: the timer's callback came that late")


def test_a_command_that_comes_during_a_slow_sample_acts_at_its_stamp(probe):
    """A sample whose solve outlasts the sample period (the dynamic rod's first steps with a load put on,
    camera images rendered beside it) must not hold back a command that comes meanwhile: stamped for the
    next instant, it acts there (DESIGN.md, "Stamps"), not a sample later. The node runs in this process,
    spun as its main() spins it (two executor threads), with one sample's solve made 80 ms long at 20 Hz.
    Spun in one thread (as until 2026-12-25), the next instant's timer went before the waiting command
    (rclpy takes the ready timers first), which then counted as late and acted from the instant after."""
    import threading

    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter as Override

    from contarm_sim.cosserat_node import CosseratNode

    node = CosseratNode(parameter_overrides=[Override("config", value="roboarm"), Override("rate", value=20.0),
                                             Override("time_constant", value=0.0), Override("dynamics", value=False)])
    executor = MultiThreadedExecutor(num_threads=2)   # cosserat_node.main's run_node(..., threads=2)
    executor.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    slow, started, slowed = threading.Event(), threading.Event(), []
    tick = node._tick

    def slow_tick(stamp=None, publish=True):
        if slow.is_set() and not slowed:
            slowed.append(stamp.sec * 1_000_000_000 + stamp.nanosec)
            started.set()
            time.sleep(0.08)      # past the next instant (50 ms on)
        tick(stamp, publish)

    node._tick = slow_tick
    try:
        spinner.start()
        ee = probe.collector(PointStamped, "ee_position", reliable(100))
        commands = probe.node.create_publisher(TendonCommand, "tendon_command", reliable(10))
        probe.wait_for_subscribers(commands)
        home = expected_tip([CONFIG.actuation.pretension] * 6)
        settle_on(probe, ee, home, "the home position")
        slow.set()
        assert started.wait(5.0), "no slow sample"
        period = 50_000_000
        act_ns = slowed[0] + period - 5_000_000          # just before the next instant, as planner_node stamps
        pulled = [1.5, 0.05, 0.3, 0.05, 0.8, 0.05]
        msg = TendonCommand(values=pulled)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(act_ns, 1_000_000_000)
        commands.publish(msg)

        def stamp_ns(m):
            return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec

        next_instant = slowed[0] + period
        probe.spin_until(lambda: any(stamp_ns(m) >= next_instant for m in ee), 5.0, "the sample after the slow one")
        sample = next(m for m in ee if stamp_ns(m) >= next_instant)
        assert stamp_ns(sample) == next_instant
        assert np.linalg.norm(xyz(sample) - expected_tip(pulled)) < 1e-6, "the command acted a sample late"
        assert node.late_commands == 0
    finally:
        stop.set()
        spinner.join(timeout=2.0)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
