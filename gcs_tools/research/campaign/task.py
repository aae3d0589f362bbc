"""What a Dask worker runs for a campaign: a chunk of flights (``flight.fly_row`` each, in order),
each result tagged with the worker's name (for the table, never for the result).

Kept apart from the runner so that a worker imports only the flight (not pyarrow, not the runner's
Parquet and progress code).
"""

from __future__ import annotations

import os
from typing import Any

from gcs_tools.research.campaign.flight import fly_row


def worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return f"pid{os.getpid()}"


def fly_chunk(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The flights of ``rows``, one after the other (each a pure function of its row)."""
    name = worker_name()
    out = []
    for row in rows:
        res = fly_row(row)
        res["worker"] = name
        out.append(res)
    return out
