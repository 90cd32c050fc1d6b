"""recorder_node at the topic level: real processes, real Fast DDS, real rosbag2 files."""
from __future__ import annotations

import re
import signal

import pytest
import yaml
from contarm_interfaces.msg import ArmEvent, TendonCommand
from geometry_msgs.msg import PointStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rclpy.duration import Duration
from ros_harness import reliable

pytestmark = [pytest.mark.topic, pytest.mark.untimed]

ACK_TIMEOUT = Duration(seconds=10)


def command(i: int) -> TendonCommand:
    msg = TendonCommand(mode=TendonCommand.MODE_TENSION, names=[f"s{s}_t{t}" for s in (1, 2) for t in (1, 2, 3)])
    msg.header.stamp.sec = 1000 + i
    msg.header.frame_id = "contarm_base"
    msg.values = [float(i), 0.5 + i, 1.0, 2.0, 3.0, 4.0 + i / 1000.0]
    return msg


def read_bag(path):
    """Messages of the bag, decoded with the definitions stored in it: [(topic, msgtype, msg)]."""
    with AnyReader([path]) as reader:
        return [(c.topic, c.msgtype, reader.deserialize(raw, c.msgtype))
                for c, _, raw in reader.messages()]


def summary(recorder) -> int:
    match = recorder.wait_for_log(r"recorded (\d+) messages on (\d+) topics", timeout=15)
    return int(match.group(1))


def start_recorder(processes, bag, **params):
    recorder = processes.start_node("contarm_bringup", "recorder_node", params={"output": str(bag), **params},
                                    label="recorder")
    recorder.wait_for_log(r"recording .* to ")
    return recorder


def test_records_tendon_commands_in_order(processes, probe, tmp_path):
    bag = tmp_path / "run"
    recorder = start_recorder(processes, bag)
    pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
    probe.wait_for_subscribers(pub)
    sent = [command(i) for i in range(300)]
    for msg in sent:
        pub.publish(msg)
    assert pub.wait_for_all_acked(timeout=ACK_TIMEOUT)
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait() == 0
    assert summary(recorder) == len(sent)

    records = read_bag(bag)
    assert [t for t, _, _ in records] == ["/tendon_command"] * len(sent)
    assert {m for _, m, _ in records} == {"contarm_interfaces/msg/TendonCommand"}
    for original, (_, _, got) in zip(sent, records):
        assert list(got.values) == list(original.values)
        assert list(got.names) == list(original.names)
        assert got.header.stamp.sec == original.header.stamp.sec
        assert got.header.frame_id == "contarm_base"
        assert got.mode == TendonCommand.MODE_TENSION

    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["storage_identifier"] == "mcap"
    assert metadata["version"] == 9
    (topic,) = metadata["topics_with_message_count"]
    assert topic["message_count"] == len(sent)
    assert topic["topic_metadata"]["serialization_format"] == "cdr"
    # the type hash a Jazzy publisher announces is the one stored in the bag
    (endpoint,) = probe.node.get_publishers_info_by_topic("/tendon_command")
    assert topic["topic_metadata"]["type_description_hash"] == str(endpoint.topic_type_hash)
    (offered,) = topic["topic_metadata"]["offered_qos_profiles"]
    assert offered["reliability"] == "reliable" and offered["durability"] == "volatile"


def test_bag_decodes_with_an_independent_mcap_reader(processes, probe, tmp_path):
    """The MCAP file carries complete ros2msg schemas: the mcap library decodes it alone."""
    bag = tmp_path / "run"
    recorder = start_recorder(processes, bag)
    pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
    probe.wait_for_subscribers(pub)
    for i in range(20):
        pub.publish(command(i))
    assert pub.wait_for_all_acked(timeout=ACK_TIMEOUT)
    recorder.send_signal(signal.SIGTERM)
    assert recorder.wait() == 0

    (mcap_file,) = bag.glob("*.mcap")
    with open(mcap_file, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages())
    assert len(decoded) == 20
    schema, channel, _, msg = decoded[7]
    assert schema.encoding == "ros2msg" and schema.name == "contarm_interfaces/msg/TendonCommand"
    assert channel.message_encoding == "cdr" and channel.topic == "/tendon_command"
    assert list(msg.values) == list(command(7).values)


