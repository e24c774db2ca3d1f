"""Locks of the planning core's callers."""

from __future__ import annotations

import threading


class FifoLock:
    """A lock granted in the order it was asked for. threading.Lock lets the thread that releases it take it
    straight back, so a request waited behind the whole warm-up although the warm-up releases it between
    profiles; here the request is next."""

    def __init__(self) -> None:
        self._turn = threading.Condition()
        self._tickets = 0  # handed out
        self._serving = 0  # the ticket that holds the lock
        self._abandoned: set[int] = set()  # tickets whose waiter left (an exception while waiting)

    def __enter__(self) -> FifoLock:
        with self._turn:
            ticket = self._tickets
            self._tickets += 1
            try:
                self._turn.wait_for(lambda: self._serving == ticket)
            except BaseException:
                self._abandoned.add(ticket)
                self._pass_on()
                raise
        return self

    def __exit__(self, *exc: object) -> None:
        with self._turn:
            self._serving += 1
            self._pass_on()

    def _pass_on(self) -> None:
        """Skip the tickets nobody waits for any more and wake the waiters (the condition is held)."""
        while self._serving in self._abandoned:
            self._abandoned.discard(self._serving)
            self._serving += 1
        self._turn.notify_all()
