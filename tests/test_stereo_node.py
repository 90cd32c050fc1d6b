"""stereo_node at the topic level: rendered camera frames in, the LED's position out; nothing out
when a camera stops, and the loss reported on diagnostics."""
from __future__ import annotations

import numpy as np
import pytest
from contarm_vision.render import render_leds
from contarm_vision.rig import default_rig
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped
from rclpy.qos import qos_profile_sensor_data
from ros_harness import reliable
from sensor_msgs.msg import Image

pytestmark = pytest.mark.topic


def image_msg(frame: np.ndarray, stamp) -> Image:
    msg = Image(height=frame.shape[0], width=frame.shape[1], encoding="mono8", step=frame.shape[1],
                data=frame.tobytes())
    msg.header.stamp = stamp
    msg.header.frame_id = "camera"
    return msg


def test_stereo_node_tracks_rendered_frames_and_stops_when_a_camera_does(processes, probe, tmp_path):
    rig = default_rig()
    calibration = tmp_path / "stereo.yaml"
    rig.to_yaml(calibration)
    node = processes.start_node("contarm_vision", "stereo_node", label="stereo",
                                params={"calibration": str(calibration), "stale_after": 0.3})
    node.wait_for_log("tracking the LED")
    positions = probe.collector(PointStamped, "ee_position", reliable())
    diagnostics = probe.collector(DiagnosticArray, "diagnostics", reliable())
    left = probe.node.create_publisher(Image, "camera/left/image_raw", qos_profile_sensor_data)
    right = probe.node.create_publisher(Image, "camera/right/image_raw", qos_profile_sensor_data)
    probe.wait_for_subscribers(left)
    probe.wait_for_subscribers(right)
    rng = np.random.default_rng(0)
    truth = []
    # images travel best effort (sensor-data QoS): under load some pairs are lost, so send until
    # enough positions came back (or 300 pairs)
    for k in range(300):
        p = np.array([0.1 * np.cos(0.2 * k), 0.1 * np.sin(0.2 * k), 0.579])
        truth.append(p)
        stamp = probe.node.get_clock().now().to_msg()
        left.publish(image_msg(render_leds(rig.left, p[None], rng=rng), stamp))
        right.publish(image_msg(render_leds(rig.right, p[None], rng=rng), stamp))
        probe.spin_for(0.03)
        if len(positions) >= 20:
            break
    probe.spin_until(lambda: len(positions) >= 20, 10.0, "positions for the pairs")
    got = {(m.header.stamp.sec, m.header.stamp.nanosec): np.array([m.point.x, m.point.y, m.point.z])
           for m in positions}
    assert all(m.header.frame_id == "contarm_base" for m in positions)
    errors = [min(np.linalg.norm(v - t) for t in truth) for v in got.values()]
    assert max(errors) < 0.003, max(errors)
    # the right camera stops: no position comes, diagnostics say which camera
    count = len(positions)
    for k in range(15):
        p = np.array([0.0, 0.1, 0.579])
        left.publish(image_msg(render_leds(rig.left, p[None], rng=rng), probe.node.get_clock().now().to_msg()))
        probe.spin_for(0.03)
    probe.spin_until(lambda: any(s.level == DiagnosticStatus.ERROR and "right" in s.message
                                 for d in diagnostics for s in d.status), 5.0, "right camera reported lost")
    assert len(positions) == count


def test_vision_in_the_loop_with_the_simulator_cameras(processes, probe, tmp_path):
    calibration = tmp_path / "stereo.yaml"
    default_rig().to_yaml(calibration)
    truth = probe.collector(PointStamped, "ee_position", reliable())
    seen = probe.collector(PointStamped, "vision/ee_position", reliable())
    processes.start_node("contarm_sim", "cosserat_node", label="sim",
                         params={"cameras": "default", "rate": 20.0, "dynamics": False}).wait_for_log("simulating")
    processes.start_node("contarm_vision", "stereo_node", label="stereo", params={"calibration": str(calibration)},
                         remaps={"ee_position": "vision/ee_position"}).wait_for_log("tracking the LED")
    probe.spin_until(lambda: len(seen) >= 10, 20.0, "positions from the simulator's camera images")

    def matched():
        """(seen, true) pairs of one sample instant: a stereo position stamped as a true sample."""
        by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m.point for m in truth}
        return [(m.point, by_stamp[(m.header.stamp.sec, m.header.stamp.nanosec)]) for m in seen
                if (m.header.stamp.sec, m.header.stamp.nanosec) in by_stamp]

    # each collector's reader matches its writer in its own time: a CI run had the first ten stereo
    # positions before the first true sample came, and none matched at that moment
    probe.spin_until(lambda: len(matched()) >= 5, 20.0, "five stereo positions stamped as true samples")
    for a, b in matched():
        assert np.linalg.norm([a.x - b.x, a.y - b.y, a.z - b.z]) < 0.003


def test_bad_parameters_stop_the_node_with_one_line(processes, tmp_path):
    calibration = tmp_path / "stereo.yaml"
    default_rig().to_yaml(calibration)
    node = processes.start_node("contarm_vision", "stereo_node", label="nodevice",
                                params={"calibration": str(calibration), "devices": ["/dev/no-camera-0", "7"]})
    assert node.wait(20.0) == 2
    assert "cannot open the left camera" in node.log()
    missing = processes.start_node("contarm_vision", "stereo_node", label="nocalib",
                                   params={"calibration": str(tmp_path / "missing.yaml")})
    assert missing.wait(20.0) == 2
    assert "parameter 'calibration'" in missing.log()


