"""The lockstep exchange period: how often the plant and the FC trade messages.

The exchange runs at the IMU rate, not the physics rate (docs/conventions.md; PX4's Gazebo and
jMAVSim bridges exchange at 250 Hz while their physics runs faster): between two exchanges
the plant integrates the physics steps that fall due with the last command held, as the
in-process run holds the mixer's output, which changes only at the inner-loop rate.

For that to lose nothing, every sample and every periodic message must fall due on an
exchange instant: each sensor period and the ground-truth period must be a whole multiple
of the exchange period, and the exchange period a whole multiple of the physics step.
:func:`exchange_period_us` checks all three and refuses any other configuration.
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = ["exchange_period_us"]

_US = 1_000_000


def _period_us(rate_hz: float, what: str) -> int:
    if not (isinstance(rate_hz, int | float) and 0.0 < rate_hz <= _US):
        raise ValueError(f"{what}: must be in (0, {_US}] Hz, got {rate_hz!r}")
    period = _US / rate_hz
    if abs(period - round(period)) > 1e-9 * period:
        raise ValueError(f"{what}: 1e6/rate must be a whole number of µs, got {period:g} µs")
    return round(period)


def exchange_period_us(
    dt_us: int,
    sensor_rates_hz: Mapping[str, float],
    truth_rate_hz: float,
    exchange_rate_hz: float | None = None,
) -> int:
    """The exchange period in µs; ``ValueError`` naming the rate that does not fit.

    ``exchange_rate_hz`` None means the IMU's rate (``sensor_rates_hz["imu"]``), or the
    physics rate when there is no IMU. ``sensor_rates_hz`` maps each present sensor to its
    rate (Hz), ``truth_rate_hz`` is the HIL_STATE_QUATERNION rate, ``dt_us`` the physics
    step (µs).
    """
    if exchange_rate_hz is None:
        imu = sensor_rates_hz.get("imu")
        exchange_rate_hz = imu if imu is not None else _US / dt_us
    period = _period_us(exchange_rate_hz, "exchange_rate_hz")
    if period % dt_us:
        raise ValueError(
            f"exchange_rate_hz: the exchange period ({period} µs, {exchange_rate_hz:g} Hz) "
            f"must be a whole multiple of the physics step ({dt_us} µs)"
        )
    rates = {f"sensors.{name}.rate_hz": rate for name, rate in sensor_rates_hz.items()}
    rates["truth_rate_hz"] = truth_rate_hz
    for what, rate in rates.items():
        if _period_us(rate, what) % period:
            raise ValueError(
                f"{what}: {rate:g} Hz does not divide the exchange rate "
                f"{exchange_rate_hz:g} Hz (every sample must fall due on an exchange; "
                f"lower the exchange rate or choose a rate that divides it)"
            )
    return period
