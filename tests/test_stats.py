"""What an agent reports it received and spent: the counts and CPU time in its Stats."""

from __future__ import annotations

from bite.agent.telemetry import CpuShares


class Clock:
    """A CPU clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_cpu_is_shared_evenly_among_the_missions_running_meanwhile() -> None:
    """Alone a mission takes all the process's CPU; beside another, half of what is spent while both run."""
    clock = Clock()
    cpu = CpuShares(clock)
    clock.now = 5.0  # spent before any mission: nobody's
    cpu.start("a")
    clock.now = 7.0
    cpu.start("b")
    clock.now = 9.0
    assert cpu.read("a") == 3.0 and cpu.read("b") == 1.0
    assert cpu.stop("a") == 3.0
    clock.now = 10.0
    assert cpu.stop("b") == 2.0
    assert cpu.read("a") == 0.0  # ended: it takes no more
    clock.now = 12.0
    cpu.start("c")
    assert cpu.read("c") == 0.0  # what was spent when nothing ran is nobody's
