"""How many CPU cores other processes leave idle: the input of the ONNX backend's thread plan.

Linux counts every core's busy and idle time in /proc/stat (10 ms ticks). Two readings some time apart give the idle
share of the interval. The first reading is taken when this module is imported, so a fresh process (the command
line) has an interval for free by the time its backend is created and never sleeps for one; this process's own CPU
time in that interval (``time.process_time``: the imports and file reading that came before the backend) counts as
idle, since that work is done before the sampling loop starts. A long-lived process (Blender, a batch worker) whose
import-time reading is stale takes a fresh one and waits `SAMPLE_S`, counting all of its own other threads' work
(Blender's) as load.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

SAMPLE_S = 0.1  # the shortest interval a reading spans (10 ms ticks: 10 ticks per core)
STALE_S = 2.0  # an import-time reading older than this says little about the load now: take a fresh one


@dataclass(frozen=True)
class _Reading:
    wall_s: float  # time.monotonic()
    own_cpu_s: float  # time.process_time(): this process's CPU time, all threads
    cpu_ticks: tuple[int, ...]  # /proc/stat's aggregate (user, nice, system, idle, iowait, irq, softirq, steal)


def _cpu_ticks() -> tuple[int, ...]:
    with open("/proc/stat", encoding="ascii") as stat:
        return tuple(int(value) for value in stat.readline().split()[1:9])


def _read() -> _Reading | None:
    try:
        return _Reading(time.monotonic(), time.process_time(), _cpu_ticks())
    except (OSError, ValueError):  # no /proc (macOS, Windows)
        return None


_IMPORT_READING = _read()


def idle_cores() -> float:
    """How many cores are idle now, not counting this process's own work: from /proc/stat over the interval since
    the import-time reading (at least `SAMPLE_S`, at most `STALE_S` old; otherwise over a fresh `SAMPLE_S`), else
    (no /proc) the core count less the 1-minute load average, else every core."""
    cores = os.cpu_count() or 1
    first, own_work_is_idle = _IMPORT_READING, True
    if first is not None and time.monotonic() - first.wall_s > STALE_S:
        first, own_work_is_idle = _read(), False
    if first is not None:
        waited = time.monotonic() - first.wall_s
        if waited < SAMPLE_S:
            time.sleep(SAMPLE_S - waited)
        second = _read()
        if second is not None and len(second.cpu_ticks) >= 5:
            ticks = [b - a for a, b in zip(first.cpu_ticks, second.cpu_ticks)]
            total = sum(ticks)
            if total > 0:
                own_ticks = (second.own_cpu_s - first.own_cpu_s) * os.sysconf("SC_CLK_TCK") if own_work_is_idle else 0
                idle_ticks = min(total, ticks[3] + ticks[4] + own_ticks)  # idle + iowait (+ our own earlier work)
                return cores * idle_ticks / total
    try:
        return max(0.0, cores - os.getloadavg()[0])
    except (AttributeError, OSError):  # Windows has no load average
        return float(cores)
