"""``python -m tools.precompile``: fill numba's cache before anything else needs it.

Every kernel of the tree is ``@njit(cache=True)``: the first process to call one compiles
it (about 90 s of CPU for the whole tree on the 2-core VM, the inner loop's law and the
regressor the largest part) and every later process loads the machine code. On a fresh
clone, several processes started at once — the test suite's workers, and the ``ams-fc``
and ``ams-plant`` each of their tests starts — would each compile the same kernels,
side by side. Run first, this compiles each once: short in-process flights that reach
every kernel a run calls (both controllers, both fidelities, the payload change, the
scoring), and one call of each function of the public dynamics API (``sim_plant.dynamics``:
its Coriolis matrix differentiates the mass matrix by complex step, a kernel signature of
its own). Its parts run side by side, one process each (``--part`` runs one in this
process): on two cores the whole tree compiles in ≈ 50 s of wall time.

The test suite runs it from ``tests/conftest.py`` before its workers start; a user may
run it after installing. It only ever saves time: a kernel it did not reach still
compiles where it is first called. Exit status 1 if a part failed, with its last line.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import time

from numba.core.event import install_timer

from ams_common.cli import CliParser

__all__ = ["PARTS", "main", "precompile"]

#: part → the short runs (scenario, fidelity, controller) whose kernels it compiles. The
#: firmware's kernels are the bulk; the second part takes the plant's with the rest.
PARTS: dict[str, tuple[tuple[str, str, str], ...]] = {
    "firmware": (("I", "firmware", "adaptive"),),
    "rest": (("pickup", "firmware", "baseline"), ("I", "paper", "adaptive")),
}
_SCORED_S = 0.2  # of the scoring window, so the scoring's kernels run too


def precompile(parts: tuple[str, ...] = tuple(PARTS)) -> float:
    """Fly the short runs of ``parts`` in this process; returns the seconds compiling."""
    from tools.inproc import run_inproc  # the runner imports the whole stack
    from tools.run_spec import RunSpec
    from tools.scenario import load_scenario

    spent: list[float] = []
    with install_timer("numba:compile", spent.append):
        if "rest" in parts:
            _call_the_dynamics_api()
        for part in parts:
            for scenario, fidelity, controller in PARTS[part]:
                duration = load_scenario(scenario).score_start + _SCORED_S
                spec = RunSpec(
                    scenario, fidelity=fidelity, controller=controller, duration=duration
                )
                with contextlib.redirect_stdout(sys.stderr):
                    run_inproc(spec)
    return sum(spent)


def _call_the_dynamics_api() -> None:
    import numpy as np

    from sim_plant import dynamics

    q, qd = np.full(8, 0.1), np.full(8, 0.2)
    dynamics.forward_dynamics(q, qd, np.zeros(8))
    dynamics.mass_matrix(q)
    dynamics.bias(q, qd)
    dynamics.gravity_vector(q)
    dynamics.coriolis_matrix(q, qd)
    dynamics.mass_matrix_derivatives(q)
    dynamics.total_energy(q, qd)
    dynamics.end_effector_position(q)
    dynamics.body_moment_to_tau(q, np.zeros(3))


def _in_parallel(parts: tuple[str, ...]) -> list[str]:
    """Run each part in a process of its own, all at once; returns the failures' reasons."""
    procs = {
        part: subprocess.Popen(
            [sys.executable, "-m", "tools.precompile", "--part", part],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for part in parts
    }
    failed = []
    for part, proc in procs.items():
        _, err = proc.communicate()
        if proc.returncode != 0:
            last = err.strip().splitlines()[-1] if err.strip() else f"exit {proc.returncode}"
            failed.append(f"{part}: {last}")
    return failed


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m tools.precompile", description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=sorted(PARTS), help="run one part in this process")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    if args.part is not None:
        compiled = precompile((args.part,))
        print(f"precompile {args.part}: {compiled:.1f} s compiling")
        return 0
    failed = _in_parallel(tuple(PARTS))
    outcome = "; ".join(failed) if failed else "ok"
    print(f"precompile: {time.perf_counter() - start:.1f} s ({outcome})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
