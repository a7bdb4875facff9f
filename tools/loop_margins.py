"""The inner loop's stability margins on the rotors, from the firmware's own parameters.

    python -m tools.loop_margins [--delay-ms 3] [--uncompensated]

About hover the adaptive law u = Y'θ̂ − K_D s, s = α̃̇ + Λ α̃, is on each body axis the PD
τ = −[(K_D + Î Λ) s + K_D Λ] α̃ (the Î Λ comes from the Y'θ̂ α̈_r term). The loop it closes
is Î s² through the actuator — the motor lag 1/(1 + τ s), with τ the compensated τ_f
(ams_fc/control/motor_lag.py) or the bare motor's — and the loop's delay T_d (the inner
period's hold and the estimate's age):

    L(s) = [(K_D + Î Λ) s + K_D Λ] / (Î s²) · e^(−T_d s) / (1 + τ s)

The rule the defaults follow (docs/firmware.md): phase margin ≥ 30° and gain margin ≥ 8 dB
with T_d = 3 ms on the compensated actuator. Î is the nominal inertia about the body's axes
with the arm at scenario I's (20°, 30°) (the hanging arm adds ~80 % to roll and pitch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ams_common import rigid_body as rb
from ams_common.cli import CliParser
from ams_common.vehicle import VehicleParams
from ams_fc.firmware import FirmwareConfig

__all__ = ["Margins", "axis_margins", "main"]

AXES = ("roll", "pitch", "yaw")
RULE_PHASE_DEG = 30.0
RULE_GAIN_DB = 8.0
RULE_DELAY_S = 0.003


@dataclass(frozen=True)
class Margins:
    crossover: float  # rad/s
    phase_deg: float
    gain_db: float
    delay_s: float  # extra delay the loop tolerates beyond T_d

    def meets_rule(self) -> bool:
        return self.phase_deg >= RULE_PHASE_DEG and self.gain_db >= RULE_GAIN_DB


def axis_margins(inertia: float, K_D: float, Lambda: float, tau: float, delay: float) -> Margins:
    """Margins of L(s) (module doc), on a dense logarithmic frequency grid."""
    w = np.logspace(0.0, 4.0, 200_000)
    s = 1j * w
    L = ((K_D + inertia * Lambda) * s + K_D * Lambda) / (inertia * s**2)
    L = L * np.exp(-delay * s) / (1.0 + tau * s)
    mag, phase = np.abs(L), np.unwrap(np.angle(L))
    c = int(np.argmin(np.abs(mag - 1.0)))
    g = int(np.argmin(np.abs(phase + np.pi)))
    pm = 180.0 + np.degrees(phase[c])
    return Margins(float(w[c]), float(pm), float(-20.0 * np.log10(mag[g])),
                   float(np.radians(pm) / w[c]))  # fmt: skip


def default_margins(
    vehicle: VehicleParams, config: FirmwareConfig, delay: float, compensated: bool = True
) -> dict[str, Margins]:
    q = np.zeros(8)
    q[6:8] = np.deg2rad([20.0, 30.0])
    inertia = np.diag(rb.mass_matrix(q, rb.pack(vehicle)))[3:6]
    tau = vehicle.rotors.tau_motor
    if compensated and config.motor_lag.enabled:
        tau = min(config.motor_lag.time_constant, tau)
    inner = config.inner
    return {
        name: axis_margins(float(inertia[k]), inner.K_D[k], inner.Lambda[k], tau, delay)
        for k, name in enumerate(AXES)
    }


def main(argv: list[str] | None = None) -> int:
    p = CliParser(prog="python -m tools.loop_margins",
                                description=__doc__.splitlines()[0])  # fmt: skip
    p.add_argument("--delay-ms", type=float, default=RULE_DELAY_S * 1e3)
    p.add_argument("--uncompensated", action="store_true", help="the bare 20 ms motor")
    args = p.parse_args(argv)
    margins = default_margins(VehicleParams(), FirmwareConfig(), args.delay_ms * 1e-3,
                              compensated=not args.uncompensated)  # fmt: skip
    print(f"{'axis':6s} {'crossover':>10s} {'phase':>7s} {'gain':>8s} {'delay':>8s}  rule")
    for name, m in margins.items():
        print(f"{name:6s} {m.crossover:7.0f} r/s {m.phase_deg:6.1f}° {m.gain_db:5.1f} dB "
              f"{m.delay_s * 1e3:5.1f} ms  {'met' if m.meets_rule() else 'NOT met'}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
