"""A chain choice (``gcs.mission.chain_choice.choose_chain_steps``) run step by step, its work tallied."""

from __future__ import annotations

from typing import Any, Generator

from gcs.planning.chain import SearchWork


def run_tallied(steps: Generator[Any, None, Any], work: SearchWork) -> tuple[Any, list[int]]:
    """Run ``steps`` to the end: (its result, ``work.evaluations`` after each step)."""
    tally = []
    while True:
        try:
            next(steps)
            tally.append(work.evaluations)
        except StopIteration as done:
            return done.value, tally
