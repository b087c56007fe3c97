"""Timing helper shared by the benchmark scripts."""

from __future__ import annotations

import statistics
import time
from typing import Callable


def wall(call: Callable) -> float:
    """Wall-clock time [s] of one call."""
    start = time.perf_counter()
    call()
    return time.perf_counter() - start


def median_walls_interleaved(calls: dict[str, Callable], repeats: int) -> dict[str, float]:
    """The median wall time [s] of each call over ``repeats`` rounds in which the calls take
    turns (so that each sees the same machine load; see :func:`best_interleaved`)."""
    times: dict[str, list] = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            times[name].append(wall(call))
    return {name: statistics.median(values) for name, values in times.items()}


def best_interleaved(calls: dict[str, Callable], repeats: int) -> dict:
    """The fastest of ``repeats`` results of each call, by its ``wall_time``.

    The calls take turns (round-robin), so that every one sees the same machine load: on a
    shared machine single runs vary by up to 2x, and only ratios between numbers of the same
    round are meaningful.
    """
    best: dict = {}
    for _ in range(repeats):
        for name, call in calls.items():
            result = call()
            if name not in best or result.wall_time < best[name].wall_time:
                best[name] = result
    return best


def best_of(repeats: int, call: Callable):
    """The fastest of ``repeats`` results of one call, by its ``wall_time``."""
    return best_interleaved({"call": call}, repeats)["call"]


def median_wall(call: Callable, repeats: int) -> tuple[float, object]:
    """Median wall-clock time [s] of ``repeats`` calls of ``call`` (timed from outside, so that
    everything the caller waits for counts), and the last call's result."""
    import statistics
    import time

    walls = []
    result = None
    for _ in range(repeats):
        start = time.perf_counter()
        result = call()
        walls.append(time.perf_counter() - start)
    return statistics.median(walls), result


def cold_start_seconds(code: str, env: dict | None = None) -> dict:
    """Run ``code`` in a fresh Python with an empty numba cache and return what it prints.

    ``code`` must print one JSON object (its own timings); the subprocess gets
    ``NUMBA_CACHE_DIR`` set to a new empty folder, so every ``cache=True`` kernel it calls is
    compiled from nothing, as on a user's first run.
    """
    import json
    import os
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as cache:
        full_env = dict(os.environ, NUMBA_CACHE_DIR=cache, **(env or {}))
        out = subprocess.run([sys.executable, "-c", code], env=full_env, check=True,
                             capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])
