"""The idle-core reading behind the ONNX backend's thread plan: this process's own start-up work is not load, and a
fresh process never sleeps for its reading."""

from __future__ import annotations

import os

import pytest

from mcm_ldm_core import cpu_load


class FakeClock:
    """/proc/stat, the monotonic clock, the process's CPU time and sleep, driven by the test (2 cores, 100 Hz)."""

    def __init__(self) -> None:
        self.wall_s, self.own_cpu_s, self.idle_ticks, self.busy_ticks = 1000.0, 5.0, 0, 0
        self.slept_s = 0.0

    def ticks(self) -> tuple[int, ...]:
        return (self.busy_ticks, 0, 0, self.idle_ticks, 0, 0, 0, 0)

    def advance(self, seconds: float, *, idle_cores: float, own_cores: float = 0.0) -> None:
        """``seconds`` pass with ``idle_cores`` of the 2 idle, ``own_cores`` of the busy ones this process's."""
        ticks = round(seconds * 100 * 2)
        idle = round(ticks * idle_cores / 2)
        self.wall_s += seconds
        self.idle_ticks += idle
        self.busy_ticks += ticks - idle
        self.own_cpu_s += seconds * own_cores

    def sleep(self, seconds: float) -> None:
        self.slept_s += seconds
        self.advance(seconds, idle_cores=self.idle_while_sleeping)

    idle_while_sleeping = 2.0


@pytest.fixture()
def clock(monkeypatch) -> FakeClock:
    fake = FakeClock()
    monkeypatch.setattr(cpu_load, "_cpu_ticks", fake.ticks)
    monkeypatch.setattr(cpu_load.time, "monotonic", lambda: fake.wall_s)
    monkeypatch.setattr(cpu_load.time, "process_time", lambda: fake.own_cpu_s)
    monkeypatch.setattr(cpu_load.time, "sleep", fake.sleep)
    monkeypatch.setattr(cpu_load.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(cpu_load.os, "sysconf", lambda name: 100)
    monkeypatch.setattr(cpu_load, "_IMPORT_READING", cpu_load._read())
    return fake


def test_own_start_up_work_counts_as_idle_and_nothing_sleeps(clock: FakeClock) -> None:
    clock.advance(0.4, idle_cores=1.0, own_cores=1.0)  # the imports kept one core busy; nothing else ran
    assert cpu_load.idle_cores() == pytest.approx(2.0)
    assert clock.slept_s == 0.0


def test_other_processes_load_is_seen(clock: FakeClock) -> None:
    clock.advance(0.4, idle_cores=0.0, own_cores=1.0)  # our imports on one core, another process on the other
    assert cpu_load.idle_cores() == pytest.approx(1.0)


def test_a_short_interval_is_topped_up_to_the_sample_time(clock: FakeClock) -> None:
    clock.advance(0.03, idle_cores=2.0)
    cpu_load.idle_cores()
    assert clock.slept_s == pytest.approx(cpu_load.SAMPLE_S - 0.03)


def test_a_stale_reading_is_replaced_and_own_threads_count_as_load(clock: FakeClock) -> None:
    clock.advance(60.0, idle_cores=2.0)  # a long-lived process (Blender): the import-time reading says nothing now
    clock.idle_while_sleeping = 0.5  # during the fresh sample, 1.5 cores are busy (Blender's own threads among them)
    assert cpu_load.idle_cores() == pytest.approx(0.5)
    assert clock.slept_s == pytest.approx(cpu_load.SAMPLE_S)


def test_the_real_reading_is_a_share_of_this_machine() -> None:
    assert 0.0 <= cpu_load.idle_cores() <= (os.cpu_count() or 1)
