"""Wall-clock slots for a lockstep sim flown at most at a given speed (``--max-speed``, design §5.2).

Lockstep numbers do not depend on the wall clock, so pacing a lockstep flight changes only when
its frames leave: a ground station, a Foxglove view or a test sees the flight at a steady pace
and it stays bit for bit the unpaced flight. Pure: the caller passes the time.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class LockstepPace:
    """One frame per ``period_wall_s`` of wall time at most, on average.

    A frame that was late (a slow step) lets the following ones go at once until the schedule is
    met again, so the average pace holds; one more than ``max_lag_s`` late (sim time held on the
    ground, a stall) restarts the schedule instead, so no burst follows a pause."""

    period_wall_s: float
    max_lag_s: float = 0.1
    _due: float | None = None

    def claim(self, now_s: float) -> float:
        """Wall seconds the next frame must still wait from ``now_s``; when ≤ 0 it may go now
        and its slot is taken (the next one is due ``period_wall_s`` later)."""
        if self._due is None or now_s - self._due > self.max_lag_s:
            self._due = now_s
        left = self._due - now_s
        if left <= 0.0:
            self._due += self.period_wall_s
        return left
