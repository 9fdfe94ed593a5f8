"""Where a solve's time goes: seconds by part, counted by the controller as it solves.

The parts are the distance evaluations (every geodesic solve of the implicit distance, its
Newton iterations and their compiled calls), the linear algebra (factorisations and solves of
the KKT systems, eigenvalue and Cholesky decompositions), the NLP solver (each call of the SQP
or IPOPT) and the rest (the step's time less those: model and derivative evaluations, Python).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

__all__ = ["PARTS", "StepClock"]

PARTS = ("distance", "linalg", "nlp")
"""The timed parts of a solve; ``rest`` is the solve time less their sum."""


class StepClock:
    """Seconds spent in each of :data:`PARTS` since the last :meth:`reset`."""

    __slots__ = PARTS

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        for part in PARTS:
            setattr(self, part, 0.0)

    def timed(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` whose every call's wall time is added to ``part``."""
        if part not in PARTS:
            raise ValueError(f"StepClock: no part {part!r} (one of {', '.join(PARTS)})")
        perf = time.perf_counter

        def call(*args: Any, **kwargs: Any) -> Any:
            t0 = perf()
            try:
                return fn(*args, **kwargs)
            finally:
                setattr(self, part, getattr(self, part) + perf() - t0)

        return call

    def parts(self) -> dict[str, float]:
        """``{part: seconds}`` of the parts counted so far."""
        return {part: getattr(self, part) for part in PARTS}
