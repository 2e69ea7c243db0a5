"""The benchmark's seeded racks (``bench/task_planner.py``), for tests that pin its instances."""

from __future__ import annotations

import functools
import importlib.util
import pathlib
import sys
from types import ModuleType

from tube_common.problem import Problem

_BENCH = pathlib.Path(__file__).resolve().parents[2] / "bench" / "task_planner.py"


@functools.cache
def _bench() -> ModuleType:
    """``bench/task_planner.py`` as a module, loaded once, without touching ``sys.path``."""
    spec = importlib.util.spec_from_file_location("bench_task_planner", _BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def single_racks(n_tubes: int, count: int = 12, seed: int = 3) -> list[Problem]:
    """The first ``count`` one-rack instances of ``n_tubes`` the benchmark draws with ``seed``."""
    return _bench().single_racks(n_tubes, count, seed)


def with_buffer(problem: Problem) -> Problem:
    """``problem`` with the benchmark's empty 5x10 buffer rack beside it."""
    return _bench().with_buffer(problem)
