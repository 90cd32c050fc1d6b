"""contarm_common.realtime: a child process asks for SCHED_FIFO; what it got is read back by util-linux's
`chrt -p` (the kernel's answer, not this module's), both where it is permitted and where it is not."""
import resource
import shutil
import subprocess
import sys

import numpy as np
import pytest

from contarm_common.realtime import request_fifo_priority

ASK = ("import sys, time; from contarm_common.realtime import request_fifo_priority; "
       "ok, text = request_fifo_priority({priority}); print(ok, text, flush=True); sys.stdin.read()")


def ask_in_child(priority: int, allowed: bool = True) -> tuple[str, str]:
    """(the child's own line, `chrt -p` of the child while it waits); not `allowed`: the child with an
    RLIMIT_RTPRIO of 0 and, where this process has it, without CAP_SYS_NICE (util-linux's setpriv drops
    it from the bounding set)."""
    command = [sys.executable, "-c", ASK.format(priority=priority)]
    if not allowed and kernel_permits(priority):
        command = [*DROP_SYS_NICE, *command]
    child = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                             preexec_fn=None if allowed else no_realtime_allowance)
    try:
        line = child.stdout.readline().strip()
        policy = subprocess.run(["chrt", "-p", str(child.pid)], capture_output=True, text=True, check=True).stdout
    finally:
        child.communicate("", timeout=10)
    return line, policy


DROP_SYS_NICE = ["setpriv", "--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice"]


def no_realtime_allowance():   # in the child before exec
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))


def kernel_answer(priority: int, prefix=(), preexec=None) -> str:
    """What the kernel tells a child (started with `prefix`, `preexec`) that asks for SCHED_FIFO at
    `priority`: 'permitted', 'refused', or 'not run' (the prefix itself failed)."""
    ask = ("import os\ntry:\n    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(%d))\n    print('permitted')\n"
           "except PermissionError:\n    print('refused')" % priority)
    done = subprocess.run([*prefix, sys.executable, "-c", ask], capture_output=True, text=True, preexec_fn=preexec)
    answer = done.stdout.strip()
    return answer if answer in ("permitted", "refused") else "not run"


def kernel_permits(priority: int) -> bool:
    return kernel_answer(priority) == "permitted"


@pytest.mark.skipif(shutil.which("chrt") is None or shutil.which("setpriv") is None,
                    reason="util-linux's chrt and setpriv are not installed: nothing independent to read the "
                    "child's scheduling with, nor to take its allowance away")
def test_a_permitted_request_runs_the_thread_under_sched_fifo_and_a_refused_one_says_so():
    line, policy = ask_in_child(0)
    assert line.startswith("False normal scheduling"), line
    assert "SCHED_OTHER" in policy, policy
    if kernel_permits(23):
        line, policy = ask_in_child(23)
        assert line.startswith("True SCHED_FIFO priority 23"), line
        assert "SCHED_FIFO" in policy and "priority: 23" in policy, policy
        if kernel_answer(23, DROP_SYS_NICE, no_realtime_allowance) != "refused":
            pytest.skip("setpriv could not take CAP_SYS_NICE away here (no CAP_SETPCAP): no refused request "
                        "to compare with")
    else:
        print("SCHED_FIFO is not permitted here (no root with CAP_SYS_NICE, no RLIMIT_RTPRIO): the refusal only")
    line, policy = ask_in_child(23, allowed=False)
    assert line.startswith("False SCHED_FIFO 23 not permitted"), line
    assert "SCHED_OTHER" in policy, policy


def test_a_priority_outside_1_to_99_is_refused():
    with pytest.raises(ValueError, match="priority must be in 0..99"):
        request_fifo_priority(100)
    with pytest.raises(ValueError):
        request_fifo_priority(-1)


THREADS = ("import os, sys, threading; from contarm_common.realtime import normal_scheduling, request_fifo_priority\n"
           "ok, text = request_fifo_priority(23, inherited={inherited})\n"
           "done = threading.Event()\n"
           "started = threading.Thread(target=done.wait)\n"
           "started.start()\n"
           "print(ok, os.getpid(), started.native_id, flush=True)\n"
           "sys.stdin.readline()\n"
           "normal_scheduling()\n"
           "print('back', flush=True)\n"
           "sys.stdin.readline()\n"
           "done.set()\n")


def chrt(tid: int) -> str:
    return subprocess.run(["chrt", "-p", str(tid)], capture_output=True, text=True, check=True).stdout


@pytest.mark.skipif(shutil.which("chrt") is None, reason="util-linux's chrt is not installed: nothing independent "
                    "to read the threads' scheduling with")
