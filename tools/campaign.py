"""`ams-campaign`: Monte Carlo campaigns of a scenario, in parallel, resumable.

    ams-campaign SCENARIO --runs N [--workers K] [--engine local|dask] [--scheduler ADDR]
                 [--out DIR] [--mass-error-range A,B] [--wind-range A,B]
                 [--param NAME=LO,HI …] [--fidelity paper|firmware] [--duration S]
                 [--seed S0] [--controller adaptive|baseline]

Run i of a campaign flies the scenario in process with inputs drawn from a generator seeded
by (S0, i) alone: the plant's seed, the mass error δ, the wind level (a factor on the
scenario's disturbance ranges, 0 = none) and each ``--param`` (a firmware parameter, e.g.
``NAC_K_D_3``, uniform in [LO, HI]; integer parameters uniform over the integers). So a run
is reproducible on its own, whatever ran before it or where, and two scenarios flown with
the same S0 see the same inputs (paired comparisons).

DIR holds ``campaign.json`` (the inputs' definition), ``runs.jsonl`` (one line per finished
run, flushed and fsynced as it finishes) and, once all N are done, ``summary.json``,
``summary.md``, ``summary.csv`` (p50/p95/max of every RMS and max cell) and
``plots/``. Run the same command again after an interruption and it continues: the runs
recorded are kept, the others flown — none lost, none repeated. A larger ``--runs`` extends
a finished campaign.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ams_common.cli import CliParser
from ams_common.vehicle import VehicleParams
from ams_fc.firmware import Firmware, FirmwareConfig
from tools.campaign_engines import ENGINES, RunTask, run_dask, run_local
from tools.campaign_report import write_report
from tools.interrupts import sigterm_as_interrupt
from tools.run_spec import RunSpec
from tools.scenario import load_scenario, scenario_names

__all__ = ["CampaignConfig", "ParamRange", "RunStore", "main", "run_campaign", "tasks"]

_SEED_SPACE = 2**31  # plant seeds are drawn from [0, 2^31)


@dataclass(frozen=True)
class ParamRange:
    name: str
    low: float
    high: float
    integer: bool = False  # int, bool and enum parameters take integer values


@dataclass(frozen=True)
class CampaignConfig:
    """What defines a campaign's runs (the number of runs and where they execute do not)."""

    scenario: str
    seed: int = 0
    fidelity: str = "firmware"
    controller: str = "adaptive"
    duration: float | None = None
    mass_error_range: tuple[float, float] = (-0.2, 0.2)  # the paper's 20 % uncertainty
    wind_range: tuple[float, float] = (1.0, 1.0)  # the scenario's disturbance as written
    params: tuple[ParamRange, ...] = ()
    # True: run k flies plant seed `seed + k` (a sweep of seeds S0, S0 + 1, …) instead of
    # a seed drawn from (seed, k); the other draws are unchanged.
    seed_sweep: bool = False

    def to_json(self) -> dict:
        return json.loads(json.dumps(asdict(self)))  # tuples as lists, as read back

    def task(self, index: int) -> RunTask:
        """Run ``index``: a pure function of the configuration and the index."""
        rng = np.random.default_rng([self.seed, index])
        drawn = int(rng.integers(_SEED_SPACE))  # drawn either way: the other draws stay put
        sample: dict = {
            "seed": self.seed + index if self.seed_sweep else drawn,
            "mass_error": float(rng.uniform(*self.mass_error_range)),
            "wind_scale": float(rng.uniform(*self.wind_range)),
        }
        values = {
            p.name: int(rng.integers(p.low, p.high + 1))
            if p.integer
            else rng.uniform(p.low, p.high)
            for p in self.params
        }
        sample["params"] = {k: float(v) if isinstance(v, float) else v for k, v in values.items()}
        spec = RunSpec(
            self.scenario, self.fidelity, sample["mass_error"], sample["seed"], self.controller,
            self.duration, sample["wind_scale"], tuple(sample["params"].items()),
        )  # fmt: skip
        return RunTask(index, spec, sample)


def tasks(config: CampaignConfig, indices: list[int]) -> list[RunTask]:
    return [config.task(i) for i in indices]


class RunStore:
    """``DIR/runs.jsonl``: one finished run a line, appended and synced one at a time."""

    def __init__(self, out: Path, config: CampaignConfig) -> None:
        out.mkdir(parents=True, exist_ok=True)
        self.path = out / "runs.jsonl"
        definition = out / "campaign.json"
        if definition.exists():
            stored = json.loads(definition.read_text(encoding="utf-8"))
            if stored != config.to_json():
                raise ValueError(
                    f"{out} holds another campaign ({definition}): use another --out, or the "
                    "same scenario, seed, fidelity, controller, duration and ranges"
                )
        else:  # written whole or not at all: a kill here must not leave half a definition
            partial = definition.with_suffix(".json.partial")
            partial.write_text(json.dumps(config.to_json(), indent=2), encoding="utf-8")
            os.replace(partial, definition)
        self.records = self._load()

    def _load(self) -> dict[int, dict]:
        """The runs recorded; a line cut short by a kill mid-write is dropped from the file
        (that run is flown again), so that appends start on a fresh line."""
        records: dict[int, dict] = {}
        if not self.path.exists():
            return records
        data = self.path.read_bytes()
        good = data.rfind(b"\n") + 1  # everything up to the last complete line
        for line in data[:good].splitlines():
            record = json.loads(line)
            records[record["index"]] = record
        if good != len(data):
            with open(self.path, "r+b") as f:
                f.truncate(good)
        return records

    def add(self, record: dict) -> None:
        if record["index"] in self.records:  # cannot happen: each index is handed out once
            raise RuntimeError(f"run {record['index']} recorded twice")
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(record) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.records[record["index"]] = record


