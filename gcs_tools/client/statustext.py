"""Whole STATUSTEXTs from MAVLink 2 chunks, for every ground tool that reads them.

MAVLink 2 splits a text longer than 50 characters into chunks sharing one ``id`` (!= 0) with
``chunk_seq`` 0, 1, ...; the chunk shorter than 50 characters is the last. ``id`` 0 is a text
of one message.
"""

from __future__ import annotations

STATUSTEXT_LEN = 50


class StatusTextJoiner:
    """Feed chunks with :meth:`add`; it returns the whole text when a text is complete."""

    def __init__(self) -> None:
        self._open: dict[int, dict[int, str]] = {}

    def add(self, text_id: int, chunk_seq: int, text: str) -> str | None:
        text = text.rstrip("\x00")
        if not text_id:
            return text
        parts = self._open.setdefault(text_id, {})
        parts[chunk_seq] = text
        if len(text) >= STATUSTEXT_LEN:
            return None
        del self._open[text_id]
        return "".join(parts[k] for k in sorted(parts))

    def unfinished(self) -> list[tuple[int, str]]:
        """Texts whose last chunk never came, as (id, what arrived)."""
        return [(i, "".join(p[k] for k in sorted(p))) for i, p in self._open.items()]
