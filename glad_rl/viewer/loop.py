"""The real-time loop between a :class:`~glad_rl.viewer.session.PlaySession` and a viewer.

Viewers run their widgets on threads of their own (Viser's server, MuJoCo's window); they never touch the
session. They queue requests (:meth:`Controls.request`), which the loop applies between steps on its own
thread, and the loop hands them a :class:`~glad_rl.viewer.session.Frame` to draw.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Protocol

from glad_rl.viewer.session import Frame, PlaySession

__all__ = ["Controls", "LoopStatus", "Viewer", "run_loop"]

#: At most this many policy steps between two frames; a slower machine runs slower than asked.
MAX_STEPS_PER_FRAME = 8


@dataclasses.dataclass
class LoopStatus:
    """How the loop runs: ``paused``; ``speed`` asked (1 = real time) and ``achieved`` over the last second
    (None before a second has run); ``message``: the last request's refusal, or ''."""

    paused: bool
    speed: float
    achieved: float | None
    message: str


class Viewer(Protocol):
    """What the loop needs of a viewer."""

    def show(self, frame: Frame, status: LoopStatus) -> None: ...
    def is_open(self) -> bool: ...
    def close(self) -> None: ...


class Controls:
    """The loop's settings and the queue of requests viewers fill from their own threads.

    Args:
        speed: simulated seconds per wall-clock second (1 = real time).
        paused: start paused.
    """

    def __init__(self, speed: float = 1.0, paused: bool = False):
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.speed, self.paused = float(speed), paused
        self.single_steps = 0  # steps to run while paused
        self.pause_at_touchdown = False
        self.stop = threading.Event()  # set from any thread to end the loop
        self.message = ""
        self._requests: queue.SimpleQueue[Callable[[PlaySession], object]] = queue.SimpleQueue()

    def request(self, action: Callable[[PlaySession], object]) -> None:
        """Run ``action(session)`` on the loop's thread before its next step; a ValueError it raises is shown
        as the status message (a bad request refused, the loop going on)."""
        self._requests.put(action)

    def apply(self, session: PlaySession) -> bool:
        """Run the queued requests; whether there were any."""
        ran = False
        while True:
            try:
                action = self._requests.get_nowait()
            except queue.Empty:
                return ran
            ran = True
            try:
                action(session)
                self.message = ""
            except ValueError as err:
                self.message = str(err)


def run_loop(session: PlaySession, viewer: Viewer, controls: Controls, max_steps: int | None = None,
             frame_rate: float = 30.0, clock: Callable[[], float] = time.monotonic,
             sleep: Callable[[float], None] = time.sleep) -> int:
    """Step ``session`` at ``controls.speed`` times real time and show it in ``viewer`` at up to
    ``frame_rate`` frames per second, until the viewer closes, ``controls.stop`` is set or ``max_steps``
    policy steps have run (None: no limit). Returns the steps run."""
    dt = session.env.dt
    start = session.step_count
    next_step = last_show = began = clock()
    recent: deque[float] = deque()  # clock times of the steps of the last second
    fresh = True
    while viewer.is_open() and not controls.stop.is_set():
        fresh |= controls.apply(session)
        now = clock()
        steps = 0
        budget = MAX_STEPS_PER_FRAME if max_steps is None else min(MAX_STEPS_PER_FRAME,
                                                                   max_steps - (session.step_count - start))
        while (not controls.paused or controls.single_steps) and now >= next_step and steps < budget:
            session.step()
            steps, fresh = steps + 1, True
            recent.append(now)
            next_step += dt / controls.speed
            if controls.single_steps:
                controls.single_steps -= 1
            if controls.pause_at_touchdown and session.touchdown:
                controls.paused, controls.single_steps = True, 0
        if controls.paused or now - next_step > 0.25:  # paused, or too far behind to catch up: from now on
            next_step = max(next_step, now)
        while recent and recent[0] < now - 1.0:
            recent.popleft()
        if fresh and now - last_show >= 1.0 / frame_rate:
            achieved = len(recent) * dt if now - began >= 1.0 and not controls.paused else None
            status = LoopStatus(controls.paused, controls.speed, achieved, controls.message)
            viewer.show(session.frame(), status)
            last_show, fresh = now, False
        if max_steps is not None and session.step_count - start >= max_steps:
            break
        sleep(max(0.0, min(next_step - clock(), 1.0 / (2 * frame_rate))))
    return session.step_count - start
