"""Shared helpers of the benchmark scripts: the paper's examples and the machine description."""

from __future__ import annotations

import os
import statistics
import sys
import time

# The benchmarks run from a checkout; make ``src/`` importable without installation.
_SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src")
if _SRC not in sys.path:
    sys.path.insert(0, _SRC)

from bhutils.compare import machine_description  # noqa: E402


def paper_examples():
    """name → (Example, kind) for the six problems of the paper (§4.2–§5.3)."""
    from bhutils import examples

    return {
        "Heisenberg (a=1, T=1)": (examples.heisenberg(a=1.0, T=1.0), "kinematic"),
        "vertical disc (kinematic)": (examples.vertical_disc(), "kinematic"),
        "falling disc (kinematic)": (examples.falling_disc(), "kinematic"),
        "vertical disc (dynamic)": (examples.vertical_disc(dynamic=True), "dynamic"),
        "rigid sphere": (examples.rigid_body(inertia=(1, 1, 1)), "dynamic"),
        "asymmetric body (1, 2, 3)": (examples.rigid_body(inertia=(1, 2, 3)), "dynamic"),
    }


def median_time(fn, runs: int = 5, warmup: int = 1):
    """(median seconds, last result) of ``runs`` calls after ``warmup`` untimed calls."""
    result = None
    for _ in range(warmup):
        result = fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def machine() -> str:
    """One Markdown paragraph: cores, CPU model, versions, date."""
    return machine_description()


def write_markdown(path: str | None, text: str) -> None:
    if path:
        with open(path, "w") as fh:
            fh.write(text + "\n")