def test_a_thread_started_after_a_request_inherits_it_only_when_asked_and_normal_scheduling_gives_it_back():
    if not kernel_permits(23):
        pytest.skip("SCHED_FIFO is not permitted here (no root with CAP_SYS_NICE, no RLIMIT_RTPRIO): no "
                    "real-time thread to start others from")
    for inherited, child_policy in ((True, "SCHED_FIFO"), (False, "SCHED_OTHER")):
        child = subprocess.Popen([sys.executable, "-c", THREADS.format(inherited=inherited)], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True)
        try:
            ok, pid, tid = child.stdout.readline().split()
            assert ok == "True"
            main = chrt(int(pid))
            assert "SCHED_FIFO" in main and "priority: 23" in main, main
            assert ("SCHED_RESET_ON_FORK" in main) != inherited, main
            assert child_policy in chrt(int(tid)), (inherited, chrt(int(tid)))
            child.stdin.write("\n")
            child.stdin.flush()
            assert child.stdout.readline().strip() == "back"
            assert "SCHED_OTHER" in chrt(int(pid))
        finally:
            child.communicate("\n", timeout=10)


# -- the garbage collector's pauses (CollectionPauses) ---------------------------------------------------
# The reference: the collections this test asks for itself (gc.collect(generation)), each counted once.
import gc  # noqa: E402

from contarm_common.realtime import CollectionPauses  # noqa: E402


def test_collection_pauses_count_each_generation_and_time_the_longest():
    pauses = CollectionPauses()
    try:
        gc.collect(2)
        gc.collect(0)
    finally:
        pauses.close()
    assert pauses.counts[2] >= 1 and pauses.counts[0] >= 1
    assert pauses.longest_s > 0 and pauses.total_s >= pauses.longest_s
    assert pauses.longest_generation in (0, 1, 2)
    assert "generation 0 / 1 / 2" in pauses.summary()
    counts = list(pauses.counts)
    gc.collect(2)                          # closed: no longer counted
    assert pauses.counts == counts


def test_no_collection_says_so():
    gc.disable()                           # no automatic collection between the two lines
    try:
        pauses = CollectionPauses()
        pauses.close()
    finally:
        gc.enable()
    assert pauses.summary() == "no garbage collections"


# -- CycleClock: a loop's start instants on a fixed grid --------------------------------------------------

def test_a_cycle_clock_keeps_its_grid_through_overruns_and_skips_what_it_missed():
    from contarm_common.realtime import CycleClock

    clock = CycleClock(0.010, first=0.0)            # late_allowed: a quarter period, 2.5 ms
    assert clock.next_start(0.004) == pytest.approx(0.010)       # ended early: wait for the grid
    assert clock.next_start(0.0223) == pytest.approx(0.020)      # 2.3 ms past 20 ms: at once, on its instant
    assert clock.skipped == 0
    assert clock.next_start(0.0381) == pytest.approx(0.040)      # 8.1 ms past 30 ms: 30 skipped
    assert clock.skipped == 1
    assert clock.next_start(0.0626) == pytest.approx(0.070)      # 50 and 60 (2.6 ms past) skipped
    assert clock.skipped == 3
    assert clock.index == 7


def test_a_loop_on_a_cycle_clock_starts_every_cycle_on_the_grid_where_a_timer_would_drift():
    """Cycles of 6-13 ms on a 10 ms period (roboarm_node's against the emulator on a loaded machine): every
    start within late_allowed after a grid instant, however many overran; rclpy's timer, which starts the
    next at once after an overrun, drifts by the overruns (its mean period the mean of max(duration, period))."""
    from contarm_common.realtime import CycleClock

    rng = np.random.default_rng(3)
    durations = rng.uniform(0.006, 0.013, 2000)
    clock = CycleClock(0.010, first=1.0)
    start, starts = 1.0, []
    for duration in durations:
        starts.append(start)
        start = max(clock.next_start(start + duration), start + duration)   # never before the cycle ended
    offsets = (np.array(starts) - 1.0) / 0.010
    late = (offsets - np.floor(offsets + 1e-9)) * 0.010
    assert np.all(late <= 0.0025 + 1e-9)
    assert clock.skipped > 0
    assert np.all(np.diff(starts) > 0)
    timer_period = np.mean(np.maximum(durations, 0.010))          # the drifting timer's, for contrast
    assert timer_period > 0.0104


@pytest.mark.parametrize("period, late_allowed", [(0.0, None), (-1.0, None), (0.01, 0.01), (0.01, -0.001)])
def test_a_cycle_clock_refuses_a_period_or_lateness_that_cannot_be(period, late_allowed):
    from contarm_common.realtime import CycleClock

    with pytest.raises(ValueError):
        CycleClock(period, first=0.0, late_allowed=late_allowed)
