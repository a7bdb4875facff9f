"""The payload pick-up as the outer loop sees it: the mass estimate over a run, its error
after the pick-up, and its figure (issue 15, point 5).

The MRAC law holds no mass parameter; its disturbance estimate D̂ carries the weight
(ams_fc/gcs/adaptation.py), so the mass it flies with is ``M_EST = D̂_z / g``. At hover D̂
learns m g − d_z: the vertical disturbance force's mean enters the estimate too (in
`pickup` the force range −1…2 N has a mean of +0.5 N, 0.05 kg of apparent mass), which the
response reports beside the error so the two are not mixed up.

Samples come from the firmware in process (every outer-loop step) or, over MAVLink, from
the FC's telemetry log (the ``M_EST`` NAMED_VALUE_FLOAT stream at ``SYS_ADP_EST`` Hz).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only
import matplotlib.pyplot as plt
import numpy as np

from sim_plant.plant import disturbance_of

if TYPE_CHECKING:
    from sim_plant.config import PlantConfig
    from tools.scenario import Scenario

__all__ = [
    "MassTrace",
    "payload_response",
    "pickup_adaptation",
    "trace_from_tlog",
    "write_mass_figure",
]

SETTLE_S = 5.0  # the error is read this long after the pick-up


@dataclass
class MassTrace:
    """``t`` (n,) s of simulated time; ``mass`` (n,) kg, the estimate at those times."""

    t: np.ndarray
    mass: np.ndarray

    @classmethod
    def empty(cls) -> MassTrace:
        return cls(np.zeros(0), np.zeros(0))

    def at(self, t: float) -> float:
        """The latest estimate at or before ``t`` (s); NaN before the first sample."""
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        return float(self.mass[i]) if i >= 0 else float("nan")


def payload_response(
    trace: MassTrace,
    true_before: float,
    payload: float,
    t_pick: float,
    mean_force_z: float,
    g: float = 9.81,
) -> dict[str, float | None]:
    """The estimate's answer to a payload of ``payload`` kg taken at ``t_pick`` s, for
    ``metrics.json``: the true masses, the estimate just before the pick-up and
    ``SETTLE_S`` after it, and that error — in kg and as a share of the payload.
    ``mean_force_z`` (N): the mean vertical disturbance force over those 5 s, whose −F/g
    the estimate also holds (module docstring). None where the run ended before the time
    read."""
    after = t_pick + SETTLE_S
    est_before, est_after = trace.at(t_pick - 1e-6), trace.at(after)
    have_after = len(trace.t) > 0 and trace.t[-1] >= after
    true_after = true_before + payload
    error = est_after - true_after if have_after else None
    return {
        "pick_up_s": t_pick,
        "true_before_kg": true_before,
        "true_after_kg": true_after,
        "estimate_before_kg": est_before if np.isfinite(est_before) else None,
        "estimate_5s_after_kg": est_after if have_after else None,
        "error_5s_after_kg": error,
        "error_5s_after_of_payload": None if error is None else error / payload,
        "disturbance_share_kg": -mean_force_z / g,
    }


def pickup_adaptation(trace: MassTrace, scenario: Scenario, config: PlantConfig) -> dict | None:
    """``metrics.json``'s ``adaptation`` for a scenario that takes a payload (None for the
    others, or without estimates: the baseline holds none). ``config``: the plant's, whose
    vehicle is the truth before the pick-up and whose disturbance the run flew."""
    if not scenario.payload_mass or not len(trace.t):
        return None
    t_pick = scenario.payload_time
    disturbance = disturbance_of(config)
    steps = round((t_pick + SETTLE_S) / config.sim.dt)
    forces = np.array([disturbance.step()[0][2] for _ in range(steps)])
    window = forces[round(t_pick / config.sim.dt) :]
    v = config.vehicle
    return payload_response(
        trace, v.total_mass, scenario.payload_mass, t_pick, float(window.mean()), v.g
    )


def trace_from_tlog(path: Path, name: str = "M_EST") -> MassTrace:
    """The ``name`` NAMED_VALUE_FLOAT samples of a telemetry log, on the vehicle's clock
    (``time_boot_ms``, which in lockstep is the simulated time)."""
    from pymavlink import mavutil  # the codec the FC writes with

    t, m = [], []
    log = mavutil.mavlink_connection(str(path), dialect="common")
    try:
        while (msg := log.recv_match(type="NAMED_VALUE_FLOAT")) is not None:
            label = msg.name.decode() if isinstance(msg.name, bytes) else msg.name
            if label.rstrip("\x00") == name:
                t.append(msg.time_boot_ms * 1e-3)
                m.append(msg.value)
    finally:
        log.close()
    return MassTrace(np.array(t), np.array(m))


def write_mass_figure(trace: MassTrace, response: dict, path: Path, title: str) -> Path:
    """The estimate against the true mass, the pick-up and the 5 s mark shown."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    t_pick = float(response["pick_up_s"])
    t_end = float(trace.t[-1]) if len(trace.t) else t_pick + SETTLE_S
    true_t = [0.0, t_pick, t_pick, t_end]
    true_m = [response["true_before_kg"]] * 2 + [response["true_after_kg"]] * 2
    ax.plot(true_t, true_m, "k--", lw=1.0, label="true total mass")
    ax.plot(trace.t, trace.mass, "r-", lw=1.0, label="M_EST = D̂_z / g")
    ax.axvline(t_pick + SETTLE_S, color="0.6", lw=0.8, ls=":", label=f"pick-up + {SETTLE_S:g} s")
    error = response["error_5s_after_kg"]
    if error is not None:
        ax.set_title(f"{title}: error {SETTLE_S:g} s after the pick-up {1000 * error:+.0f} g")
    else:
        ax.set_title(title)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("mass [kg]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
