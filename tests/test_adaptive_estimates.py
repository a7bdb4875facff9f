"""The adaptive estimates on the wire (ams_fc/gcs/adaptation.py): NAMED_VALUE_FLOAT at
SYS_ADP_EST Hz over a real loopback link, equal to the controllers' own values."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from ams_common.vehicle import VehicleParams
from ams_fc.commander import FlightMode
from ams_fc.firmware import Firmware
from ams_fc.gcs import PX4_SITL_HOME, GroundLink, GroundProtocol
from ams_fc.gcs.adaptation import ESTIMATE_NAMES, adaptive_estimates
from ams_fc.topics import TrajectorySetpoint
from mavlink_bridge.transport import UdpEndpoint
from tests.test_ulog import _state

HOST = "127.0.0.1"


def _fly(rate_hz: float, controller: int = 0) -> tuple[Firmware, list]:
    """2 s of an armed hover (external state, 500 Hz steps); the NAMED_VALUE_FLOATs."""
    fw = Firmware(VehicleParams(), external_state=True)
    fw.params.set("SYS_ADP_EST", rate_hz)
    fw.params.set("SYS_CTRL", controller)
    fw.reset(0)
    fc_end = UdpEndpoint((HOST, 0), peer_policy="latest")
    ground = UdpEndpoint((HOST, 0), fc_end.local_address, peer_policy="fixed", system_id=245)
    received: list = []
    try:
        ground.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # become its peer
        fc_end.recv(timeout=1.0)
        protocol = GroundProtocol(fw, [GroundLink("test", fc_end)], PX4_SITL_HOME)
        protocol.install()
        z3, z2 = np.zeros(3), np.zeros(2)
        for k in range(1001):
            t = 2000 * k
            fw.push(_state(t))
            if k % 10 == 0:
                fw.push(TrajectorySetpoint(t, np.array([0.0, 0.0, 2.0]), z3, z3, 0.5, z2, z2, z2))
            if k == 50:
                assert fw.commander.arm(t).accepted
                assert fw.commander.set_mode(FlightMode.OFFBOARD, t).accepted
            fw.advance_to(t)
            if k % 100 == 0:
                received += ground.recv(timeout=0.0)
        received += ground.recv(timeout=0.2)
    finally:
        fc_end.close()
        ground.close()
    return fw, [m for m in received if m.get_type() == "NAMED_VALUE_FLOAT"]


def test_the_estimates_stream_at_their_rate_with_the_controllers_values() -> None:
    fw, msgs = _fly(5.0)
    by_name: dict[str, list] = {}
    for m in msgs:
        by_name.setdefault(m.name, []).append(m)
    assert set(by_name) == set(ESTIMATE_NAMES)
    assert all(len(v) == 11 for v in by_name.values())  # t = 0, 0.2, …, 2.0 s
    assert [m.time_boot_ms for m in by_name["M_EST"]] == list(range(0, 2001, 200))
    # Before adaptation the mass is the nominal one: D̂ starts at m_n g e₃.
    assert by_name["M_EST"][0].value == pytest.approx(fw.vehicle.total_mass, rel=1e-6)
    f32 = np.float32  # the last sample is the state at t = 2 s, where the run ends
    mrac, law = fw.position_controller.mrac, fw.attitude_controller.law
    assert by_name["M_EST"][-1].value == f32(mrac.D_hat[2] / fw.vehicle.g)
    assert by_name["DH_X"][-1].value == f32(mrac.D_hat[0])
    assert by_name["TH_M1"][-1].value == f32(law.theta_hat[6])
    assert by_name["DI_Z2"][-1].value == f32(law.d_hat[4])


def test_rate_zero_or_the_baseline_send_nothing() -> None:
    assert _fly(0.0)[1] == []
    fw, msgs = _fly(5.0, controller=1)
    assert (
        msgs == []
        and adaptive_estimates(fw.position_controller, fw.attitude_controller, 9.81) == []
    )


def test_a_rate_without_a_whole_microsecond_period_is_refused() -> None:
    fw = Firmware(VehicleParams())
    with pytest.raises(ValueError, match="whole µs"):
        fw.params.set("SYS_ADP_EST", 3.0)
    with pytest.raises(ValueError, match="above the maximum"):
        fw.params.set("SYS_ADP_EST", 100.0)


# -- the pick-up as the mass estimate shows it (tools/mass_estimate.py) -----------------------
def test_the_payload_response_reads_the_estimate_before_and_5_s_after_the_pick_up() -> None:
    """A synthetic estimate: 2.95 kg, then a first-order rise toward 3.15 kg (τ = 1 s) from
    the pick-up at 10 s — 5 s later it is 3.15 − 0.2 e⁻⁵; the true mass is 3.0 + 0.2 kg, and
    a mean vertical force of +0.49 N stands for −0.05 kg of it."""
    from tools.mass_estimate import MassTrace, payload_response

    t = np.arange(0.0, 20.0, 0.01)
    m = np.where(t < 10.0, 2.95, 3.15 - 0.2 * np.exp(-(t - 10.0)))
    r = payload_response(MassTrace(t, m), 3.0, 0.2, 10.0, 0.4905, g=9.81)
    assert r["estimate_before_kg"] == pytest.approx(2.95)
    assert r["estimate_5s_after_kg"] == pytest.approx(3.15 - 0.2 * np.exp(-5.0), abs=1e-3)
    assert r["error_5s_after_kg"] == pytest.approx(r["estimate_5s_after_kg"] - 3.2)
    assert r["error_5s_after_of_payload"] == pytest.approx(r["error_5s_after_kg"] / 0.2)
    assert r["disturbance_share_kg"] == pytest.approx(-0.05)
    short = payload_response(MassTrace(t[t < 12.0], m[t < 12.0]), 3.0, 0.2, 10.0, 0.0)
    assert short["error_5s_after_kg"] is None and short["estimate_5s_after_kg"] is None


@pytest.mark.sitl  # a 16 s flight in a unit module
def test_a_pickup_run_reports_and_plots_the_mass_estimate(tmp_path) -> None:
    """`ams-sitl pickup` (in process, 16 s: the pick-up at 10 s and the 5 s after it) puts
    the response in metrics.json and writes mass_estimate.png; the estimate moved toward
    the new mass (it is D̂_z/g, module doc of ams_fc/gcs/adaptation.py)."""
    import json

    from tools.sitl import main

    args = [
        "pickup",
        "--mode",
        "inproc",
        "--duration",
        "16",
        "--no-baseline",
        "--out",
        str(tmp_path),
    ]
    assert main(args) == 0
    (run,) = tmp_path.glob("pickup_*")
    a = json.loads((run / "metrics.json").read_text())["adaptation"]
    assert (a["true_before_kg"], a["true_after_kg"]) == pytest.approx((3.0, 3.2))
    assert a["estimate_5s_after_kg"] - a["estimate_before_kg"] > 0.1  # of the 0.2 kg step
    assert abs(a["error_5s_after_kg"]) < 0.1
    assert (run / "mass_estimate.png").stat().st_size > 10_000


def test_the_mass_trace_is_read_back_from_a_telemetry_log(tmp_path) -> None:
    """Over MAVLink the runner has only the FC's .tlog: M_EST samples on the vehicle clock
    (time_boot_ms), other names and messages skipped."""
    from mavlink_bridge.tlog import TlogWriter
    from tools.mass_estimate import trace_from_tlog

    path = tmp_path / "fc.tlog"
    writer = TlogWriter(path)
    for k in range(5):
        writer.write(mavlink.MAVLink_named_value_float_message(200 * k, b"M_EST", 2.4 + 0.1 * k))
        writer.write(mavlink.MAVLink_named_value_float_message(200 * k, b"DH_Z", 23.0))
        writer.write(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
    writer.close()
    trace = trace_from_tlog(path)
    np.testing.assert_allclose(trace.t, [0.0, 0.2, 0.4, 0.6, 0.8])
    np.testing.assert_allclose(trace.mass, [2.4, 2.5, 2.6, 2.7, 2.8], rtol=1e-6)
    assert trace.at(0.5) == pytest.approx(2.6) and np.isnan(trace.at(-1.0))