def run_campaign(
    config: CampaignConfig,
    runs: int,
    out: Path,
    workers: int = 1,
    engine: str = "local",
    scheduler: str | None = None,
    progress: bool = False,
) -> RunStore:
    """Fly the runs of ``0..runs-1`` not yet in ``out``; returns the store (all recorded)."""
    store = RunStore(out, config)
    todo = [i for i in range(runs) if i not in store.records]
    bar = tqdm(total=runs, initial=runs - len(todo), disable=not progress, unit="run")

    def record(result: dict) -> None:
        store.add(result)
        bar.update(1)

    with bar:
        if todo and engine == "local":
            run_local(tasks(config, todo), workers, record)
        elif todo:
            run_dask(tasks(config, todo), workers, record, scheduler)
    return store


def _pair(text: str, flag: str) -> tuple[float, float]:
    try:
        low, high = (float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{flag}: expected LOW,HIGH, got {text!r}") from None
    if not (np.isfinite(low) and np.isfinite(high) and low <= high):
        raise ValueError(f"{flag}: need finite LOW <= HIGH, got {text!r}")
    return low, high


def _param_range(text: str, firmware: Firmware) -> ParamRange:
    name, sep, bounds = text.partition("=")
    if not sep:
        raise ValueError(f"--param: expected NAME=LOW,HIGH, got {text!r}")
    low, high = _pair(bounds, f"--param {name}")
    if name not in firmware.params.specs:
        raise ValueError(f"--param: unknown parameter {name!r}")
    integer = firmware.params.specs[name].kind != "float"
    for value in (low, high):  # the firmware's own validation, on both ends of the range
        firmware.params.set(name, value)
    firmware.params.reset()
    return ParamRange(name, low, high, integer)


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = CliParser(prog="ams-campaign", description=__doc__.splitlines()[0])
    p.add_argument("scenario", help=f"scenario name ({', '.join(scenario_names())}) or a TOML")
    p.add_argument("--runs", type=int, required=True, help="runs in the campaign")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel runs")
    p.add_argument("--engine", choices=ENGINES, default="local")
    p.add_argument("--scheduler", help="Dask scheduler address (default: a LocalCluster)")
    p.add_argument("--out", default="campaign", help="campaign directory (default ./campaign)")
    p.add_argument("--mass-error-range", default="-0.2,0.2", help="δ uniform in [A, B]")
    p.add_argument("--wind-range", default="1,1", help="disturbance level uniform in [A, B]")
    p.add_argument("--param", action="append", default=[], help="NAME=LOW,HIGH (repeatable)")
    p.add_argument("--fidelity", choices=["paper", "firmware"], default="firmware")
    p.add_argument("--controller", choices=["adaptive", "baseline"], default="adaptive")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed S0")
    p.add_argument(
        "--seed-sweep", action="store_true",
        help="run k flies plant seed S0 + k (e.g. seeds 0-4: --seed 0 --runs 5 --seed-sweep)",
    )  # fmt: skip
    p.add_argument("--no-figures", action="store_true")
    a = p.parse_args(argv)
    try:
        load_scenario(a.scenario)
        if a.runs < 1 or a.workers < 1:
            raise ValueError("--runs and --workers: must be at least 1")
        if a.scheduler and a.engine != "dask":
            raise ValueError("--scheduler: only with --engine dask")
        if a.seed < 0:
            raise ValueError("--seed: must be non-negative")
        if a.duration is not None and not 0.0 < a.duration <= 3600.0:
            raise ValueError("--duration: must be in (0, 3600] s")
        mass = _pair(a.mass_error_range, "--mass-error-range")
        if not -0.9 <= mass[0] <= mass[1] <= 2.0:
            raise ValueError("--mass-error-range: must lie in [-0.9, 2]")
        wind = _pair(a.wind_range, "--wind-range")
        if wind[0] < 0.0:
            raise ValueError("--wind-range: must be non-negative")
        params = ()
        if a.param:  # each range checked by the firmware's own parameter validation
            firmware = Firmware(VehicleParams(), FirmwareConfig())
            params = tuple(_param_range(text, firmware) for text in a.param)
    except ValueError as err:
        p.error(str(err))
    a.config = CampaignConfig(
        a.scenario, a.seed, a.fidelity, a.controller, a.duration, mass, wind, params,
        a.seed_sweep,
    )  # fmt: skip
    return a


def main(argv: list[str] | None = None) -> int:
    a = _parse(argv)
    out = Path(a.out)
    try:
        with sigterm_as_interrupt():  # SIGTERM stops a campaign as Ctrl-C does: workers first
            store = run_campaign(
                a.config, a.runs, out, a.workers, a.engine, a.scheduler, sys.stderr.isatty()
            )
    except KeyboardInterrupt:
        done = len(RunStore(out, a.config).records)
        print(f"ams-campaign: interrupted with {done} runs recorded in {out}; the same "
              "command continues it", file=sys.stderr)  # fmt: skip
        return 130
    except (RuntimeError, ValueError) as err:
        print(f"ams-campaign: {err}", file=sys.stderr)
        return 1
    records = [store.records[i] for i in range(a.runs)]
    summary = write_report(records, load_scenario(a.scenario), out, figures=not a.no_figures)
    print(summary)
    failed = sum("error" in r for r in records)
    return 1 if failed == len(records) else 0


if __name__ == "__main__":
    raise SystemExit(main())
