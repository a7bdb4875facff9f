"""Motor mixer: wrench [U₁, M_x, M_y, M_z] → four rotor speeds, with PX4-like desaturation.

Without limits the mixer is one matrix: the allocation ``A`` of
:func:`ams_common.vehicle.allocation_matrix` maps rotor thrusts to the wrench, so
``T = A⁻¹ [U₁, M]`` and ``ω = √(T / k_f)``. Real rotors only make thrusts in
``[T_min, T_max] = k_f [ω_min², ω_max²]``, and when a request does not fit something has to
give. The order is PX4's (``ControlAllocationSequentialDesaturation``, airmode "roll/pitch"
or "disabled"): **roll/pitch first, collective thrust second, yaw last.** Tilt is what keeps
a multirotor upright and steers it; thrust errors only cost altitude for a moment; yaw
authority is dear (a newton of differential thrust buys 0.016 N m of yaw against 0.18 N m
of roll or pitch here) and a yaw error is harmless.

Write the thrusts as ``T = c·1 + s·a + y·b`` with ``a = A⁻¹[0, M_x, M_y, 0]`` (roll/pitch),
``b = A⁻¹[0, 0, 0, M_z]`` (yaw) and ``c = U₁/4`` the collective thrust per rotor. On the
quad-X the collective column of ``A⁻¹`` is uniform, so shifting ``c`` moves all rotors
together without touching a moment. ``s, y ∈ [0, 1]`` are the fractions of the requested
roll/pitch and yaw that are achieved. The mixer settles one quantity at a time, each the
exact optimum given the ones before, while the ones after may still take any value they
are allowed (so a request the rotors can make comes back exactly, even when, say, its yaw
is what keeps a low rotor above zero):

1. **Roll/pitch s**, the largest for which some collective and some yaw fraction fit. One
   scale for both axes keeps M_x : M_y, the *direction* of the tilt command. Without
   airmode the collective may not rise above the request to make room
   (``c ≤ max(U₁/4, T_min)``): at zero throttle there is no attitude authority, as PX4 with
   ``MC_AIRMODE = 0`` (an armed vehicle on the ground does not fight the ground).
2. **Collective c**: the request, clipped to the interval where ``s`` still fits — shifted down
   near full throttle, up near zero (airmode only).
3. **Yaw y**, the largest that fits on top. Like PX4's ``mixYaw`` (``MINIMUM_YAW_MARGIN``) the
   collective may drop by at most ``yaw_thrust_margin`` of the thrust range to make room
   for yaw near full throttle, so a vehicle climbing flat out can still turn; the drop is
   the least that makes room.

Each stage is a linear program in two unknowns (the one being settled and one that is still
free); eliminating the free one by Fourier–Motzkin leaves an interval, so every stage is a
few dozen multiply-adds with no iteration (:func:`_interval`). Unlike PX4's gains
(``k_min + k_max``, then half a step more) the stages are exact, so a request that does not
fit is cut the least in the priority order. The tests check the result against the same
lexicographic program solved by SciPy.

Work is done by a numba kernel: a call costs a few microseconds (docs/mixer_baseline.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ams_common.typed_config import all_finite, require
from ams_common.vehicle import VehicleParams, allocation_matrix
from ams_fc.params import param

__all__ = ["Mixer", "MixerConfig", "MixerResult"]

# A finite request is scaled down along its own direction to this many times the vehicle's
# whole thrust (N, or N m for moments) before mixing, so that no intermediate can overflow
# (1e308 N m would). Any request beyond ~10 N m saturates anyway and a saturated result
# depends only on the request's direction, so this changes no result.
_REQUEST_CAP_FACTOR = 1e6


@dataclass(frozen=True)
class MixerConfig:
    """Saturation behaviour (PX4 parameter names in brackets)."""

    # [MC_AIRMODE = 1] Raise the collective above the request when that is what it takes to
    # give the roll/pitch command, down to zero throttle. Off by default: with airmode a
    # landed, armed vehicle fights the ground with full attitude authority.
    airmode: bool = param(False, "Airmode: raise the collective for attitude authority")
    # [MINIMUM_YAW_MARGIN] Fraction of the rotor thrust range (T_max − T_min) by which the
    # collective may be lowered to make room for yaw near full throttle.
    yaw_thrust_margin: float = param(
        0.15, "Collective reduction allowed for yaw (fraction of the thrust range)",
        min=0.0, max=1.0,
    )  # fmt: skip

    def __post_init__(self) -> None:
        require(isinstance(self.airmode, bool), "airmode", f"must be a bool, got {self.airmode!r}")
        require(
            0.0 <= self.yaw_thrust_margin <= 1.0,
            "yaw_thrust_margin",
            f"must be in [0, 1], got {self.yaw_thrust_margin!r}",
        )


@dataclass(frozen=True, slots=True)
class MixerResult:
    """What the rotors are told and what they will produce.

    ``wrench`` is the achieved [U₁ (N), M_x, M_y, M_z (N m)] of ``thrusts``: equal to the
    request unless ``saturated``.
    """

    rotor_speeds: np.ndarray  # (4,) rad/s, PX4 motor order, within [ω_min, ω_max]
    thrusts: np.ndarray  # (4,) N, k_f ω²
    saturated: bool
    wrench: np.ndarray  # (4,) achieved [U₁, M_x, M_y, M_z], body FLU


class Mixer:
    """Allocation inverse with desaturation for one vehicle (its *nominal* parameters)."""

    def __init__(self, vehicle: VehicleParams, config: MixerConfig | None = None) -> None:
        self.config = config if config is not None else MixerConfig()
        rotors = vehicle.rotors
        self._k_f = rotors.k_f
        self._omega_limits = (rotors.omega_min, rotors.omega_max)
        self._thrust_limits = (rotors.k_f * rotors.omega_min**2, rotors.k_f * rotors.omega_max**2)
        self._A = allocation_matrix(rotors)
        self._P = np.linalg.inv(self._A)
        # The stages move the collective as one number per rotor: that needs the collective
        # column of A⁻¹ to be uniform, which any symmetric layout (the quad-X) satisfies.
        collective = self._P[:, 0]
        require(
            np.allclose(collective, collective[0], rtol=1e-12, atol=0.0),
            "rotors",
            "the mixer needs a symmetric layout (uniform collective column of A⁻¹)",
        )
        t_min, t_max = self._thrust_limits
        self._yaw_room = self.config.yaw_thrust_margin * (t_max - t_min)
        self._request_cap = _REQUEST_CAP_FACTOR * len(collective) * t_max

    def mix(self, thrust: float, moments: np.ndarray) -> MixerResult:
        """Rotor speeds for collective ``thrust`` U₁ (N) and body ``moments`` (3,) (N m).

        Raises ``ValueError`` for a non-finite or wrongly shaped request: a NaN reaching the
        motors would be a crash, so it is refused here, loudly.
        """
        if not math.isfinite(thrust):
            raise ValueError(f"thrust: must be finite, got {thrust!r}")
        m = np.asarray(moments, dtype=np.float64)
        if m.shape != (3,):
            raise ValueError(f"moments: expected shape (3,), got {m.shape}")
        if not all_finite(m):
            raise ValueError(f"moments: must be finite, got {m!r}")
        omega, thrusts, wrench, saturated = _mix_kernel(
            float(thrust),
            m,
            self._P,
            self._A,
            self._thrust_limits[0],
            self._thrust_limits[1],
            self._k_f,
            self._omega_limits[0],
            self._omega_limits[1],
            self.config.airmode,
            self._yaw_room,
            self._request_cap,
        )
        return MixerResult(omega, thrusts, saturated, wrench)

    def unmix(self, rotor_speeds: np.ndarray) -> np.ndarray:
        """The wrench [U₁, M_x, M_y, M_z] that ``rotor_speeds`` (4,) (rad/s) produce."""
        w = np.asarray(rotor_speeds, dtype=np.float64)
        if w.shape != (4,) or not np.isfinite(w).all():
            raise ValueError(f"rotor_speeds: expected 4 finite values, got {w!r}")
        return self._A @ (self._k_f * w * w)


# Fourier–Motzkin pairs whose combined coefficient cancels to this relative size are
# "0·x ≤ ρ" rows in exact arithmetic (e.g. two rotors that spin the same way): dividing the
# rounding residue ρ by the residue κ would give a bound made of noise, so they are skipped.
_CANCELLED = 1e-9


@njit(cache=True)
def _interval(alpha, beta, gamma, x_lo, x_hi):
    """The x in [x_lo, x_hi] for which some z ∈ [0, 1] meets α_k x + β_k z ≤ γ_k for all k.

    Fourier–Motzkin elimination of z: a row with β > 0 bounds z from above, one with β < 0
    from below (z ≥ 0 and z ≤ 1 are one more of each); such a z exists iff every lower
    bound is at most every upper bound, which for each pair (l, u) is the row
    (α_l β_u − α_u β_l) x ≤ γ_l β_u − γ_u β_l (multiplied out, so nothing is divided by a
    small β). Multiplied out, though, a tiny β (a yaw request of 5e-324 N m makes β ~ 8e-323)
    puts the products among the subnormal numbers, whose spacing is a fixed 4.9e-324: γ β
    keeps a digit or two and the bound is off by a percent. So each pair's β_l, β_u are
    first scaled by the power of two that brings the larger into [1, 2) — a positive factor,
    which leaves the row's meaning alone, and a power of two, which rounds nothing: a bound
    that is exact with normal β stays bit for bit the same. Rows with β = 0 bound x
    directly. Returns (x_lo, x_hi); empty if x_lo > x_hi.
    """
    n = alpha.shape[0]
    for k in range(-1, n):  # k = −1: the row −z ≤ 0
        if k >= 0 and not beta[k] < 0.0:
            continue
        al, bl, gl = (0.0, -1.0, 0.0) if k < 0 else (alpha[k], beta[k], gamma[k])
        for m in range(-1, n):  # m = −1: the row z ≤ 1
            if m >= 0 and not beta[m] > 0.0:
                continue
            au, bu, gu = (0.0, 1.0, 1.0) if m < 0 else (alpha[m], beta[m], gamma[m])
            # Exact rescaling of the pair (docstring); the smaller β may round only when it
            # is ~1e-308 of the larger, where its part of the row is negligible anyway.
            e = math.frexp(max(bu, -bl))[1] - 1
            sl, su = math.ldexp(bl, -e), math.ldexp(bu, -e)
            kappa = al * su - au * sl
            if abs(kappa) <= _CANCELLED * (abs(al * su) + abs(au * sl)):
                continue
            if kappa > 0.0:
                x_hi = min(x_hi, (gl * su - gu * sl) / kappa)
            else:
                x_lo = max(x_lo, (gl * su - gu * sl) / kappa)
    for k in range(n):
        if beta[k] == 0.0 and alpha[k] > 0.0:
            x_hi = min(x_hi, gamma[k] / alpha[k])
        elif beta[k] == 0.0 and alpha[k] < 0.0:
            x_lo = max(x_lo, gamma[k] / alpha[k])
    return x_lo, x_hi


@njit(cache=True)
def _mix_kernel(u1, moments, P, A, t_min, t_max, k_f, w_min, w_max, airmode, yaw_room, cap):
    """The three stages of the module docstring; returns ω, T, wrench, saturated."""
    # Overflow guard (see _REQUEST_CAP_FACTOR): a scalar is clipped, the roll/pitch pair is
    # scaled as a whole so that its direction is kept.
    u1 = min(max(u1, -cap), cap)
    mz = min(max(moments[2], -cap), cap)
    mx, my = moments[0], moments[1]
    largest = max(abs(mx), abs(my))
    if largest > cap:
        mx, my = mx * (cap / largest), my * (cap / largest)
    a = P[:, 1] * mx + P[:, 2] * my
    b = P[:, 3] * mz
    c_req = P[0, 0] * u1
    c_up = max(c_req, t_min) if not airmode else np.inf
    span = t_max - t_min
    n = a.shape[0]

    # 1. Roll/pitch scale s, z = y. T_i = c + s a_i + y b_i; eliminating c from
    #    t_min ≤ T_i, T_j ≤ t_max (and from c ≤ c_up) leaves, for all i ≠ j,
    #      s (a_j − a_i) + y (b_j − b_i) ≤ span,   −s a_i − y b_i ≤ c_up − t_min.
    rows = n * (n - 1) + (0 if airmode else n)
    alpha, beta, gamma = np.empty(rows), np.empty(rows), np.empty(rows)
    k = 0
    for i in range(n):
        for j in range(n):
            if i != j:
                alpha[k], beta[k], gamma[k] = a[j] - a[i], b[j] - b[i], span
                k += 1
        if not airmode:
            alpha[k], beta[k], gamma[k] = -a[i], -b[i], c_up - t_min
            k += 1
    s = max(_interval(alpha, beta, gamma, 0.0, 1.0)[1], 0.0)

    # 2. Collective c, z = y: t_min ≤ c + s a_i + y b_i ≤ t_max and c ≤ c_up.
    alpha, beta, gamma = np.empty(2 * n + 1), np.empty(2 * n + 1), np.empty(2 * n + 1)
    for i in range(n):
        alpha[2 * i], beta[2 * i], gamma[2 * i] = 1.0, b[i], t_max - s * a[i]
        alpha[2 * i + 1], beta[2 * i + 1], gamma[2 * i + 1] = -1.0, -b[i], s * a[i] - t_min
    alpha[2 * n], beta[2 * n], gamma[2 * n] = 1.0, 0.0, c_up
    c_lo, c_hi = _interval(alpha, beta, gamma, -np.inf, np.inf)
    c = max(min(c_req, c_hi), c_lo)
    base = c + s * a

    # 3. Yaw scale y, z = drop / yaw_room ∈ [0, 1]: T_i = base_i − yaw_room z + y b_i.
    alpha, beta, gamma = np.empty(2 * n), np.empty(2 * n), np.empty(2 * n)
    for i in range(n):
        alpha[2 * i], beta[2 * i], gamma[2 * i] = b[i], -yaw_room, t_max - base[i]
        alpha[2 * i + 1], beta[2 * i + 1], gamma[2 * i + 1] = -b[i], yaw_room, base[i] - t_min
    y = min(max(_interval(alpha, beta, gamma, 0.0, 1.0)[1], 0.0), 1.0)
    drop = min(0.0, np.min(t_max - base - y * b))  # the least drop that makes room

    thrusts = base + drop + y * b
    # The clip only ever moves a speed by rounding: the stages keep T inside the bounds.
    omega = np.minimum(np.maximum(np.sqrt(np.maximum(thrusts, 0.0) / k_f), w_min), w_max)
    thrusts = k_f * omega * omega
    wrench = np.zeros(A.shape[0])
    for r in range(A.shape[0]):  # A @ T by hand: numba's `@` calls BLAS, slow at this size
        for i in range(n):
            wrench[r] += A[r, i] * thrusts[i]
    saturated = s < 1.0 or y < 1.0 or c != c_req or drop < 0.0
    return omega, thrusts, wrench, saturated
