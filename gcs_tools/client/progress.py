"""One progress display for the ground tools (``fly``, ``demo``, ``log replay``).

On a terminal one line is redrawn in place; elsewhere (a pipe, a CI log) one line is printed per
*update* — a change of ``key`` (what progressed, not the clock) — never the same step twice.
"""

from __future__ import annotations

from typing import IO

WIDTH = 110


class Progress:
    """A one-line progress bar on a terminal; one line per update otherwise."""

    def __init__(self, out: IO[str], enabled: bool = True) -> None:
        self.out = out
        self.enabled = enabled
        self.tty = hasattr(out, "isatty") and out.isatty()
        self._last = ""
        self._last_key: object = None

    def show(self, frac: float, label: str, key: object = None) -> None:
        """Redraw on a terminal; elsewhere print a line only when ``key`` changes."""
        if not self.enabled:
            return
        frac = min(1.0, max(0.0, frac))
        n = int(round(30 * frac))
        line = f"[{'#' * n}{'-' * (30 - n)}] {100 * frac:5.1f}%  {label}"
        if line == self._last or (not self.tty and key == self._last_key):
            return
        self._last = line
        self._last_key = key
        if self.tty:
            self.out.write("\r" + line.ljust(WIDTH)[:WIDTH])
        else:
            self.out.write(line + "\n")
        self.out.flush()

    def note(self, text: str) -> None:
        """A line of its own (a vehicle message) that the bar does not overwrite."""
        if not self.enabled:
            return
        if self.tty:
            self.out.write("\r" + " " * WIDTH + "\r")
        self.out.write(text + "\n")
        self.out.flush()
        self._last = ""  # redraw the bar below the note, but do not repeat a step elsewhere

    def close(self) -> None:
        if self.enabled and self.tty and self._last:
            self.out.write("\n")
            self.out.flush()


def eta_text(elapsed_s: float, planned_s: float | None) -> str:
    """``ETA 12 s`` from the planned duration (``ETA ?`` without a plan, ``overdue`` past it)."""
    if planned_s is None:
        return "ETA ?"
    left = planned_s - elapsed_s
    return f"ETA {left:.0f} s" if left >= 0 else f"{-left:.0f} s over plan"
