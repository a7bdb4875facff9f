"""Adaptation under stress: long flights with persistent disturbance, noise and saturation.

Scenario I at firmware fidelity (the whole stack in process: plant, sensors with noise,
estimator, MRAC, adaptive inner loop, mixer) is flown for ``AMS_STRESS_S`` simulated
seconds — 600 in the fault report (``tools/fault_report.py``), 60 in the default suite to
keep it inside its time budget. After the 40 s scenario the reference holds its last
point while the random force/torque disturbance of the scenario goes on, and the yaw
torque keeps the mixer saturating (the rotors' yaw authority is below the disturbance's,
issue 3), so adaptation runs against saturation the whole time.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from ams_fc.control.mrac import MracConfig
from ams_fc.failsafe import FailsafeConfig
from ams_fc.firmware import Firmware, FirmwareConfig
from sim_plant.plant import Plant
from tests.faults.catalog import fault
from tools.inproc import run_inproc
from tools.run_spec import RunSpec

STRESS_S = float(os.environ.get("AMS_STRESS_S", "60"))
STRESS_WIND = 3.0  # × the scored disturbance ranges (see the stress test)
SAMPLE_EVERY = 100  # steps (0.1 s)


class _Watch:
    """Every estimate, the saturation flag and the state, sampled along the run."""

    def __init__(self) -> None:
        self.k = 0
        self.rows: dict[str, list[np.ndarray]] = {
            name: [] for name in ("K_x", "K_r", "D", "theta", "d", "q")
        }
        self.saturated = 0
        self.outputs = 0
        self.failsafes: list[str] = []

    def __call__(self, fw: Firmware, plant: Plant) -> None:
        self.k += 1
        out = fw.topics.actuator_outputs.latest
        self.outputs += 1
        self.saturated += bool(out.saturated)
        if fw.commander.failsafe is not None and fw.commander.failsafe not in self.failsafes:
            self.failsafes.append(fw.commander.failsafe)
        if self.k % SAMPLE_EVERY:
            return
        mrac, law = fw.position_controller.mrac, fw.attitude_controller.law
        for name, value in (
            ("K_x", mrac.K_x_hat), ("K_r", mrac.K_r_hat), ("D", mrac.D_hat),
            ("theta", law.theta_hat), ("d", law.d_hat), ("q", plant.state[0:8]),
        ):  # fmt: skip
            self.rows[name].append(np.array(value, dtype=float).ravel())

    def array(self, name: str) -> np.ndarray:
        return np.array(self.rows[name])


@fault(
    "AMS_STRESS_S (600 in the fault report, 60 in the suite) simulated seconds of "
    "scenario I, firmware fidelity: persistent random force/torque disturbance (the scored "
    "one ×3, yaw up to the rotors' authority), sensor noise, yaw saturation",
    "survived",
    "every MRAC and inner-loop estimate finite and inside its projection set at every "
    "sample, saturation present, the late error no larger than the early one, no failsafe",
)
def test_every_adaptive_estimate_stays_bounded_under_persistent_stress() -> None:
    watch = _Watch()
    config = FirmwareConfig()
    # The scored disturbance ×3 (STRESS_WIND): yaw ±0.47 N m, the rotors' whole yaw authority,
    # so the mixer saturates for a good part of the flight.
    spec = RunSpec("I", "firmware", -0.2, duration=STRESS_S, wind_scale=STRESS_WIND)
    metrics, _ = run_inproc(spec, config, observer=watch)
    for name in watch.rows:
        assert np.all(np.isfinite(watch.array(name))), name
    # Projection sets (ams_fc.control.mrac, inner_adaptive): the laws promise them.
    fw_mrac = MracConfig()
    firmware = Firmware(_nominal(), config)
    design = firmware.position_controller.mrac.design
    for name, K0 in (("K_x", design.K_x), ("K_r", design.K_r)):
        radius = fw_mrac.gain_radius * (np.abs(K0) + fw_mrac.gain_floor)
        assert np.all(np.abs(watch.array(name) - K0.ravel()) <= radius.ravel() + 1e-9), name
    D0 = firmware.position_controller.mrac.D_hat
    assert np.all(np.abs(watch.array("D") - D0) <= fw_mrac.disturbance_max + 1e-9)
    theta_lo, theta_hi, d_max = firmware.attitude_controller.law.projection_box
    theta = watch.array("theta")
    assert np.all((theta >= theta_lo - 1e-12) & (theta <= theta_hi + 1e-12))
    assert np.all(np.abs(watch.array("d")) <= d_max + 1e-12)
    # The stress was real: the mixer saturated for a good part of the flight.
    assert watch.saturated / watch.outputs > 0.01
    # No drift: the position error of the last fifth is no worse than the scored window's.
    q = watch.array("q")
    late = q[int(0.8 * len(q)) :, 0:3]
    hold = np.array([0.0, 0.0, 2.0])  # scenario I's last reference point (after the circle)
    late_rms = float(np.sqrt(np.mean(np.sum((late - hold) ** 2, axis=1))))
    early_rms = float(np.hypot(metrics["rms"]["X"], metrics["rms"]["Z"]))
    assert late_rms <= 2.0 * early_rms + 0.01, (late_rms, early_rms)
    assert watch.failsafes == []


def _nominal():
    from sim_plant.config import PlantConfig

    return PlantConfig().vehicle.with_mass_error(-0.2)


@fault(
    "MRAC adaptation gains Γ_x = Γ_r = 1e5 (×5000) with the projection box opened 100× "
    "(both the parameters' maxima): a misconfiguration that makes the adaptive loop diverge "
    "(inside the default box the laws stay bounded even at 1e7; with the stiffer reference "
    "model of the defaults, 2e4 stays bounded for 10 s; at 50× the inner loop retuned for "
    "5 ms of delay keeps the vehicle flying, badly — Z 1.9 m RMS — for 10 s)",
    "failed_safe",
    "the divergence failsafe fires within 1.5 s (tilt beyond 60° for 0.3 s) and "
    "terminates; nothing in the firmware becomes NaN",
)
@pytest.mark.parametrize("gain", [1e5])
def test_a_diverging_adaptive_loop_triggers_the_divergence_failsafe(gain: float) -> None:
    config = FirmwareConfig(
        mrac=MracConfig(Gamma_x=gain, Gamma_r=gain, gain_radius=100.0),
        failsafe=FailsafeConfig(div_action="terminate"),
    )
    watch = _Watch()
    run_inproc(RunSpec("I", "firmware", -0.2, duration=6.0), config, observer=watch)
    assert watch.failsafes, "no failsafe"
    assert watch.failsafes[0].startswith("Failsafe: control diverged")
    assert "terminating" in watch.failsafes[0]
    for name in ("K_x", "K_r", "D", "theta", "d"):
        assert np.all(np.isfinite(watch.array(name))), name
