"""`python -m tools.delay_tolerance`: the stack flown with its commands delayed in a FIFO."""

from __future__ import annotations

import json

import pytest

from tools.delay_tolerance import CELLS, main
from tools.inproc import run_inproc
from tools.run_spec import RunSpec


def test_the_defaults_fly_5_ms_of_loop_delay_within_twice_the_undelayed_cells(tmp_path, capsys):
    """Issue 15's HIL wire — 10 % loss with up to 2 ms of jitter each way, on top of a
    real-time link's own 1–2 ms — is 4–6 ms of loop delay: the default gains fly 5 ms
    within 2× of the undelayed flight on every cell (scenario I, scored from 5 s). The
    gains before this bar diverged at 4 ms (docs/network_faults.md)."""
    out = tmp_path / "rows.json"
    assert main(["--delays-ms", "0,5", "--duration", "6.5", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [r["delay_ms"] for r in rows] == [0.0, 5.0]
    assert all(r["outcome"] == "flown" and set(r["rms"]) == set(CELLS) for r in rows)
    assert rows[0]["worst_ratio"] == 1.0
    assert rows[1]["rms"] != rows[0]["rms"]  # the FIFO is in the loop: another flight
    assert rows[1]["worst_ratio"] == max(rows[1]["rms"][c] / rows[0]["rms"][c] for c in CELLS)
    assert rows[1]["worst_ratio"] <= 2.0, rows[1]
    table = capsys.readouterr().out
    assert "| 5 ms | flown |" in table and "worst ratio" in table


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--delays-ms", "0.5"], "not a whole number of 1000 µs steps"),
        (["--delays-ms", "-1"], "not a whole number"),
        (["--delays-ms", "x"], "comma-separated"),
        (["--set", "NOPE=1", "--delays-ms", "0", "--duration", "0.1"], "unknown parameter"),
        (["--set", "NAC_K_D_0"], "NAME=VALUE"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, says, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("steps", [-1, True, 1.5])
def test_run_inproc_refuses_a_delay_that_is_not_a_whole_number_of_steps(steps):
    with pytest.raises(ValueError, match="command_delay_steps"):
        run_inproc(RunSpec("I", duration=0.1), command_delay_steps=steps)
