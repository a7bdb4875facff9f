"""The adaptive controllers' estimates on the wire (issue 15, point 5).

A firmware task at ``SYS_ADP_EST`` Hz (``SystemConfig.adaptive_estimates_hz``, 0 = off)
sends one NAMED_VALUE_FLOAT per estimate on every ground link — what QGroundControl's
MAVLink inspector, MAVProxy's ``graph NAMED_VALUE_FLOAT[M_EST].value`` or a pymavlink script
plot without a custom dialect. The ULog has the full estimates at the loops' rates
(docs/ulog.md). Names (≤ 10 characters, NAMED_VALUE_FLOAT's ``name``) and units:

* ``M_EST`` kg — the total mass the outer loop flies with, ``D̂_z / g``. The MRAC law holds
  no mass parameter: its disturbance estimate D̂ starts at the nominal weight ``m_n g e₃``
  (gravity compensation) and, at hover, it is D̂ that carries any change of weight (a
  picked-up payload shows as a step of D̂_z), so ``D̂_z / g`` stands for the mass.
* ``DH_X`` ``DH_Y`` ``DH_Z`` N — D̂ (world NWU).
* ``TH_<name>`` — θ̂ of the inner loop in ``THETA_NAMES`` order (kg m² for the inertias,
  kg for ``m1``, ``m2``: ``TH_IXX`` … ``TH_M2``).
* ``DI_PHI`` ``DI_THETA`` ``DI_PSI`` ``DI_Z1`` ``DI_Z2`` N m — d̂, the inner loop's
  disturbance torques.

With the baseline controller (``SYS_CTRL = 1``) there are no estimates and nothing is sent.
"""

from __future__ import annotations

from ams_fc.control.adaptive import AdaptiveAttitudeController, AdaptivePositionController
from ams_fc.control.regressor import THETA_NAMES

__all__ = ["ESTIMATE_NAMES", "adaptive_estimates", "mass_estimate"]

_D_HAT = ("DH_X", "DH_Y", "DH_Z")
_THETA = tuple(f"TH_{n.upper()}" for n in THETA_NAMES)
_DISTURBANCE = ("DI_PHI", "DI_THETA", "DI_PSI", "DI_Z1", "DI_Z2")
ESTIMATE_NAMES = ("M_EST", *_D_HAT, *_THETA, *_DISTURBANCE)


def mass_estimate(position: object, g: float) -> float | None:
    """``M_EST`` (kg): the mass the outer loop flies with, D̂_z / g (module docstring); None
    for a position controller that holds no estimate."""
    if isinstance(position, AdaptivePositionController):
        return float(position.mrac.D_hat[2]) / g
    return None


def adaptive_estimates(position: object, attitude: object, g: float) -> list[tuple[str, float]]:
    """(name, value) of every estimate the controllers hold; [] for non-adaptive ones."""
    values: list[tuple[str, float]] = []
    mass = mass_estimate(position, g)
    if mass is not None:
        values.append(("M_EST", mass))
        values += zip(_D_HAT, position.mrac.D_hat.tolist(), strict=True)
    if isinstance(attitude, AdaptiveAttitudeController):
        values += zip(_THETA, attitude.law.theta_hat.tolist(), strict=True)
        values += zip(_DISTURBANCE, attitude.law.d_hat.tolist(), strict=True)
    return values
