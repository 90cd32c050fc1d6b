"""contarm_interfaces: every type of DESIGN.md exists, with its constants and sequence fields."""
from __future__ import annotations

import math

from contarm_interfaces.action import TrackPath
from contarm_interfaces.msg import ArmEvent, Obstacle, PathSpec, TendonCommand
from contarm_interfaces.srv import ForwardKinematics, InverseKinematics, PlanPath
from geometry_msgs.msg import Point, PoseStamped
from rclpy.serialization import deserialize_message, serialize_message


def round_trip(msg):
    return deserialize_message(serialize_message(msg), type(msg))


def test_tendon_command_modes_and_servo_range():
    assert TendonCommand.MODE_TENSION != TendonCommand.MODE_SERVO_POSITION
    assert (TendonCommand.SERVO_POSITION_MIN, TendonCommand.SERVO_POSITION_HOME,
            TendonCommand.SERVO_POSITION_MAX) == (0.0, 500.0, 1023.0)
    msg = TendonCommand(mode=TendonCommand.MODE_SERVO_POSITION, names=["s1_t1", "s1_t2"], values=[500.0, 512.5])
    back = round_trip(msg)
    assert list(back.values) == [500.0, 512.5] and list(back.names) == ["s1_t1", "s1_t2"]


def test_arm_event_kinds_are_distinct():
    kinds = {name: getattr(ArmEvent, name) for name in dir(ArmEvent) if name.startswith("KIND_")}
    assert len(kinds) == len(set(kinds.values())) >= 18
    for needed in ("LOAD_DETECTED", "CONTACT_DETECTED", "COMMAND_CLIPPED", "COMMAND_REFUSED",
                   "TENSION_LIMIT", "WATCHDOG_HOLD", "WATCHDOG_HOME", "SERVO_ALARM", "LINK_LOST"):
        assert f"KIND_{needed}" in kinds
    event = round_trip(ArmEvent(kind=ArmEvent.KIND_SERVO_ALARM, severity=ArmEvent.SEVERITY_ERROR,
                                device_ids=[3], values=[1.0], message="overload"))
    assert list(event.device_ids) == [3] and event.message == "overload"


def test_path_spec_and_obstacle():
    spec = PathSpec(type=PathSpec.TYPE_CIRCLE, center=Point(z=0.5), radius=0.05, num_points=0)
    assert PathSpec.DEFAULT_NUM_POINTS == 100
    assert len({PathSpec.TYPE_LINE, PathSpec.TYPE_POLYLINE, PathSpec.TYPE_CIRCLE,
                PathSpec.TYPE_RECTANGLE, PathSpec.TYPE_POINTS}) == 5
    assert round_trip(spec).radius == 0.05
    obstacle = Obstacle(id="ob1", center=Point(x=0.045, y=0.05, z=0.5), diameter=0.01, safety_width=0.012)
    assert round_trip(obstacle).safety_width == 0.012


def test_services_carry_single_samples_and_sequences():
    fk = ForwardKinematics.Request(evaluation=ForwardKinematics.Request.EVALUATE_STEADY_STATE,
                                   inputs=[TendonCommand(values=[1.0] * 6)] * 3)
    assert len(round_trip(fk).inputs) == 3
    fk_response = ForwardKinematics.Response(success=True, positions=[Point(x=0.1)] * 3, sample_time=0.03)
    assert len(round_trip(fk_response).positions) == 3
    ik = InverseKinematics.Request(targets=[Point(z=0.55)], refine=True, tolerance=0.001)
    assert round_trip(ik).targets[0].z == 0.55
    ik_response = InverseKinematics.Response(commands=[TendonCommand()], predicted_errors=[0.0005])
    assert list(round_trip(ik_response).predicted_errors) == [0.0005]
    plan = PlanPath.Response(success=True, min_clearance=math.inf, control_points=[Point(x=0.042)])
    plan.path.poses = [PoseStamped()] * 100
    back = round_trip(plan)
    assert len(back.path.poses) == 100 and math.isinf(back.min_clearance)


def test_track_path_action_parts():
    goal = TrackPath.Goal(closed_loop=True, sample_time=0.03, obstacles=[Obstacle(id="a", diameter=0.01)])
    assert round_trip(goal).closed_loop
    result = TrackPath.Result(success=True, points_sent=100, arm_length=0.59,
                              measured=[Point(x=math.nan)])
    result.max_abs_error_percent.x = 0.5
    back = round_trip(result)
    assert math.isnan(back.measured[0].x) and back.max_abs_error_percent.x == 0.5
    feedback = TrackPath.Feedback(index=3, total=100, error_norm=0.001)
    assert round_trip(feedback).index == 3
