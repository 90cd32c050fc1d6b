"""CommandSchedule: a command acts from the first sample instant at or after its stamp (DESIGN.md, "Stamps")."""
from __future__ import annotations

import pytest
from contarm_common.command_age import CommandSchedule


def test_a_command_waits_for_its_stamp_and_the_latest_due_one_wins():
    schedule = CommandSchedule()
    schedule.add(10.05, "future")
    schedule.add(10.00, "now")
    assert schedule.due(9.99) is None                      # nothing stamped at or before 9.99
    assert schedule.due(10.00) == "now" and len(schedule) == 1
    assert schedule.due(10.03) is None                     # the future one still waits
    schedule.add(10.04, "sooner")
    assert schedule.due(10.06) == "future" and len(schedule) == 0   # both due: the later stamp acts


def test_an_unstamped_command_acts_at_the_next_instant_and_ties_go_to_the_later_arrival():
    schedule = CommandSchedule()
    schedule.add(0.0, "unstamped")
    assert schedule.due(-1e9) == "unstamped"
    schedule.add(5.0, "first")
    schedule.add(5.0, "second")
    assert schedule.due(5.0) == "second"


def test_the_schedule_is_bounded():
    schedule = CommandSchedule(capacity=2)
    schedule.add(100.0, 1)
    schedule.add(101.0, 2)
    with pytest.raises(OverflowError, match="2 commands already wait"):
        schedule.add(102.0, 3)
    with pytest.raises(ValueError):
        CommandSchedule(capacity=0)


def test_sample_instants_follow_the_timers_schedule_and_catch_up_what_a_late_callback_missed():
    from contarm_common.command_age import sample_instants

    period = 30_000_000
    assert sample_instants(None, 5 * period, period) == ([5 * period], 0, 0)          # the first: as it is
    assert sample_instants(5 * period, 6 * period, period) == ([6 * period], 0, 0)    # on time, or late within
    # a callback late by more than a period: rcl skipped it; both instants simulated, each its own sample
    assert sample_instants(6 * period, 8 * period, period) == ([7 * period, 8 * period], 0, 0)
    assert sample_instants(8 * period, 8 * period, period) == ([], 0, 0)              # nothing new on the schedule
    # far behind: the arm moved on all the while, so every instant is simulated; only the last
    # max_published are published
    far = sample_instants(8 * period, 20 * period, period, max_published=5)
    assert far.simulated == [k * period for k in range(9, 21)] and far.unpublished == 7 and far.lost == 0
    # beyond max_simulated, or a clock step off the schedule: only the latest, the rest counted as lost
    assert sample_instants(8 * period, 20 * period, period, max_published=2, max_simulated=10) == (
        [20 * period], 0, 11)
    assert sample_instants(20 * period, 21 * period + period // 2, period) == ([21 * period + period // 2], 0, 1)
    with pytest.raises(ValueError):
        sample_instants(None, 0, 0)
    with pytest.raises(ValueError):
        sample_instants(None, 0, period, max_published=5, max_simulated=4)
