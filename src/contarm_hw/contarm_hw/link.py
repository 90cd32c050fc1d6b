"""The serial link to the PIC32 bridge (pyserial): transactions with timeouts and bounded retries.

Every status packet goes through our PacketParser: garbage, short packets and wrong
checksums are counted and dropped. An unplugged port raises LinkError from the
transaction that met it; `reconnect()` opens it again. The bus carries one exchange
at a time: a send, or one attempt of a transaction (the request and its reply or
timeout), holds the link's lock, so threads that share a link (roboarm_node's
cycle and its command handler) take turns between attempts, never within one,
in the order they asked (a plain lock let the cycle, releasing and taking it
again between its reads, keep a waiting command off the bus for a whole cycle).
"""
from __future__ import annotations

import termios
import threading
import time
from dataclasses import dataclass

from contarm_hw import protocol as p


class LinkError(RuntimeError):
    """The port is gone or cannot be opened."""


@dataclass
class LinkStats:
    transactions: int = 0
    timeouts: int = 0
    retries: int = 0
    wrong_replies: int = 0
    reconnects: int = 0


class TurnLock:
    """A lock granted in the order it was asked for (a ticket lock): a thread that releases it and asks
    again at once queues behind those already waiting, where a plain lock lets it take the lock back."""

    def __init__(self) -> None:
        self._turns = threading.Condition(threading.Lock())
        self._issued = 0     # tickets handed out
        self._serving = 0    # the ticket that holds the lock

    def __enter__(self) -> "TurnLock":
        with self._turns:
            ticket = self._issued
            self._issued += 1
            while ticket != self._serving:
                self._turns.wait()
        return self

    def __exit__(self, *exc) -> None:
        with self._turns:
            self._serving += 1
            self._turns.notify_all()


class SerialLink:
    def __init__(self, port: str, baud: int = 1_000_000, timeout: float = 0.01, retries: int = 2,
                 serial_factory=None) -> None:
        if timeout <= 0 or retries < 0:
            raise ValueError("timeout must be > 0 and retries >= 0")
        self.port, self.baud, self.timeout, self.retries = port, int(baud), float(timeout), int(retries)
        self._factory = serial_factory
        self.parser = p.PacketParser()
        self.stats = LinkStats()
        self.serial = None
        self._bus = TurnLock()    # one exchange on the wire at a time, in turn
        self.open()

    def open(self) -> None:
        import serial

        factory = self._factory or serial.Serial
        try:
            self.serial = factory(self.port, self.baud, timeout=0, write_timeout=1.0)
        except (serial.SerialException, OSError) as error:
            raise LinkError(f"cannot open {self.port}: {error}") from None
        self.parser.reset()

    def close(self) -> None:
        if self.serial is not None:
            self.serial.close()
            self.serial = None

    def reconnect(self) -> None:
        self.close()
        self.open()
        self.stats.reconnects += 1

    def _io(self, action):
        import serial

        if self.serial is None:
            raise LinkError(f"{self.port} is closed")
        try:
            return action()
        except (serial.SerialException, OSError, termios.error) as error:   # termios: a pty whose other end closed
            self.close()
            raise LinkError(f"{self.port}: {error}") from None

    def send(self, packet: bytes) -> float:
        """Write a packet that has no reply (SYNC_WRITE, broadcast); returns the write time [s]."""
        with self._bus:
            return self._send(packet)

    def _send(self, packet: bytes) -> float:
        started = time.perf_counter()
        self._io(lambda: (self.serial.write(packet), self.serial.flush()))
        return time.perf_counter() - started

    def transact(self, packet: bytes) -> p.Packet | None:
        """Send an instruction to one id and return its status packet, or None after the retries."""
        self.stats.transactions += 1
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
            with self._bus:     # an attempt at a time: another thread's packet may go between two
                reply = self._attempt(packet)
            if reply is not None:
                return reply
        return None

    def _attempt(self, packet: bytes) -> p.Packet | None:
        ident = packet[2]
        self._io(lambda: self.serial.reset_input_buffer())
        self.parser.reset()
        self._send(packet)
        deadline = time.perf_counter() + self.timeout
        while True:
            waiting = self._io(lambda: self.serial.in_waiting)
            if waiting:
                for reply in self.parser.feed(self._io(lambda: self.serial.read(waiting))):
                    if reply.ident == ident:
                        return reply
                    self.stats.wrong_replies += 1
            elif time.perf_counter() > deadline:
                self.stats.timeouts += 1
                return None
            else:
                time.sleep(0.0002)