def image_publishers(probe, msg_type, suffix: str):
    """Reliable publishers of camera/left|right/image_raw<suffix>, matched with stereo_node."""
    publishers = [probe.node.create_publisher(msg_type, f"camera/{side}/image_raw{suffix}", reliable(10))
                  for side in ("left", "right")]
    for publisher in publishers:
        probe.wait_for_subscribers(publisher)
    return publishers


def _pairs(probe, left, right, rig, make, positions, want, rng, limit=200):
    """Publish rendered pairs (make(frame, stamp) -> message) until `want` positions came back."""
    for k in range(limit):
        p = np.array([0.05 * np.cos(0.3 * k), 0.05 * np.sin(0.3 * k), 0.579])
        stamp = probe.node.get_clock().now().to_msg()
        left.publish(make(render_leds(rig.left, p[None], rng=rng), stamp))
        right.publish(make(render_leds(rig.right, p[None], rng=rng), stamp))
        probe.spin_for(0.03)
        if len(positions) >= want:
            return


def test_yuyv_frames_over_reliable_qos_and_wrong_sizes_refused(processes, probe, tmp_path):
    """USB-camera YUYV frames over `qos:=reliable` give positions; then frames cropped
    to another size than the calibration's: no position, diagnostics ERROR naming both sizes."""
    rig = default_rig()
    calibration = tmp_path / "stereo.yaml"
    rig.to_yaml(calibration)
    processes.start_node("contarm_vision", "stereo_node", label="stereo",
                         params={"calibration": str(calibration), "qos": "reliable"}).wait_for_log("tracking")
    positions = probe.collector(PointStamped, "ee_position", reliable())
    diagnostics = probe.collector(DiagnosticArray, "diagnostics", reliable())
    left, right = image_publishers(probe, Image, "")

    def yuyv(frame, stamp):
        h, w = frame.shape
        packed = np.full((h, 2 * w), 128, np.uint8)
        packed[:, 0::2] = frame
        msg = Image(height=h, width=w, encoding="yuv422_yuy2", step=2 * w, data=packed.tobytes())
        msg.header.stamp = stamp
        return msg

    rng = np.random.default_rng(1)
    _pairs(probe, left, right, rig, yuyv, positions, 10, rng)
    probe.spin_until(lambda: len(positions) >= 10, 10.0, "positions from YUYV frames")
    # Pairs still in flight when the tenth position came (CI: an 11th) answer later: count once the
    # node has been quiet for 0.5 s, so only the cropped frames could add to it.
    count = -1
    while count != len(positions):
        count = len(positions)
        probe.spin_for(0.5)
    for _ in range(10):
        _pairs(probe, left, right, rig, lambda f, s: image_msg(np.ascontiguousarray(f[:360]), s), positions, 10 ** 6,
               rng, limit=1)
    probe.spin_until(lambda: any(s.level == DiagnosticStatus.ERROR and "640x360 px but the calibration is for "
                                 "640x480 px" in s.message for d in diagnostics for s in d.status), 5.0,
                     "the size refusal on diagnostics")
    assert len(positions) == count


def test_compressed_frames(processes, probe, tmp_path):
    import cv2
    from sensor_msgs.msg import CompressedImage

    rig = default_rig()
    calibration = tmp_path / "stereo.yaml"
    rig.to_yaml(calibration)
    processes.start_node("contarm_vision", "stereo_node", label="stereo",
                         params={"calibration": str(calibration), "transport": "compressed", "qos": "reliable"}
                         ).wait_for_log("tracking")
    positions = probe.collector(PointStamped, "ee_position", reliable())
    left, right = image_publishers(probe, CompressedImage, "/compressed")

    def jpeg(frame, stamp):
        ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 95])
        msg = CompressedImage(format="mono8; jpeg compressed mono8", data=data.tobytes())
        msg.header.stamp = stamp
        return msg

    _pairs(probe, left, right, rig, jpeg, positions, 10, np.random.default_rng(2))
    probe.spin_until(lambda: len(positions) >= 10, 10.0, "positions from jpeg frames")


def test_the_shipped_fast_dds_profile_delivers_every_1280x720_pair_at_30_fps(processes):
    """Two processes on this machine, 60 pairs of 1280x720 mono8 frames at 30 fps, reliable QoS,
    both with the profile the project ships (shared-memory segments big enough for a frame):
    every frame arrives."""
    import os
    from pathlib import Path

    from ament_index_python.packages import get_package_share_directory

    profile = Path(get_package_share_directory("contarm_bringup")) / "config" / "fastdds_large_images.xml"
    assert profile.is_file(), profile
    env = {**os.environ, "FASTDDS_DEFAULT_PROFILES_FILE": str(profile), "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)}
    script = Path(__file__).parent / "nodes" / "image_flood.py"
    sub = processes.start_script(script, "sub", "--count", "60", "--qos", "reliable", label="sub", env=env)
    sub.wait_for_log("subscribed")
    pub = processes.start_script(script, "pub", "--count", "60", "--qos", "reliable", label="pub", env=env)
    assert sub.wait(60.0) == 0, sub.log()
    assert pub.wait(30.0) == 0, pub.log()
    assert "received 60 60" in sub.log(), sub.log()
