"""The link-cut grid (tools/link_cut_grid.py): one cut flown through its command, its table line and count,
and its refusals of bad arguments."""

import pytest

from famdq_tools import link_cut_grid as g


def test_one_cut_through_the_command_lands_upright_and_is_counted(capsys):
    """Module-1 cut 0.5 s after lift-off (seed 3): down upright since session 8 (tipped over before it)."""
    code = g.main(["--seeds", "3", "--from", "3.4", "--to", "3.4", "--modules", "module1", "--jobs", "1"])
    out = capsys.readouterr().out.splitlines()
    assert code == 0, out
    assert len(out) == 2 and out[-1] == "1 cuts (hover): 0 tipped over, 1 down upright"
    assert out[0].split()[:4] == ["3", "module1", "3.4", "s"] and "ended done" in out[0]
    assert "touchdown" in out[0] and "link_loss" in out[0]


@pytest.mark.parametrize("argv", [["--seeds", "x"], ["--step", "0"], ["--from", "5", "--to", "4"],
                                  ["--modules", "module3"], ["--jobs", "0"], ["--outage", "-1"]])
def test_bad_arguments_exit_2_and_say_what_is_allowed(argv, capsys):
    assert g.main(argv) == 2
    assert "link_cut_grid: error:" in capsys.readouterr().err


def test_the_grid_is_every_seed_module_and_cut_time(monkeypatch, capsys):
    flown = []
    monkeypatch.setattr(g, "fly_cut", lambda *a: flown.append(a) or {
        "seed": a[0], "module": a[1], "t0_s": a[2], "crashed": a[2] > 4.0, "crash_reason": "x", "final_phase": "done",
        "touchdown": None, "first_failsafe": ""})
    code = g.main(["--seeds", "3,5", "--from", "3.0", "--to", "4.2", "--step", "0.6", "--jobs", "1",
                   "--mission", "circle"])
    assert code == 1                                                  # one tipped over (t0 4.2 > 4.0)
    assert [(s, m, t) for s, m, t, _, _ in flown] == [(s, m, t) for s in (3, 5) for m in ("module1", "module2")
                                                     for t in (3.0, 3.6, 4.2)]
    assert all(mission == "circle" and outage == 4.0 for *_, mission, outage in flown)
    assert capsys.readouterr().out.splitlines()[-1] == "12 cuts (circle): 4 tipped over, 8 down upright"
