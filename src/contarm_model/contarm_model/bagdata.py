"""Datasets from rosbag2 bags (ours or `ros2 bag record`'s), read with rosbags.

Inputs come from `tendon_command` (contarm_interfaces/TendonCommand: values in
its mode's unit) or `actuator_state` (sensor_msgs/JointState: effort =
tension [N]); outputs from `ee_position` (geometry_msgs/PointStamped).
Messages are placed on a uniform sample clock t_k = t_0 + k dt (header stamps,
or the bag's receive time when a stamp is zero): the output at t_k is the
`ee_position` nearest to t_k within dt/2, the input is the last command at or
before t_k (zero-order hold, as a servo holds it). Duplicate stamps keep the
last message; a gap of up to `max_gap` missing outputs is interpolated
linearly, a longer one is an error naming where it is.

`lockstep=True` reads a bag of a lockstep simulator (cosserat_node
lockstep:=true), which stamps its answer to each command with that command's own
stamp although it is the state the command produced, one sample later: commands
and answers are paired by stamp and y(k) = the answer to u(k-1), the state before
u(k) acts, as in `datagen` files and on a real arm. Its sample time is the
stamps' median spacing unless `dt` is given: a lockstep simulator can be fed
faster than real time (excitation_node `period` below `dt`), and then the stamps
are the wall clock's, `period` apart, while the samples are `dt` apart.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from contarm_common.commands import CommandError, in_arm_order
from rosbags.highlevel import AnyReader

from contarm_model.data import DataError, Dataset

TENSION, SERVO = 0, 1  # TendonCommand.MODE_*


def _deserialize(reader, raw: bytes, msgtype: str):
    """rosbags' CDR reader insists that the message ends where the buffer does, but
    rmw_fastrtps's serialize_message was seen to append 8 bytes (a JointState with an
    empty sequence): a message that parses once up to 8 trailing bytes are cut is accepted."""
    try:
        return reader.deserialize(raw, msgtype)
    except Exception as error:  # AnyReaderError
        if "size mismatch" not in str(error):
            raise DataError(f"cannot decode a {msgtype} message: {error}") from None
        for cut in range(1, 9):
            try:
                return reader.deserialize(raw[:-cut], msgtype)
            except Exception:  # noqa: BLE001 - try the next length
                continue
        raise DataError(f"cannot decode a {msgtype} message: {error}") from None


def _stamp_ns(msg, received_ns: int) -> int:
    header = getattr(msg, "header", None)
    if header is not None and (header.stamp.sec or header.stamp.nanosec):
        return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return int(received_ns)


def _dedupe(stamps: list[int], rows: list) -> tuple[np.ndarray, np.ndarray]:
    """Sort by stamp; for equal stamps keep the last one received."""
    order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
    s = np.asarray(stamps, dtype=np.int64)[order]
    v = np.asarray(rows, float)[order]
    keep = np.ones(len(s), bool)
    keep[:-1] = s[1:] != s[:-1]
    return s[keep], v[keep]


def dataset_from_bag(path: str | Path, input_topic: str | None = None, output_topic: str = "/ee_position",
                     dt: float | None = None, max_gap: int = 5, arm_length: float | None = None,
                     lockstep: bool = False) -> Dataset:
    path = Path(path)
    if not path.exists():
        raise DataError(f"no bag at {path}")
    try:
        reader = AnyReader([path])
        reader.open()
    except Exception as error:  # rosbags raises its own error types
        raise DataError(f"cannot read the bag {path}: {error}") from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        candidates = [input_topic] if input_topic else ["/tendon_command", "/actuator_state"]
        chosen = next((topic for topic in candidates if topic in topics), None)
        if chosen is None:
            raise DataError(f"{path}: no input topic ({' or '.join(candidates)}); the bag has {sorted(topics)}")
        if output_topic not in topics:
            raise DataError(f"{path}: no output topic {output_topic}; the bag has {sorted(topics)}")
        in_type, out_type = topics[chosen], topics[output_topic]
        if in_type not in ("contarm_interfaces/msg/TendonCommand", "sensor_msgs/msg/JointState"):
            raise DataError(f"{chosen} has type {in_type}, not TendonCommand or JointState")
        if out_type != "geometry_msgs/msg/PointStamped":
            raise DataError(f"{output_topic} has type {out_type}, not geometry_msgs/PointStamped")
        in_stamps, in_rows, out_stamps, out_rows = [], [], [], []
        names, mode = None, None
        connections = [c for c in reader.connections if c.topic in (chosen, output_topic)]
        for connection, received, raw in reader.messages(connections=connections):
            msg = _deserialize(reader, raw, connection.msgtype)
            stamp = _stamp_ns(msg, received)
            if connection.topic == output_topic:
                out_stamps.append(stamp)
                out_rows.append([msg.point.x, msg.point.y, msg.point.z])
                continue
            if in_type.endswith("TendonCommand"):
                values, these_names, this_mode = list(msg.values), list(msg.names), int(msg.mode)
            else:
                values, these_names, this_mode = list(msg.effort), list(msg.name), TENSION
            if mode is None:
                mode, names = this_mode, these_names
            if this_mode != mode:
                raise DataError(f"{chosen}: the actuation mode changes within the bag ({mode} then {this_mode})")
            if in_rows and len(values) != len(in_rows[0]):
                raise DataError(f"{chosen}: messages with {len(values)} and {len(in_rows[0])} values")
            if names and these_names and these_names != names:
                try:
                    values = in_arm_order(values, these_names, names, finite=False).tolist()
                except CommandError as error:
                    raise DataError(f"{chosen}: tendon names change within the bag ({error})") from None
            if not np.all(np.isfinite(values)):
                continue  # a command with NaN was refused by the arm: it did not act
            in_stamps.append(stamp)
            in_rows.append(values)
    finally:
        reader.close()
    if len(out_rows) < 3 or not in_rows:
        raise DataError(f"{path}: too few messages ({len(in_rows)} on {chosen}, {len(out_rows)} on {output_topic})")
    t_in, u_in = _dedupe(in_stamps, in_rows)
    t_out, y_out = _dedupe(out_stamps, out_rows)
    if arm_length is None or not arm_length > 0:
        raise DataError(f"{path}: a bag does not say the arm length L; give it (--config ARM or --arm-length)")
    n_inputs = u_in.shape[1]
    names = names if names and len(names) == n_inputs else [f"u{k + 1}" for k in range(n_inputs)]
    meta = {
        "actuation_mode": "tension" if mode == TENSION else "servo_position",
        "input_names": names,
        "output_names": ["x", "y", "z"],
        "arm_length": arm_length,
        "source": f"bag {path} ({chosen}, {output_topic})",
    }
    if lockstep:
        return _paired_by_stamp(path, t_in, u_in, t_out, y_out, meta, dt)
    step_ns = int(round(dt * 1e9)) if dt else int(np.median(np.diff(t_out)))
    if step_ns <= 0:
        raise DataError(f"{path}: cannot infer the sample time from {output_topic}")
    start = max(t_out[0], t_in[0])
    grid = np.arange(start, t_out[-1] + step_ns // 2, step_ns, dtype=np.int64)
    # outputs: nearest within half a sample
    idx = np.clip(np.searchsorted(t_out, grid), 1, len(t_out) - 1)
    left_closer = (grid - t_out[idx - 1]) <= (t_out[idx] - grid)
    nearest = np.where(left_closer, idx - 1, idx)
    ok = np.abs(t_out[nearest] - grid) <= step_ns // 2
    y = y_out[nearest].copy()
    missing = np.flatnonzero(~ok)
    if len(missing):
        runs = np.split(missing, np.flatnonzero(np.diff(missing) > 1) + 1)
        longest = max(runs, key=len)
        if len(longest) > max_gap:
            where = (grid[longest[0]] - grid[0]) / 1e9
            raise DataError(f"{path}: {len(longest)} missing {output_topic} samples from t = {where:.3f} s "
                            f"(more than max_gap = {max_gap})")
        good = np.flatnonzero(ok)
        for axis in range(3):
            y[~ok, axis] = np.interp(grid[~ok], grid[good], y[good, axis])
    # inputs: zero-order hold of the last command at or before t_k
    last = np.searchsorted(t_in, grid, side="right") - 1
    valid = last >= 0
    if not np.all(valid):
        first = np.argmax(valid)
        grid, y, last = grid[first:], y[first:], last[first:]
    u = u_in[last]
    meta.update(dt=step_ns / 1e9, interpolated_outputs=int(len(missing)))
    return Dataset((grid - grid[0]) / 1e9, u, y, meta)


def _paired_by_stamp(path, t_in, u_in, t_out, y_out, meta, dt: float | None = None) -> Dataset:
    """A lockstep bag: the answer to command k carries its stamp; sample k is (u(k), answer to u(k-1));
    `dt` the sample time [s] (None: the median spacing of the stamps)."""
    answered = np.isin(t_in, t_out)
    if not answered.any():
        raise DataError(f"{path}: no ee_position carries a command's stamp: not a lockstep simulator's bag")
    first, last = int(np.argmax(answered)), len(answered) - 1 - int(np.argmax(answered[::-1]))
    unanswered = np.flatnonzero(~answered[first:last + 1])
    if len(unanswered):
        raise DataError(f"{path}: command {first + unanswered[0]} of {len(t_in)} has no answer in the lockstep bag")
    if last - first < 2:
        raise DataError(f"{path}: too few answered commands ({last - first + 1})")
    answers = y_out[np.searchsorted(t_out, t_in[first:last + 1])]
    t, u, y = t_in[first + 1:last + 1], u_in[first + 1:last + 1], answers[:-1]
    if dt is None:
        dt = float(np.median(np.diff(t))) / 1e9
    elif not (np.isfinite(dt) and dt > 0):
        raise DataError(f"{path}: the sample time must be > 0 s, got {dt}")
    meta.update(dt=float(dt), interpolated_outputs=0, lockstep=True)
    return Dataset(np.arange(len(t)) * dt, u, y, meta)  # one sample per command: on the sample clock


