"""`emulate`: six AX-12s and the load-cell board on a pseudo-terminal, for roboarm_node.

    emulate --config roboarm                       # prints the port, e.g. /dev/pts/7
    emulate --corrupt 0.1 --drop 0.01 --stalled 3  # fault injection
    emulate --stiffness 2600,2000,2000,2000,2000,2000   # a real spring stiffer than the config's
    emulate --priority 60                          # the bus served under SCHED_FIFO, as a device answers
    roboarm_node --ros-args -p port:=/dev/pts/7

Runs until Ctrl-C or SIGTERM; prints the bus statistics on exit.
"""
from __future__ import annotations

import signal
import sys
import threading

from contarm_common.cli import OneLineParser
from contarm_common.realtime import FIFO_PRIORITY_MAX, request_fifo_priority
from contarm_common.servo import SERVO_HOME_TICKS

from contarm_hw.control_table import LOADCELL_DEFAULT_ID
from contarm_hw.emulator import BusEmulator, Faults, PtyServer


def _ids(text: str) -> set[int]:
    return {int(v) for v in text.split(",") if v.strip()} if text else set()


def parse_args(argv):
    p = OneLineParser(prog="emulate", description="Emulate the RoboArm servo bus on a pseudo-terminal.")
    p.add_argument("--config", default="roboarm", help="arm YAML (tendon-spring model, tension limits)")
    p.add_argument("--ids", default="1,2,3,4,5,6", help="servo ids, comma separated")
    p.add_argument("--loadcell-id", type=int, default=LOADCELL_DEFAULT_ID)
    p.add_argument("--baud", type=int, default=1_000_000, help="line rate whose byte time replies take")
    p.add_argument("--start-position", type=float, default=SERVO_HOME_TICKS, help="servo positions at power-up [ticks]")
    p.add_argument("--drop", type=float, default=0.0, help="probability a reply is lost")
    p.add_argument("--corrupt", type=float, default=0.0, help="probability a reply has a flipped byte")
    p.add_argument("--delay", type=float, default=0.0, help="added reply delay [s]")
    p.add_argument("--silent", default="", help="ids that never answer, comma separated")
    p.add_argument("--boot-time", type=float, default=0.0,
                   help="seconds after start during which no device answers (a bus still powering up)")
    p.add_argument("--stalled", default="", help="servo ids whose horn is blocked (load rises, then overload)")
    p.add_argument("--overload-time", type=float, default=1.0,
                   help="seconds a blocked servo holds its torque limit before the overload error")
    p.add_argument("--stiffness", default="",
                   help="the load cells' tendon spring stiffness per channel [N/m], comma separated "
                        "(default: the config's tendon_stiffness for all)")
    p.add_argument("--overload", default="", help="servo ids reporting overload")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--priority", type=int, default=0,
                   help="SCHED_FIFO priority of the thread that serves the bus (1..99; 0: normal scheduling). A "
                        "device answers after its return delay whatever the host's load; an emulator scheduled "
                        "as any other process answers as late as the machine makes it (a 100 Hz roboarm_node "
                        "cycle took 7.4-8.4 ms median against it on a loaded 2-core machine, 6.1-7.0 at 60)")
    args = p.parse_args(argv)
    for name in ("drop", "corrupt"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            p.error(f"--{name} must be a probability in [0, 1]")
    if not 0 <= args.priority <= FIFO_PRIORITY_MAX:
        p.error(f"--priority must be in 0..{FIFO_PRIORITY_MAX}")
    if args.delay < 0 or args.boot_time < 0 or args.baud <= 0 or args.overload_time <= 0:
        p.error("--delay and --boot-time must be >= 0, --baud and --overload-time > 0")
    try:
        args.stiffness = [float(v) for v in args.stiffness.split(",")] if args.stiffness else None
    except ValueError:
        p.error(f"--stiffness needs numbers separated by commas, got {args.stiffness!r}")
    return args


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in argv:  # `ros2 run` may pass ROS arguments; the emulator is no node
        argv = argv[:argv.index("--ros-args")]
    args = parse_args(argv)
    from contarm_common.arm import ConfigError, load_config

    try:
        config = load_config(args.config)
        ids = sorted(_ids(args.ids))
        faults = Faults(args.drop, args.corrupt, args.delay, _ids(args.silent), _ids(args.stalled),
                        _ids(args.overload), args.seed, args.boot_time)
    except (ConfigError, ValueError) as error:
        print(f"emulate: {error}", file=sys.stderr)
        return 2
    if len(ids) != config.n_tendons:
        print(f"emulate: {len(ids)} servo ids for {config.n_tendons} tendons", file=sys.stderr)
        return 2
    try:
        emulator = BusEmulator(config, ids, args.loadcell_id, faults, args.baud, args.start_position,
                               stiffness=args.stiffness, overload_time=args.overload_time)
    except ValueError as error:
        print(f"emulate: {error}", file=sys.stderr)
        return 2
    if args.priority:
        # the serving thread, started next, inherits it
        realtime, scheduling = request_fifo_priority(args.priority)
        print(f"emulate: {scheduling}", file=sys.stderr, flush=True)
    server = PtyServer(emulator).start()
    print(server.port, flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stop.wait()
    server.close()
    stats = server.emulator.parser.stats
    print(f"emulate: {stats.packets} packets, {stats.bad_checksum} bad checksums, {stats.garbage_bytes} garbage bytes",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
