"""What the host gave a benchmark: CPU steal (a shared virtual machine's hypervisor running other
guests on our cores) over a stretch of time, from /proc/stat (Linux; None elsewhere).

Under 40 % steal this project's timings doubled (measured on the 2-core CI machine); a benchmark
prints the steal of its run beside its load average so that its figures can be read."""

from __future__ import annotations

import statistics
import time
from pathlib import Path


def median_time(fn, repeats: int, *, warm: bool = False) -> float:
    """Median wall time [s] of ``repeats`` calls of ``fn`` (after one call not timed, if ``warm``)."""
    if warm:
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _ticks() -> tuple[int, int] | None:
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except (OSError, IndexError):
        return None
    values = [int(v) for v in fields]
    steal = values[7] if len(values) > 7 else 0
    return steal, sum(values[:8])


class Steal:
    """``with Steal() as s: ...``; then ``s.percent`` (None where unknown) and ``str(s)``."""

    def __enter__(self) -> Steal:
        self.start, self.percent = _ticks(), None
        return self

    def __exit__(self, *exc) -> None:
        end = _ticks()
        if self.start is not None and end is not None and end[1] > self.start[1]:
            self.percent = 100.0 * (end[0] - self.start[0]) / (end[1] - self.start[1])

    def __str__(self) -> str:
        return "CPU steal unknown" if self.percent is None else f"CPU steal {self.percent:.0f} % of the run"
