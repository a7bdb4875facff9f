"""`python -m tools.delay_tolerance`: the stack flown with its commands delayed in a FIFO."""

from __future__ import annotations

import json

import pytest

from tools.delay_tolerance import CELLS, main
from tools.run_spec import RunSpec
from tools.sitl import run_inproc


def test_a_delayed_flight_is_flown_and_compared_with_the_undelayed_one(tmp_path, capsys):
    out = tmp_path / "rows.json"
    # scenario I scores from 5 s: 0.5 s of it, with and without 3 ms on the wire
    assert main(["--delays-ms", "0,3", "--duration", "5.5", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [r["delay_ms"] for r in rows] == [0.0, 3.0]
    assert all(r["outcome"] == "flown" and set(r["rms"]) == set(CELLS) for r in rows)
    assert rows[0]["worst_ratio"] == 1.0
    assert rows[1]["rms"] != rows[0]["rms"]  # the FIFO is in the loop: another flight
    assert rows[1]["worst_ratio"] == max(rows[1]["rms"][c] / rows[0]["rms"][c] for c in CELLS)
    table = capsys.readouterr().out
    assert "| 3 ms | flown |" in table and "worst ratio" in table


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
