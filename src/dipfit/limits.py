"""Memory estimates, so that a job too large for the machine is refused before it allocates.

Without them ``--frequencies 1e-6`` asks numpy for 7.45 GiB and fails with a MemoryError
traceback, and a 500,000-sample fit step grows to 7.5 GB before CasADi gives up with
``std::bad_alloc``. Both sizes are known before anything is allocated (the protocol's duration,
the steps' samples), so the job is refused with its estimate, what is available and the fix.

The figures are measured peak resident memory (``resource.getrusage``, ``ru_maxrss``) of one
process, fitted linearly against the number of samples:

- a fit step ([`fit`][dipfit.fitting.api.fit], Ipopt with MUMPS; the 0.60 Hz step of the shipped
  reference subject resampled to 100-6400 Hz): 1666 samples 118 MB above the imports, 3331
  119 MB, 6661 195 MB, 13320 347 MB, 26640 647 MB, 53280 1187 MB, 106561 2352 MB: 22-23 kB
  per sample from 3331 to 106561, the same after 1, 10 and 90 Ipopt iterations (the
  factorisation is allocated once). The process itself (numpy, pandas, CasADi, matplotlib)
  holds about 130 MB. A 500,000-sample step, refused now, had reached 11.3 GB after 10 min of
  building its NLP (the estimate: 12.2 GB).
- a simulation ([`simulate`][dipfit.simulation.simulate] then ``to_dataframe``, 0.5 Hz, 100 Hz):
  0.84 kB per sample between 100,000 and 400,000 samples; the whole ``dipfit simulate``
  command (metrics, tables, figures; ``/usr/bin/time -v``) 287 MB at 200,000 samples and
  680 MB at 800,000, 0.66 kB per sample above a 155 MB process.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "FIT_BYTES_PER_SAMPLE",
    "FIT_MAX_SAMPLES",
    "MEMORY_SHARE",
    "SIMULATION_BYTES_PER_SAMPLE",
    "available_memory",
    "fit_memory",
    "format_bytes",
    "require_fit_memory",
    "require_memory",
    "simulation_memory",
]

#: Peak memory of a fit per sample of the steps in one NLP [bytes]: 22.8 kB measured, rounded up.
FIT_BYTES_PER_SAMPLE = 24_000
#: The rest of a fit [bytes]: the process (130 MB) and the NLP's fixed part (45 MB), rounded up.
FIT_BYTES_FIXED = 200_000_000
#: Most samples one fit NLP is built for, whatever the memory: ten times the paper's longest step
#: (10 periods of 0.1 Hz at 100 Hz, 10,000 samples; all twelve steps together are 43,600). The
#: NLP has a shooting node per sample; at 106,561 samples the first Ipopt iteration took 56 s
#: (a fit takes 50-200), so a longer step is hours of solving, not a frequency step to fit.
FIT_MAX_SAMPLES = 100_000
#: Peak memory of a simulation per sample [bytes]: 0.66-0.84 kB measured, rounded up.
SIMULATION_BYTES_PER_SAMPLE = 1_000
#: The rest of a simulation command [bytes]: the process and its figures (155 MB), rounded up.
SIMULATION_BYTES_FIXED = 200_000_000
#: Share of the available memory one job may plan to take: the estimate is an average of a few
#: runs, the machine runs other things, and swapping would turn a refusal into a hang.
MEMORY_SHARE = 0.5
#: Assumed available memory where the system does not say [bytes].
FALLBACK_MEMORY = 8_000_000_000


def fit_memory(samples: int) -> float:
    """Estimated peak memory [bytes] of fitting steps of ``samples`` samples in total in one NLP.

    Parameters
    ----------
    samples
        Total number of samples of the steps fitted together (one step for a per-step fit).

    Returns
    -------
    float
        Bytes.
    """
    return FIT_BYTES_FIXED + FIT_BYTES_PER_SAMPLE * float(samples)


def simulation_memory(samples: float) -> float:
    """Estimated peak memory [bytes] of simulating ``samples`` samples and writing them out.

    Parameters
    ----------
    samples
        Number of samples of the simulation.

    Returns
    -------
    float
        Bytes.
    """
    return SIMULATION_BYTES_FIXED + SIMULATION_BYTES_PER_SAMPLE * float(samples)


def available_memory() -> float:
    """Memory [bytes] this process may still take: the system's ``MemAvailable``, lowered to the
    room left under a cgroup (container) limit when there is one; ``FALLBACK_MEMORY`` where
    neither can be read.

    Returns
    -------
    float
        Bytes.
    """
    candidates = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                candidates.append(float(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            limit = Path(limit_file).read_text().strip()
            if limit != "max" and float(limit) < 2**60:
                candidates.append(float(limit) - float(Path(usage_file).read_text().strip()))
        except (OSError, ValueError):
            continue
    if not candidates:
        try:
            candidates.append(float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")))
        except (ValueError, OSError, AttributeError):
            pass
    return max(min(candidates), 0.0) if candidates else float(FALLBACK_MEMORY)


def format_bytes(n: float) -> str:
    """``n`` bytes as "1.2 GB", "350 MB", "8 TB".

    Parameters
    ----------
    n : float
        A size [bytes].

    Returns
    -------
    str
        Three significant digits and the largest of TB, GB and MB (powers of 1000) not above
        ``n``, else kB ("0.5 kB" for 500 bytes).
    """
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 1e3:.3g} kB"


def require_memory(estimate: float, what: str, fix: str, error: type[Exception]) -> None:
    """Refuse a job whose estimated memory exceeds ``MEMORY_SHARE`` of what is available.

    Parameters
    ----------
    estimate
        Estimated peak memory [bytes] ([`fit_memory`][dipfit.limits.fit_memory],
        [`simulation_memory`][dipfit.limits.simulation_memory]).
    what
        The job, for the message ("the 0.60 Hz step of trial.csv (500000 samples)").
    fix
        What the user can do instead, for the message.
    error
        The exception class raised (a [`DipfitError`][dipfit.errors.DipfitError] subclass).

    Raises
    ------
    DipfitError
        ``error``, when ``estimate`` is above ``MEMORY_SHARE`` of
        [`available_memory`][dipfit.limits.available_memory] or is not a number.
    """
    available = available_memory()
    if not estimate <= MEMORY_SHARE * available:  # also refuses an infinite or NaN estimate
        raise error(f"{what} would need about {format_bytes(estimate)} of memory, more than half of the "
                    f"{format_bytes(available)} available; {fix}")


def require_fit_memory(steps, source: str, *, joint: bool = False, rate: float | None = None) -> None:
    """Refuse fit steps too large for this machine before any NLP is built.

    Parameters
    ----------
    steps
        The [`Step`][dipfit.records.Step] objects to fit (``time`` and ``frequency`` are used).
    source
        Where they come from, for the message (a trial's path).
    joint
        True when all steps go into one NLP (``--shared``): their samples add up.
    rate
        The trial's sampling rate [Hz], for the fix in the message.

    Raises
    ------
    FitError
        If the steps (their sum with ``joint``, else the largest) have more than
        ``FIT_MAX_SAMPLES`` samples, or their estimated memory is above ``MEMORY_SHARE`` of
        what is available.
    """
    from dipfit.errors import FitError

    if not steps:
        return
    if rate and rate > 100:
        resample = f"resample the trial to 50-100 Hz (it is sampled at {rate:g} Hz; Trial.resampled)"
    else:
        resample = "resample the trial to 50 Hz, the fit's lowest rate (Trial.resampled)"
    total = sum(step.time.size for step in steps) if joint else max(step.time.size for step in steps)
    if total > FIT_MAX_SAMPLES:
        what = (f"the {len(steps)} steps of {source} fitted together have" if joint else
                f"the {max(steps, key=lambda s: s.time.size).frequency:g} Hz step of {source} has")
        raise FitError(f"{what} {total} samples, more than the {FIT_MAX_SAMPLES} a fit is built for (ten times the "
                       f"paper's longest step; it would need about {format_bytes(fit_memory(total))} and hours of "
                       f"solving); {resample}, or cut the step to fewer periods")
    if joint:
        require_memory(fit_memory(total), f"fitting the {len(steps)} steps of {source} in one NLP ({total} samples)",
                       f"fit them one by one (without --shared), fewer of them (--steps), or {resample}", FitError)
        return
    big = max(steps, key=lambda step: step.time.size)
    require_memory(fit_memory(big.time.size),
                   f"fitting the {big.frequency:g} Hz step of {source} ({big.time.size} samples)",
                   f"{resample}, or cut the step to fewer periods", FitError)
