"""contarm_common.realtime: a child process asks for SCHED_FIFO; what it got is read back by util-linux's
`chrt -p` (the kernel's answer, not this module's), both where it is permitted and where it is not."""
import os
import resource
import shutil
import subprocess
import sys

import pytest

from contarm_common.realtime import request_fifo_priority

ASK = ("import sys, time; from contarm_common.realtime import request_fifo_priority; "
       "ok, text = request_fifo_priority({priority}); print(ok, text, flush=True); sys.stdin.read()")


def ask_in_child(priority: int, allowed: bool = True) -> tuple[str, str]:
    """(the child's own line, `chrt -p` of the child while it waits); not `allowed`: the child without
    CAP_SYS_NICE (util-linux's setpriv drops it, for root) and with an RLIMIT_RTPRIO of 0."""
    command = [sys.executable, "-c", ASK.format(priority=priority)]
    if not allowed and os.geteuid() == 0:
        command = ["setpriv", "--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice", *command]
    child = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                             preexec_fn=None if allowed else no_realtime_allowance)
    try:
        line = child.stdout.readline().strip()
        policy = subprocess.run(["chrt", "-p", str(child.pid)], capture_output=True, text=True, check=True).stdout
    finally:
        child.communicate("", timeout=10)
    return line, policy


def no_realtime_allowance():   # in the child before exec
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))


def fifo_permitted() -> bool:
    """Whether this process may use SCHED_FIFO at all (root, CAP_SYS_NICE or an RLIMIT_RTPRIO)."""
    if os.geteuid() == 0:
        return True
    return resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= 1


@pytest.mark.skipif(shutil.which("chrt") is None or shutil.which("setpriv") is None,
                    reason="util-linux's chrt and setpriv are not installed: nothing independent to read the "
                    "child's scheduling with, nor to take its allowance away")
def test_a_permitted_request_runs_the_thread_under_sched_fifo_and_a_refused_one_says_so():
    if fifo_permitted():
        line, policy = ask_in_child(23)
        assert line.startswith("True SCHED_FIFO priority 23"), line
        assert "SCHED_FIFO" in policy and "priority: 23" in policy, policy
    line, policy = ask_in_child(23, allowed=False)
    assert line.startswith("False SCHED_FIFO 23 not permitted"), line
    assert "SCHED_OTHER" in policy, policy
    line, policy = ask_in_child(0)
    assert line.startswith("False normal scheduling"), line
    assert "SCHED_OTHER" in policy, policy


def test_a_priority_outside_1_to_99_is_refused():
    with pytest.raises(ValueError, match="priority must be in 0..99"):
        request_fifo_priority(100)
    with pytest.raises(ValueError):
        request_fifo_priority(-1)
