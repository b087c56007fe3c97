"""Timing helper shared by the benchmark scripts."""

from __future__ import annotations

from typing import Callable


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
