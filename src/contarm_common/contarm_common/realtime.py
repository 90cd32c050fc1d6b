"""Real-time scheduling for a control loop's thread (Linux SCHED_FIFO), as ros2_control's
controller_manager asks for its update loop: a fixed-priority thread runs as soon as it wakes,
ahead of every normally scheduled (SCHED_OTHER) process, whatever their nice values, so that a
busy machine delays its cycle by what higher real-time work takes, not by the load.

Allowed for root, for a process with CAP_SYS_NICE, or for a user whose RLIMIT_RTPRIO admits the
priority (`ulimit -r`; e.g. `@realtime - rtprio 99` in /etc/security/limits.conf, the group the
ros2_control docs set up). The kernel's real-time throttling (/proc/sys/kernel/sched_rt_runtime_us,
by default 95 % of each second) keeps a runaway thread from locking the machine up.
"""
from __future__ import annotations

import math
import os

FIFO_PRIORITY_MAX = 99


def request_fifo_priority(priority: int, inherited: bool = True) -> tuple[bool, str]:
    """Run the calling thread under SCHED_FIFO at `priority` (1..99); 0 leaves it as it is. With
    `inherited` the threads it starts from now on run so too; without, they start under normal
    scheduling (SCHED_RESET_ON_FORK, sched(7): e.g. a worker pool a loop's thread starts lazily
    that must not take the CPU from the loop's own process or others). Returns (whether it now runs
    so, a sentence saying what happened)."""
    if not 0 <= int(priority) <= FIFO_PRIORITY_MAX:
        raise ValueError(f"priority must be in 0..{FIFO_PRIORITY_MAX}, got {priority}")
    if priority == 0:
        return False, "normal scheduling (priority 0 asked)"
    if not hasattr(os, "sched_setscheduler"):
        return False, "no SCHED_FIFO on this platform: normal scheduling"
    try:
        # pid 0: the calling thread (Linux schedules threads; the process's other threads keep theirs)
        policy = os.SCHED_FIFO if inherited else os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
        os.sched_setscheduler(0, policy, os.sched_param(int(priority)))
    except PermissionError:
        return False, (f"SCHED_FIFO {priority} not permitted (needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO of at "
                       f"least {priority}: `ulimit -r`, /etc/security/limits.conf): normal scheduling, the cycle "
                       "as late as the machine's load makes it")
    except OSError as error:
        return False, f"SCHED_FIFO {priority} refused ({error}): normal scheduling"
    return True, f"SCHED_FIFO priority {priority}"


def normal_scheduling() -> None:
    """Put the calling thread back under normal scheduling (SCHED_OTHER; always permitted, sched(7)):
    a pool's worker thread that ran a loop under SCHED_FIFO goes back to the pool as it came."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))



class CycleClock:
    """The start instants of a periodic loop on a fixed grid, `first + k * period` [s, one clock's], as
    ros2_control's controller manager sleeps until its next iteration time: a cycle that overruns its
    period moves none of the later ones. (rclpy's timer runs the next callback at once after an overrun
    and keeps the lateness: a 10.5 ms callback on a 10 ms timer came every 11.1 ms, measured; roboarm_node's
    cycle, 8-9 ms against the emulator on a loaded machine, drifted 0.45 ms a cycle, and where the arm acts
    on a stamped command wandered across its cycles within a path.)

    After a cycle, `next_start(now)` gives the instant the next one starts at: its grid instant, which may
    have passed by at most `late_allowed` [s] (then at once: a cycle that ran a little long does not cost
    a period); later than that, the grid instants passed are skipped (counted in `skipped`) and the next
    is the first within `late_allowed` of now or after it."""

    def __init__(self, period: float, first: float, late_allowed: float | None = None) -> None:
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period}")
        late_allowed = 0.25 * period if late_allowed is None else float(late_allowed)
        if not 0 <= late_allowed < period:
            raise ValueError(f"late_allowed must be in [0, period), got {late_allowed}")
        self.period, self.first, self.late_allowed = float(period), float(first), late_allowed
        self.index = 0        # the grid instant of the cycle that runs now (or the first, before any)
        self.skipped = 0      # grid instants no cycle started at (the cycle before overran them)

    def instant(self, index: int) -> float:
        return self.first + index * self.period

    def next_start(self, now: float) -> float:
        """[s] when the next cycle starts, the cycle before having ended at `now`; at or before now: at once."""
        index = self.index + 1
        if now > self.instant(index) + self.late_allowed:
            # the first grid instant no more than late_allowed before now (round up from now - late_allowed)
            later = math.ceil((now - self.late_allowed - self.first) / self.period - 1e-9)
            self.skipped += later - index
            index = later
        self.index = index
        return self.instant(index)


# -- the garbage collector -----------------------------------------------------------------------------
# CPython's cyclic collector stops every thread of the process while it runs (it holds the GIL), and a
# full (oldest-generation) collection visits every container object the process tracks: a node's
# imports and set-up alone are about 58 000 of them (planner_node: rclpy, numpy, scipy, contarm), 16-26
# ms a full collection on the 2-core development machine, more than half the twin's 30 ms sample. Whether
# one falls inside a control loop is what CollectionPauses tells.

import gc
import time


class CollectionPauses:
    """The collector's pauses in this process from construction to close(), timed by gc.callbacks
    (the interpreter calls them just before and after each collection, in the thread it stops):
    counts per generation, the longest pause [s] and its generation, the total [s]."""

    def __init__(self) -> None:
        self.counts = [0, 0, 0]
        self.longest_s, self.longest_generation, self.total_s = 0.0, None, 0.0
        self._started: float | None = None
        gc.callbacks.append(self._callback)

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._started = time.perf_counter()
            return
        if self._started is None:
            return
        pause = time.perf_counter() - self._started
        self._started = None
        generation = int(info.get("generation", 0))
        self.counts[generation] += 1
        self.total_s += pause
        if pause > self.longest_s:
            self.longest_s, self.longest_generation = pause, generation

    def close(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def summary(self) -> str:
        if not any(self.counts):
            return "no garbage collections"
        return (f"garbage collections {self.counts[0]} / {self.counts[1]} / {self.counts[2]} (generation 0 / 1 / 2), "
                f"longest {self.longest_s * 1000:.1f} ms (generation {self.longest_generation}), "
                f"{self.total_s * 1000:.0f} ms in all")
