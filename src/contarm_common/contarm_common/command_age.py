"""How old a command is when it arrives, and whether it is too old to execute (no rclpy).

A TendonCommand's stamp is when it is meant to take effect (DESIGN.md, "Stamps";
zero: on arrival). After a network outage a reliable transport delivers what
was queued in a burst: commands hundreds of milliseconds old that a physical
arm must not execute. The arm nodes drop a command whose age exceeds their
`max_command_age`, judged one of two ways:

- `stamp`: age = arrival time - stamp, both on the wall clock. Sender and arm on
  two machines need synchronised clocks (chrony or NTP; a few ms of offset is
  fine against a 0.1 s limit). A stamp in the future is not late.
- `arrival`: no synchronised clocks needed. The smallest (arrival - stamp) seen
  over the recent window is taken as the link's offset (clock offset plus the
  fastest delivery), and age = (arrival - stamp) - that offset: the delay beyond
  the best the link has shown. It catches commands held back by an outage; it
  cannot see a constant delay.

A command with a zero stamp has no age: it is taken on arrival.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

JUDGEMENTS = ("stamp", "arrival")


@dataclass
class AgeVerdict:
    age: float | None       # [s]; None: the command carries no stamp
    stale: bool


class CommandAgeGate:
    def __init__(self, max_age: float, judged_by: str = "stamp", window: int = 500) -> None:
        """`max_age` [s], 0 = never drop; `judged_by`: 'stamp' or 'arrival'; `window`: commands
        over which the arrival offset is the minimum (forgets a sender's clock step after that many)."""
        if not max_age >= 0:
            raise ValueError("max_command_age must be >= 0")
        if judged_by not in JUDGEMENTS:
            raise ValueError(f"command age is judged by one of {JUDGEMENTS}, not {judged_by!r}")
        self.max_age, self.judged_by = float(max_age), judged_by
        self._offsets: deque[float] = deque(maxlen=window)
        self.dropped = 0

    def judge(self, stamp_s: float, arrival_s: float) -> AgeVerdict:
        """`stamp_s`: the command's stamp [s] (0: none); `arrival_s`: when it arrived [s], same clock."""
        if stamp_s == 0.0:
            return AgeVerdict(None, False)
        lateness = arrival_s - stamp_s
        if self.judged_by == "stamp":
            age = max(0.0, lateness)
        else:
            self._offsets.append(lateness)
            age = lateness - min(self._offsets)
        stale = self.max_age > 0 and age > self.max_age
        self.dropped += int(stale)
        return AgeVerdict(age, stale)

    def explain(self, verdict: AgeVerdict) -> str:
        """The one line an arm node logs and puts in its COMMAND_STALE event."""
        return (f"dropped a tendon_command {verdict.age * 1000:.0f} ms old (max_command_age "
                f"{self.max_age * 1000:.0f} ms, judged by {self.judged_by})")


class CommandSchedule:
    """Commands applied at the arm's first sample instant at or after their stamp (DESIGN.md, "Stamps").

    `add(stamp, value)` files an accepted command (stamp [s] on the arm's clock; 0: on arrival);
    `due(now)` at a sample instant returns the command to act from it: of those stamped at or before
    `now`, the latest stamp (the later arrival on a tie), or None when nothing new is due. Commands
    stamped in the future wait; at most `capacity` do (a sender streaming far-future stamps is refused)."""

    def __init__(self, capacity: int = 1000) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self._pending: list[tuple[float, int, object]] = []
        self._arrivals = 0

    def __len__(self) -> int:
        return len(self._pending)

    def add(self, stamp: float, value) -> None:
        if len(self._pending) >= self.capacity:
            raise OverflowError(f"{self.capacity} commands already wait for their stamps")
        self._arrivals += 1
        self._pending.append((float(stamp) if stamp else float("-inf"), self._arrivals, value))

    def due(self, now: float):
        ready = [entry for entry in self._pending if entry[0] <= now]
        if not ready:
            return None
        self._pending = [entry for entry in self._pending if entry[0] > now]
        return max(ready, key=lambda entry: (entry[0], entry[1]))[2]


class SampleInstants(NamedTuple):
    """What a timer-driven arm does on one timer callback (sample_instants)."""
    simulated: list[int]   # [ns] the schedule's instants to advance the arm through, in order
    unpublished: int       # how many of the first of them are advanced through without being published
    lost: int              # instants of the schedule neither simulated nor published (a clock step)


def sample_instants(previous_ns: int | None, nominal_ns: int, period_ns: int, max_published: int = 5,
                    max_simulated: int = 100) -> SampleInstants:
    """The sample instants [ns] a timer-driven arm advances through on one timer callback.

    `nominal_ns`: the latest instant of the timer's own schedule at or before the callback (rcl keeps a
    timer's phase and, after a late callback, skips the periods it missed); `previous_ns`: the last
    instant simulated (None: none yet). The instants are those of the schedule after `previous_ns` up to
    `nominal_ns`, each its own sample (a late callback on a loaded machine changes neither which command
    a sample reflects nor its stamp). A physical arm does not stop while its node is held up: more than
    `max_published` behind, all are simulated but only the last `max_published` published (the others'
    measurements lost, as a sensor's over an outage; publishing them would flood consumers with stale
    samples); more than `max_simulated` behind, or off the schedule (a clock step, the schedule went
    back), the arm cannot have been followed: only the latest, the rest lost (counted)."""
    if period_ns <= 0 or max_published < 1 or max_simulated < max_published:
        raise ValueError("period_ns must be > 0 and 1 <= max_published <= max_simulated")
    if previous_ns is None:
        return SampleInstants([int(nominal_ns)], 0, 0)
    behind = round((nominal_ns - previous_ns) / period_ns)
    if behind <= 0:
        return SampleInstants([], 0, 0)   # no new instant on the schedule (a callback early, or twice for one)
    if behind > max_simulated or abs(nominal_ns - previous_ns - behind * period_ns) > period_ns // 4:
        return SampleInstants([int(nominal_ns)], 0, max(0, behind - 1))
    return SampleInstants([int(previous_ns + i * period_ns) for i in range(1, behind + 1)],
                          max(0, behind - max_published), 0)
