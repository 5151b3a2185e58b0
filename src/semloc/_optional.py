"""Compiled kernels that an optional extra provides (numba, ``semloc[fast]``), built on
first use, and a switch that sends callers to the plain path within a block (benchmarks
and tests time and compare the two paths in one process)."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any


class OptionalKernels:
    """``load()`` builds the kernels (any object) or returns None when the extra is
    missing; it runs once, on the first :meth:`get`."""

    def __init__(self, load: Callable[[], Any]) -> None:
        self._load = load
        self._made: list[Any] = []
        self._off = 0

    @classmethod
    def of_module(cls, name: str) -> OptionalKernels:
        """Kernels that are a module of compiled functions, ``name`` (absolute, e.g.
        ``"semloc.matching._verify_kernels"``), imported on first use; None when it
        cannot be imported (numba missing). Kernels at module level are what numba's
        disk cache keeps from one process to the next."""

        def load() -> Any:
            try:
                return importlib.import_module(name)
            except ImportError:
                return None

        return cls(load)

    def get(self) -> Any:
        """The kernels, or None without the extra (whether or not switched off)."""
        if not self._made:
            self._made.append(self._load())
        return self._made[0]

    @property
    def switched_off(self) -> bool:
        """Whether an :meth:`off` block is open."""
        return self._off > 0

    @contextmanager
    def off(self) -> Iterator[None]:
        """Within the block, callers that ask :attr:`switched_off` take the plain path
        (process-wide: on every thread, for as long as the block is open)."""
        self._off += 1
        try:
            yield
        finally:
            self._off -= 1
