"""Cycle statistics: compute time per cycle and per component, wake-up latency, overruns.

Samples go into arrays preallocated for the run (a ring once full), so
recording a cycle allocates nothing. ``live`` fields are plain numbers another
thread may read at any time (progress display); ``summary()`` is for the end.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CycleStatistics", "percentiles_us"]


def percentiles_us(samples_ns: np.ndarray) -> dict[str, float]:
    """``median``, ``p99``, ``p99_9``, ``max`` (and ``mean``) of nanosecond samples, in µs."""
    if samples_ns.size == 0:
        return {"median": 0.0, "p99": 0.0, "p99_9": 0.0, "max": 0.0, "mean": 0.0, "samples": 0}
    us = samples_ns.astype(np.float64) / 1e3
    return {
        "median": float(np.median(us)),
        "p99": float(np.percentile(us, 99)),
        "p99_9": float(np.percentile(us, 99.9)),
        "max": float(us.max()),
        "mean": float(us.mean()),
        "samples": int(us.size),
    }


class CycleStatistics:
    """Per-cycle records of one run."""

    def __init__(self, capacity: int, component_names: list[str]) -> None:
        self.capacity = max(int(capacity), 1)
        self.component_names = list(component_names)
        self.compute_ns = np.zeros(self.capacity, dtype=np.int64)
        self.wakeup_ns = np.zeros(self.capacity, dtype=np.int64)
        self.plant_ns = np.zeros(self.capacity, dtype=np.int64)
        self.component_ns = np.zeros((self.capacity, len(component_names)), dtype=np.int64)
        # live (plain numbers)
        self.cycles = 0
        self.overruns = 0
        self.skipped_cycles = 0
        self.consecutive_overruns = 0
        self.max_consecutive_overruns = 0
        self.last_compute_ns = 0
        self.max_compute_ns = 0
        self.max_wakeup_ns = 0
        self.has_wakeup = False

    def slot(self) -> int:
        """Row for the next cycle (a ring once the run outlasts the capacity)."""
        return self.cycles % self.capacity

    def close_cycle(self, row: int, compute_ns: int, overrun: bool) -> None:
        self.compute_ns[row] = compute_ns
        self.last_compute_ns = compute_ns
        if compute_ns > self.max_compute_ns:
            self.max_compute_ns = compute_ns
        if overrun:
            self.overruns += 1
            self.consecutive_overruns += 1
            if self.consecutive_overruns > self.max_consecutive_overruns:
                self.max_consecutive_overruns = self.consecutive_overruns
        else:
            self.consecutive_overruns = 0
        self.cycles += 1

    def record_wakeup(self, row: int, latency_ns: int) -> None:
        self.wakeup_ns[row] = latency_ns
        self.has_wakeup = True
        if latency_ns > self.max_wakeup_ns:
            self.max_wakeup_ns = latency_ns

    def _filled(self, array: np.ndarray) -> np.ndarray:
        return array[: min(self.cycles, self.capacity)]

    def summary(self) -> dict:
        out = {
            "cycles": self.cycles,
            "compute_us": percentiles_us(self._filled(self.compute_ns)),
            "overruns": self.overruns,
            "max_consecutive_overruns": self.max_consecutive_overruns,
            "skipped_cycles": self.skipped_cycles,
            "plant_us": percentiles_us(self._filled(self.plant_ns)),
            "components_us": {
                name: percentiles_us(self._filled(self.component_ns[:, i]))
                for i, name in enumerate(self.component_names)
            },
        }
        out["wakeup_latency_us"] = (
            percentiles_us(self._filled(self.wakeup_ns)) if self.has_wakeup else None
        )
        return out
