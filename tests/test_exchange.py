"""The lockstep exchange period (sim_plant/exchange.py): the IMU rate by default, and every
configuration where a sample would fall between two exchanges refused."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim_plant.config import PlantConfig
from sim_plant.exchange import exchange_period_us
from sim_plant.sensors import PROFILES

LAB = {name: c.rate_hz for name, c in PROFILES["lab"].configs().items()}
OUTDOOR = {name: c.rate_hz for name, c in PROFILES["outdoor"].configs().items()}


def test_the_default_is_the_imu_rate() -> None:
    assert PlantConfig().sim.dt_us == 1000
    assert exchange_period_us(1000, LAB, 50.0) == 2000
    assert exchange_period_us(1000, OUTDOOR, 50.0) == 2000
    assert exchange_period_us(1000, {}, 50.0) == 1000  # no IMU: the physics rate
    assert exchange_period_us(1000, LAB, 50.0, exchange_rate_hz=1000.0) == 1000


@pytest.mark.parametrize(
    ("rates", "truth", "exchange", "names"),
    [
        ({**LAB, "mocap": 300.0}, 50.0, None, "sensors.mocap.rate_hz"),
        (LAB, 1000.0, None, "truth_rate_hz"),
        (LAB, 50.0, 250.0, "sensors.imu.rate_hz"),
        (LAB, 50.0, 2000.0, "exchange_rate_hz"),
        (LAB, 50.0, 1500.0, "exchange_rate_hz"),
        (LAB, 50.0, 0.0, "exchange_rate_hz"),
        ({**LAB, "imu": 400.0}, 50.0, None, "exchange_rate_hz"),  # 2500 µs: not whole steps
    ],
)
def test_a_rate_off_the_exchange_is_refused_by_name(
    rates: dict[str, float], truth: float, exchange: float | None, names: str
) -> None:
    with pytest.raises(ValueError, match=names.replace(".", r"\.")):
        exchange_period_us(1000, rates, truth, exchange)


@given(
    dt_us=st.sampled_from([250, 500, 1000]),
    multiple=st.integers(1, 8),
    sensor_multiples=st.lists(st.integers(1, 50), min_size=1, max_size=5),
)
def test_every_rate_that_divides_is_accepted_and_falls_on_an_exchange(
    dt_us: int, multiple: int, sensor_multiples: list[int]
) -> None:
    period = dt_us * multiple
    rates = {f"s{i}": 1e6 / (period * m) for i, m in enumerate(sensor_multiples)}
    got = exchange_period_us(dt_us, rates, 1e6 / (period * 10), 1e6 / period)
    assert got == period
    for r in rates.values():
        assert round(1e6 / r) % got == 0
