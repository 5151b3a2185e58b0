"""The switch between compiled kernels and the plain path."""

from __future__ import annotations

from semloc._optional import OptionalKernels


def test_loads_once_and_switches_off_within_nested_blocks():
    calls = []
    k = OptionalKernels(lambda: calls.append(1) or "kernels")
    assert calls == [] and not k.switched_off  # nothing built until asked
    assert k.get() == "kernels" and k.get() == "kernels" and calls == [1]
    with k.off():
        assert k.switched_off
        with k.off():
            assert k.switched_off
        assert k.switched_off  # the outer block still holds
    assert not k.switched_off


def test_a_missing_extra_is_remembered_as_none():
    calls = []
    k = OptionalKernels(lambda: calls.append(1))
    assert k.get() is None and k.get() is None and calls == [1]
