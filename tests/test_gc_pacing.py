"""GcPacer (famdq_link/gc_pacing.py): automatic collection off in the loop, CPython's pass run between ticks."""

import gc

import pytest

from famdq_link.gc_pacing import GcPacer


@pytest.fixture
def gc_restored():
    """Whatever a test does to the collector, the next test finds it as this one did."""
    enabled, threshold = gc.isenabled(), gc.get_threshold()
    yield
    gc.unfreeze()
    gc.set_threshold(*threshold)
    (gc.enable if enabled else gc.disable)()


class _Node:
    def __init__(self):
        self.me = self          # a cycle: only the cyclic collector frees it


def test_start_freezes_start_up_objects_and_stops_automatic_collection(gc_restored):
    gc.enable()
    pacer = GcPacer()
    pacer.start()
    try:
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 1000          # the program's modules, classes, functions
        assert pacer.after_tick() == -1              # nothing allocated yet: no pass
    finally:
        pacer.stop()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    pacer.stop()                                     # idempotent
    assert gc.isenabled()


def test_after_tick_collects_cycles_at_cpythons_pace(gc_restored):
    gc.enable()
    gc.set_threshold(100, 3, 3)
    pacer = GcPacer()
    pacer.start()
    try:
        gens = []
        for _ in range(40):                          # 40 "ticks", each leaving 150 unreachable cycles
            for _ in range(150):
                _Node()
            gens.append(pacer.after_tick())
            assert gc.get_count()[0] <= 100          # each pass clears generation 0
        # CPython's choice: gen 1 once its counter is over 3 (each gen 0 pass counts one: the 5th pass), gen 2
        # once gen 2's counter is over 3 as well (each gen 1 pass counts one there: the 5th gen 1 pass, the 25th)
        assert gens[:5] == [0, 0, 0, 0, 1] and gens[5:10] == [0, 0, 0, 0, 1]
        assert gens.index(2) == 24, gens
        assert pacer.collections == [gens.count(0), gens.count(1), gens.count(2)]
        assert pacer.report() == {"gen0": gens.count(0), "gen1": gens.count(1), "gen2": gens.count(2)}
        assert not any(type(o) is _Node for o in gc.get_objects())     # the cycles were freed
    finally:
        pacer.stop()


def test_a_collector_switched_off_before_stays_off(gc_restored):
    gc.disable()
    pacer = GcPacer()
    pacer.start()
    pacer.stop()
    assert not gc.isenabled()


def test_without_start_it_does_nothing(gc_restored):
    gc.enable()
    pacer = GcPacer()
    for _ in range(2000):
        _Node()
    assert pacer.after_tick() == -1 and pacer.collections == [0, 0, 0]
    pacer.stop()
    assert gc.isenabled()