def test_sigterm_mid_run_loses_no_received_message(processes, probe, tmp_path):
    bag = tmp_path / "run"
    recorder = start_recorder(processes, bag)
    pub = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
    probe.wait_for_subscribers(pub)
    acked_before_signal = 400
    for i in range(acked_before_signal):
        pub.publish(command(i))
    assert pub.wait_for_all_acked(timeout=ACK_TIMEOUT)
    # keep publishing while the signal lands
    recorder.send_signal(signal.SIGTERM)
    for i in range(acked_before_signal, acked_before_signal + 400):
        pub.publish(command(i))
    assert recorder.wait() == 0
    recorded = summary(recorder)

    sequence = [int(msg.values[0]) for _, _, msg in read_bag(bag)]
    assert len(sequence) == recorded
    assert sequence == list(range(len(sequence))), "the bag must hold a gap-free prefix of what was sent"
    assert len(sequence) >= acked_before_signal


def test_discovers_topics_that_appear_later(processes, probe, tmp_path):
    bag = tmp_path / "run"
    recorder = start_recorder(processes, bag)
    commands = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
    probe.wait_for_subscribers(commands)
    commands.publish(command(0))
    recorder.wait_for_log(r"recording /tendon_command")
    # appears after the recorder started
    positions = probe.node.create_publisher(PointStamped, "ee_position", reliable())
    events = probe.node.create_publisher(ArmEvent, "events", reliable())
    probe.wait_for_subscribers(positions)
    probe.wait_for_subscribers(events)
    point = PointStamped()
    point.point.x, point.point.y, point.point.z = 0.01, -0.02, 0.55
    positions.publish(point)
    events.publish(ArmEvent(kind=ArmEvent.KIND_LOAD_DETECTED, severity=ArmEvent.SEVERITY_WARN,
                            message="load", values=[0.001, 0.0, -0.004]))
    for publisher in (commands, positions, events):
        assert publisher.wait_for_all_acked(timeout=ACK_TIMEOUT)
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait() == 0

    by_topic = {topic: msg for topic, _, msg in read_bag(bag)}
    assert set(by_topic) == {"/tendon_command", "/ee_position", "/events"}
    assert by_topic["/ee_position"].point.z == pytest.approx(0.55)
    assert by_topic["/events"].kind == ArmEvent.KIND_LOAD_DETECTED
    assert list(by_topic["/events"].values) == [0.001, 0.0, -0.004]
    # /rosout is excluded by default, although every node publishes it
    assert "recording /rosout" not in recorder.log()


def test_explicit_topic_list_records_only_those(processes, probe, tmp_path):
    bag = tmp_path / "run"
    recorder = start_recorder(processes, bag, topics=["/tendon_command"])
    commands = probe.node.create_publisher(TendonCommand, "tendon_command", reliable())
    others = probe.node.create_publisher(PointStamped, "ee_position", reliable())
    probe.wait_for_subscribers(commands)
    for i in range(5):
        commands.publish(command(i))
        others.publish(PointStamped())
    assert commands.wait_for_all_acked(timeout=ACK_TIMEOUT)
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait() == 0
    assert {topic for topic, _, _ in read_bag(bag)} == {"/tendon_command"}
    assert others.get_subscription_count() == 0


def test_existing_bag_path_is_never_overwritten(processes, tmp_path):
    bag = tmp_path / "taken"
    bag.mkdir()
    (bag / "keep.txt").write_text("precious")
    recorder = processes.start_node("contarm_bringup", "recorder_node", params={"output": str(bag)})
    assert recorder.wait() == 2
    assert re.search(r"exists; refusing to overwrite", recorder.log())
    assert sorted(p.name for p in bag.iterdir()) == ["keep.txt"]
    assert (bag / "keep.txt").read_text() == "precious"


@pytest.mark.parametrize("params, complaint", [
    ({"storage": "zip"}, r"parameter 'storage' = 'zip': must be one of"),
    ({"discovery_period": 0.0}, r"parameter 'discovery_period'"),
    ({"topics": ["tendon_command"]}, r"not a fully qualified ROS 2 name"),
    ({"exclude": ["(unclosed"]}, r"bad exclude pattern"),
])
def test_bad_parameters_stop_the_node_with_one_clear_line(processes, tmp_path, params, complaint):
    recorder = processes.start_node("contarm_bringup", "recorder_node",
                                    params={"output": str(tmp_path / "bag"), **params})
    assert recorder.wait() == 2
    assert re.search(complaint, recorder.log()), recorder.log()
    assert "Traceback" not in recorder.log()
    assert not (tmp_path / "bag").exists()
