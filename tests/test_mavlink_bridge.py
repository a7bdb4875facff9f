"""The MAVLink bridge: frame conversion, codecs, geodesy, UDP transport, .tlog files.

Frames are checked as properties (hypothesis) and against hand-computed cases; every
codec round-trips through real MAVLink 2 bytes (encode → pack → parse → decode) and is
checked against units computed by hand; the transport runs over real UDP sockets on
127.0.0.1 with ephemeral ports and bounded timeouts; .tlog files are read back by
pymavlink and by ``mavlogdump.py`` in a subprocess.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from ams_common import geodesy, rotations
from mavlink_bridge import frames
from mavlink_bridge import messages as mm
from mavlink_bridge.errors import FieldError
from mavlink_bridge.tlog import TlogWriter
from mavlink_bridge.transport import UdpEndpoint, fast_crc_active
from tests.helpers import rot_x, rot_y, rot_z

PROPERTY = settings(derandomize=True, max_examples=200, deadline=None)
FEW = settings(derandomize=True, max_examples=50, deadline=None)
G = 9.81
F32 = dict(rtol=2e-7, atol=1e-7)  # float32 on the wire: 24-bit mantissa

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
vectors = hnp.arrays(np.float64, 3, elements=finite)
angles = st.floats(-math.pi, math.pi, allow_nan=False)
# Pitch away from ±90°, where Z-Y-X Euler angles are singular (docs/conventions.md).
pitches = st.floats(-1.5, 1.5, allow_nan=False)
eulers = st.tuples(angles, pitches, angles).map(np.array)


@st.composite
def unit_quaternions(draw: st.DrawFn) -> np.ndarray:
    q = draw(hnp.arrays(np.float64, 4, elements=st.floats(-1.0, 1.0)))
    n = np.linalg.norm(q)
    if n < 1e-3:
        q, n = np.array([1.0, 0.0, 0.0, 0.0]), 1.0
    q = q / n
    return q if q[0] >= 0 else -q


def wire(message: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """Pack as MAVLink 2 and parse back: exactly what a receiver gets."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parsed = mav.parse_buffer(message.pack(mav))
    assert parsed is not None and len(parsed) == 1
    assert parsed[0].get_type() == message.get_type()
    return parsed[0]


def same_attitude(a: np.ndarray, b: np.ndarray, atol: float = 1e-12) -> bool:
    """q and −q are the same rotation (the canonical w ≥ 0 leaves that open at w = 0)."""
    return bool(np.allclose(a, b, atol=atol) or np.allclose(a, -b, atol=atol))


# =============================================================================== frames


@PROPERTY
@given(vectors)
def test_vector_flips_are_involutions_equal_to_the_flip_matrix(v):
    F = frames.FLIP
    for there, back in (
        (frames.nwu_to_ned, frames.ned_to_nwu),
        (frames.flu_to_frd, frames.frd_to_flu),
    ):
        assert np.allclose(there(v), F @ v, rtol=0, atol=1e-12)
        assert np.allclose(back(there(v)), v, rtol=0, atol=1e-12)


@PROPERTY
@given(eulers)
def test_rotation_and_euler_round_trips(e):
    R = rotations.rotation_from_euler(e)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.allclose(R, rot_z(e[2]) @ rot_y(e[1]) @ rot_x(e[0]), atol=1e-12)
    assert np.allclose(rotations.euler_from_rotation(R), e, atol=1e-9)
    R_ned = frames.rotation_nwu_to_ned(R)
    assert np.allclose(R_ned, frames.FLIP @ R @ frames.FLIP, atol=1e-12)
    assert np.allclose(frames.rotation_ned_to_nwu(R_ned), R, atol=1e-12)
    e_ned = frames.euler_nwu_to_ned(e)
    assert np.allclose(frames.euler_ned_to_nwu(e_ned), e, atol=1e-12)


@PROPERTY
@given(eulers, vectors)
def test_euler_rule_agrees_with_the_rotation_conversion(e, v):
    """φ_frd = φ, θ_frd = −θ, ψ_ned = −ψ is the same attitude as F R F (docs/conventions.md)."""
    R = rotations.rotation_from_euler(e)
    R_ned = frames.rotation_nwu_to_ned(R)
    assert np.allclose(rotations.rotation_from_euler(frames.euler_nwu_to_ned(e)), R_ned, atol=1e-12)
    # and the angles extracted from F R F are exactly the rule's (pitch away from ±90°)
    assert np.allclose(rotations.euler_from_rotation(R_ned), e * [1, -1, -1], atol=1e-9)
    # a body vector maps to the same world vector either way: R_ned (F v) = F (R v)
    assert np.allclose(R_ned @ frames.flu_to_frd(v), frames.nwu_to_ned(R @ v), atol=1e-9)


@PROPERTY
@given(unit_quaternions(), vectors)
def test_quaternion_conversions_agree_with_rotations(q, v):
    R = rotations.rotation_from_quaternion(q)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    q_back = rotations.quaternion_from_rotation(R)
    assert q_back[0] >= 0.0 and same_attitude(q_back, q)  # canonical sign w ≥ 0
    q_ned = frames.quaternion_nwu_to_ned(q)
    assert np.allclose(
        rotations.rotation_from_quaternion(q_ned), frames.rotation_nwu_to_ned(R), atol=1e-12
    )
    assert np.allclose(frames.quaternion_ned_to_nwu(q_ned), q, atol=1e-12)
    assert same_attitude(rotations.quaternion_from_rotation(frames.rotation_nwu_to_ned(R)), q_ned)
    # q rotates body vectors into the world: v_w = q ⊗ (0, v) ⊗ q*
    w, x, y, z = q
    qv = np.array([x, y, z])
    rotated = v + 2.0 * np.cross(qv, np.cross(qv, v) + w * v)
    assert np.allclose(R @ v, rotated, atol=1e-9)


def test_hand_computed_attitudes():
    # Nose west: ψ = +90° in NWU (counter-clockwise from north seen from above) is a
    # heading of −90° (= 270°, west) in NED.
    assert np.allclose(frames.euler_nwu_to_ned([0.0, 0.0, math.pi / 2]), [0, 0, -math.pi / 2])
    # θ > 0 about y_FLU (left) pitches the nose *down* (x → −z); in FRD that is θ < 0.
    nose = rot_y(0.3) @ [1.0, 0.0, 0.0]
    assert nose[2] < 0
    assert np.allclose(
        rotations.euler_from_rotation(frames.rotation_nwu_to_ned(rot_y(0.3))), [0, -0.3, 0]
    )
    # Identity stays identity; the frames' F itself is a half turn about x.
    assert np.array_equal(frames.quaternion_nwu_to_ned([1, 0, 0, 0]), [1, 0, 0, 0])
    assert np.allclose(rotations.quaternion_from_rotation(frames.FLIP), [0, 1, 0, 0])
    # no "−0.0" from a flip (it would show up in logs)
    assert not np.signbit(frames.nwu_to_ned([0.0, 0.0, 0.0])).any()


def test_frames_are_vectorized_and_check_shapes():
    rng = np.random.default_rng(7)
    e = rng.uniform(-1.0, 1.0, (5, 4, 3))
    R = rotations.rotation_from_euler(e)
    assert R.shape == (5, 4, 3, 3)
    q = rotations.quaternion_from_rotation(R)
    assert q.shape == (5, 4, 4)
    assert np.allclose(rotations.rotation_from_quaternion(q), R, atol=1e-12)
    assert np.allclose(rotations.euler_from_rotation(R), e, atol=1e-12)
    assert frames.nwu_to_ned(rng.normal(size=(7, 3))).shape == (7, 3)
    for bad, fn in (
        ([1.0, 2.0], frames.nwu_to_ned),
        (np.eye(2), frames.rotation_nwu_to_ned),
        ([1.0, 0, 0], frames.quaternion_nwu_to_ned),
    ):
        with pytest.raises(ValueError, match="expected shape"):
            fn(bad)
    with pytest.raises(ValueError, match="quaternion"):
        rotations.rotation_from_quaternion([0.0, 0.0, 0.0, 0.0])


def test_quaternion_from_rotation_is_stable_near_half_turns():
    for axis in np.eye(3):
        for angle in (math.pi, math.pi - 1e-9):
            k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            R = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
            q = rotations.quaternion_from_rotation(R)
            assert abs(np.linalg.norm(q) - 1) < 1e-15
            assert np.allclose(rotations.rotation_from_quaternion(q), R, atol=1e-12)


# =============================================================================== geodesy


@PROPERTY
@given(
    st.floats(-80.0, 80.0),
    st.floats(-180.0, 180.0),
    st.floats(-100.0, 3000.0),
    hnp.arrays(np.float64, 3, elements=st.floats(-20_000.0, 20_000.0)),
)
def test_geodesy_round_trips_and_is_the_one_the_plant_uses(lat0, lon0, alt0, p):
    from sim_plant import sensors  # the test may import the plant; the bridge may not

    assert sensors.local_to_geodetic is geodesy.local_to_geodetic  # one projection, shared
    fix = geodesy.local_to_geodetic(p, lat0, lon0, alt0)
    back = geodesy.geodetic_to_local(*fix, lat0, lon0, alt0)
    assert np.allclose(back, p, rtol=0, atol=1e-6)  # ≪ 1 mm within 20 km


def test_geodesy_by_hand():
    # 1 m west of home lowers the longitude (y is west); 111.2 km north is one degree.
    lat, lon, alt = geodesy.local_to_geodetic([0.0, 1.0, 2.0], 0.0, 10.0, 100.0)
    assert lat == pytest.approx(0.0, abs=1e-15) and lon < 10.0 and alt == 102.0
    one_degree = math.radians(1.0) * geodesy.EARTH_RADIUS_M
    lat, lon, _ = geodesy.local_to_geodetic([one_degree, 0.0, 0.0], 47.0, 8.0, 0.0)
    assert lat == pytest.approx(48.0, abs=1e-12) and lon == pytest.approx(8.0, abs=1e-12)
    assert np.array_equal(geodesy.geodetic_to_local(47.0, 8.0, 5.0, 47.0, 8.0, 5.0), [0, 0, 0])


# =============================================================================== codecs


@FEW
@given(
    st.integers(0, 2**63),
    vectors.filter(lambda v: np.all(np.abs(v) <= mm.ACCEL_RANGE_MS2)),
    hnp.arrays(np.float64, 3, elements=st.floats(-30.0, 30.0)),
    hnp.arrays(np.float64, 3, elements=st.floats(-1.0, 1.0)),
    st.floats(20_000.0, 110_000.0),
    st.floats(-500.0, 11_000.0),
    st.floats(-40.0, 50.0),
)
def test_hil_sensor_round_trip(t, accel, gyro, mag, p, alt, temp):
    msg = mm.encode_hil_sensor(
        t, accel=accel, gyro=gyro, mag=mag, pressure_pa=p, pressure_alt_m=alt, temperature_c=temp
    )
    d = mm.decode_hil_sensor(wire(msg))
    assert d.t_us == t and d.sensor_id == 0 and not d.reset
    assert np.allclose(d.accel, accel, **F32)
    assert np.allclose(d.gyro, gyro, **F32)
    assert np.allclose(d.mag, mag, **F32)
    assert d.pressure_pa == pytest.approx(p, rel=2e-7)
    assert d.pressure_alt_m == pytest.approx(alt, rel=2e-7, abs=1e-4)
    assert d.temperature_c == pytest.approx(temp, rel=2e-7, abs=1e-5)
    assert d.diff_pressure_pa is None
    assert not d.accel.flags.writeable  # decoded values are read-only


def test_hil_sensor_units_and_frames_by_hand():
    # Level, at rest: the accelerometer reads the specific force, +g up in FLU → −g in FRD.
    # A yaw rate of +0.5 rad/s (counter-clockwise seen from above) is −0.5 about z_FRD.
    # Zürich's field pointing north and down, NWU (0.21, 0, −0.42) G → FRD z = +0.42.
    msg = mm.encode_hil_sensor(
        4_000,
        accel=[0.0, 0.0, G],
        gyro=[0.1, 0.2, 0.5],
        mag=[0.21, 0.0, -0.42],
        pressure_pa=101_325.0,
        pressure_alt_m=0.0,
        temperature_c=15.0,
    )
    m = wire(msg)
    assert (m.xacc, m.yacc, m.zacc) == pytest.approx((0.0, 0.0, -G))
    assert (m.xgyro, m.ygyro, m.zgyro) == pytest.approx((0.1, -0.2, -0.5))
    assert (m.xmag, m.ymag, m.zmag) == pytest.approx((0.21, 0.0, 0.42))
    assert m.abs_pressure == pytest.approx(1013.25)  # hPa (mbar) on the wire
    assert m.temperature == 15.0 and m.pressure_alt == 0.0
    assert m.time_usec == 4_000 and m.id == 0
    assert m.fields_updated == 0x7 | 0x38 | 0x1C0 | 0x1A00


def test_hil_sensor_saturates_the_imu_at_full_scale_like_the_sensor():
    # A touchdown peaks above 16 g on the contact dampers: saturated, not an error.
    m = wire(mm.encode_hil_sensor(0, accel=[0.0, 0.0, 40 * G], gyro=[-50.0, 0.0, 0.0]))
    assert m.zacc == pytest.approx(-mm.ACCEL_RANGE_MS2)
    assert m.xgyro == pytest.approx(-mm.GYRO_RANGE_RADS)
    d = mm.decode_hil_sensor(m)  # and the receiver accepts the saturated reading
    assert d.accel[2] == pytest.approx(mm.ACCEL_RANGE_MS2) and d.gyro[0] < 0


def test_hil_sensor_fields_updated_groups():
    cases = {
        "accel": (dict(accel=[0, 0, G]), 0x0007),
        "gyro": (dict(gyro=[0, 0, 0]), 0x0038),
        "mag": (dict(mag=[0.2, 0, -0.4]), 0x01C0),
        "baro": (dict(pressure_pa=9e4, pressure_alt_m=988.0, temperature_c=8.6), 0x1A00),
        "diff": (dict(diff_pressure_pa=12.0), 0x0400),
        "none": ({}, 0),
    }
    for name, (kwargs, mask) in cases.items():
        m = wire(mm.encode_hil_sensor(1, **kwargs))
        assert m.fields_updated == mask, name
        d = mm.decode_hil_sensor(m)
        present = {
            k
            for k in ("accel", "gyro", "mag", "pressure_pa", "diff_pressure_pa")
            if getattr(d, k) is not None
        }
        expected = {"baro": {"pressure_pa"}, "diff": {"diff_pressure_pa"}, "none": set()}
        assert present == expected.get(name, {name}), name
    everything = (
        mm.HIL_SENSOR_ACCEL
        | mm.HIL_SENSOR_GYRO
        | mm.HIL_SENSOR_MAG
        | mm.HIL_SENSOR_BARO
        | mm.HIL_SENSOR_DIFF_PRESS
    )
    assert everything == 0x1FFF
    # A partly set group is ignored, as PX4 ignores it ((fields & GROUP) == GROUP).
    partial = mavlink.MAVLink_hil_sensor_message(
        1, 0, 0, -G, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3 | 0x200, 0
    )
    d = mm.decode_hil_sensor(wire(partial))
    assert d.accel is None and d.pressure_pa is None
    reset = mavlink.MAVLink_hil_sensor_message(1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1 << 31, 0)
    assert mm.decode_hil_sensor(wire(reset)).reset


@FEW
@given(
    st.integers(0, 2**63),
    st.floats(-89.0, 89.0),
    st.floats(-179.0, 179.0),
    st.floats(-400.0, 9000.0),
    hnp.arrays(np.float64, 3, elements=st.floats(-300.0, 300.0)),
)
def test_hil_gps_round_trip(t, lat, lon, alt, v):
    d = mm.decode_hil_gps(wire(mm.encode_hil_gps(t, lat, lon, alt, v, eph_m=0.3, epv_m=0.5)))
    assert d.t_us == t and d.fix_type == 3 and d.satellites_visible == 10
    assert abs(d.lat_deg - lat) <= 0.5e-7 + 1e-12 and abs(d.lon_deg - lon) <= 0.5e-7 + 1e-12
    assert abs(d.alt_m - alt) <= 0.5e-3 + 1e-9  # mm on the wire
    assert np.all(np.abs(d.velocity - v) <= 0.005 + 1e-9)  # cm/s on the wire
    assert (d.eph_m, d.epv_m) == (0.3, 0.5)
    speed = math.hypot(v[0], v[1])
    assert d.ground_speed == pytest.approx(speed, abs=0.006)
    if speed > 0.1:  # course of NWU velocity: from north towards east, i.e. towards −y
        expected = math.atan2(-v[1], v[0]) % (2 * math.pi)
        diff = (d.course_rad - expected + math.pi) % (2 * math.pi) - math.pi
        assert abs(diff) < 1e-3


def test_hil_gps_units_by_hand():
    # North 1 m/s, west 2 m/s, up 0.5 m/s → vn = 100, ve = −200, vd = −50 cm/s;
    # course atan2(−2, 1) = −63.43° = 296.57° → 29657 cdeg.
    m = wire(
        mm.encode_hil_gps(
            10,
            47.397742,
            8.545594,
            488.0,
            [1.0, 2.0, 0.5],
            eph_m=0.3,
            epv_m=None,
            satellites_visible=None,
        )
    )
    assert (m.lat, m.lon, m.alt) == (473977420, 85455940, 488000)
    assert (m.vn, m.ve, m.vd, m.vel, m.cog) == (100, -200, -50, 224, 29657)
    assert (m.eph, m.epv, m.satellites_visible, m.fix_type) == (30, 0xFFFF, 255, 3)
    d = mm.decode_hil_gps(m)
    assert d.epv_m is None and d.satellites_visible is None
    hover = wire(mm.encode_hil_gps(10, 47.0, 8.0, 488.0, [0, 0, 0], eph_m=1, epv_m=1))
    assert hover.cog == 0xFFFF and mm.decode_hil_gps(hover).course_rad is None


@FEW
@given(
    st.integers(0, 2**63),
    unit_quaternions(),
    hnp.arrays(np.float64, 3, elements=st.floats(-20.0, 20.0)),
    hnp.arrays(np.float64, 3, elements=st.floats(-300.0, 300.0)),
    hnp.arrays(np.float64, 3, elements=st.floats(-300.0, 300.0)),
)
def test_hil_state_quaternion_round_trip(t, q, w, v, a):
    msg = mm.encode_hil_state_quaternion(
        t, q, w, 47.3977, 8.5456, 500.0, v, a, ind_airspeed=3.0, true_airspeed=3.5
    )
    d = mm.decode_hil_state_quaternion(wire(msg))
    assert d.t_us == t
    assert np.allclose(d.quaternion, q, **F32)
    assert np.allclose(d.omega_body, w, rtol=2e-7, atol=1e-6)
    assert np.all(np.abs(d.velocity - v) <= 0.005 + 1e-9)
    assert np.all(np.abs(d.acceleration - a) <= 0.5e-3 * mm.STANDARD_GRAVITY + 1e-9)  # mG
    assert (d.ind_airspeed, d.true_airspeed, d.alt_m) == (3.0, 3.5, 500.0)


def test_hil_state_quaternion_units_by_hand():
    # Yawed +90° (nose west), rolling at +1 rad/s, climbing 1 m/s, accelerating 1 g upward.
    q = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    m = wire(
        mm.encode_hil_state_quaternion(
            0, q, [1.0, 0.0, 0.0], 47.0, 8.0, 488.0, [0, 0, 1.0], [0, 0, mm.STANDARD_GRAVITY]
        )
    )
    assert np.allclose(m.attitude_quaternion, [math.cos(math.pi / 4), 0, 0, -math.sin(math.pi / 4)])
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == (1.0, 0.0, 0.0)
    assert (m.vx, m.vy, m.vz) == (0, 0, -100)
    assert (m.xacc, m.yacc, m.zacc) == (0, 0, -1000)  # mG, NED


@FEW
@given(
    hnp.arrays(np.float64, 4, elements=st.floats(0.0, 1300.0)),
    hnp.arrays(np.float64, 2, elements=st.floats(-2.0, 2.0)),
    st.booleans(),
)
def test_hil_actuator_controls_round_trip(w, tau, lockstep):
    msg = mm.encode_hil_actuator_controls(
        123, w, tau, omega_max=1300.0, joint_torque_limit=2.0, armed=True, lockstep=lockstep
    )
    d = mm.decode_hil_actuator_controls(wire(msg), omega_max=1300.0, joint_torque_limit=2.0)
    assert d.t_us == 123 and d.armed and d.lockstep == lockstep
    assert np.allclose(d.rotor_speeds, w, rtol=2e-7, atol=1e-4)
    assert np.allclose(d.joint_torques, tau, rtol=2e-7, atol=1e-6)


def test_hil_actuator_controls_normalization_by_hand():
    m = wire(
        mm.encode_hil_actuator_controls(
            5,
            [650.0, 1300.0, 0.0, 1500.0],
            [-1.0, 3.0],
            omega_max=1300.0,
            joint_torque_limit=2.0,
            armed=True,
        )
    )
    # u = ω/ω_max; beyond the limit saturates; τ/τ_max likewise; 6–15 unused
    assert m.controls[:6] == pytest.approx([0.5, 1.0, 0.0, 1.0, -0.5, 1.0])
    assert m.controls[6:] == [0.0] * 10
    assert m.mode == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert m.flags == mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP == 1
    disarmed = wire(
        mm.encode_hil_actuator_controls(
            5, [650.0] * 4, [1.0, 1.0], omega_max=1300.0, joint_torque_limit=2.0, armed=False
        )
    )
    assert disarmed.controls == [0.0] * 16 and disarmed.mode == 1  # PX4: zeros when disarmed
    d = mm.decode_hil_actuator_controls(disarmed, omega_max=1300.0, joint_torque_limit=2.0)
    assert not d.armed and np.array_equal(d.rotor_speeds, np.zeros(4))


@FEW
@given(
    st.integers(0, 2**63),
    hnp.arrays(np.float64, 3, elements=st.floats(-100.0, 100.0)),
    unit_quaternions(),
    st.booleans(),
)
def test_att_pos_mocap_round_trip(t, p, q, with_variance):
    kwargs = dict(position_variance=[1e-6, 2e-6, 3e-6], attitude_variance=[1e-5, 2e-5, 3e-5])
    msg = mm.encode_att_pos_mocap(t, p, q, **(kwargs if with_variance else {}))
    d = mm.decode_att_pos_mocap(wire(msg))
    assert d.t_us == t
    assert np.allclose(d.position, p, rtol=2e-7, atol=1e-5)
    assert np.allclose(d.quaternion, q, **F32)
    if with_variance:
        assert np.allclose(d.position_variance, kwargs["position_variance"], rtol=1e-6)
        assert np.allclose(d.attitude_variance, kwargs["attitude_variance"], rtol=1e-6)
    else:
        assert d.position_variance is None and d.attitude_variance is None


def test_att_pos_mocap_frames_by_hand():
    m = wire(mm.encode_att_pos_mocap(1, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]))
    assert (m.x, m.y, m.z) == (1.0, -2.0, -3.0)  # 3 m up is z = −3 in NED
    assert math.isnan(m.covariance[0])  # MAVLink's "covariance unknown"


@FEW
@given(
    st.integers(0, 2**63),
    *[hnp.arrays(np.float64, 2, elements=st.floats(-3.0, 3.0)) for _ in range(4)],
)
def test_arm_messages_round_trip(t, a, b, c, d):
    enc = mm.decode_arm_encoders(wire(mm.encode_arm_encoders(t, a)))
    assert enc.t_us == t and np.allclose(enc.angles, a, **F32)
    sp = mm.decode_arm_setpoint(wire(mm.encode_arm_setpoint(t, a, b, c)))
    assert np.allclose([sp.angles, sp.rates, sp.accelerations], [a, b, c], **F32)
    st_ = mm.decode_arm_state(wire(mm.encode_arm_state(t, a, b, c, d)))
    assert np.allclose(
        [st_.angles, st_.rates, st_.angles_setpoint, st_.torques], [a, b, c, d], **F32
    )


def test_arm_messages_layout():
    m = wire(mm.encode_arm_setpoint(7, [0.1, 0.2], [0.3, 0.4], [0.5, 0.6]))
    assert m.name == "ARM_SP" and m.array_id == 1 and m.time_usec == 7
    assert m.data[:6] == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]) and not any(m.data[6:])
    assert mm.arm_message_kind(m) is mm.ARM_SETPOINT
    assert (
        mm.arm_message_kind(wire(mavlink.MAVLink_debug_float_array_message(0, b"OTHER", 1))) is None
    )
    assert mm.arm_message_kind(wire(mm.encode_hil_sensor(0))) is None
    # MAVLink 2 trims trailing zeros: a 2-float array is a small frame
    mav = mavlink.MAVLink(None)
    assert len(mm.encode_arm_encoders(0, [0.1, 0.2]).pack(mav)) <= 40


# ----------------------------------------------------------------------------- rejections


def _rejects(field: str, reason: str, fn, *args, **kwargs) -> FieldError:
    with pytest.raises(FieldError) as info:
        fn(*args, **kwargs)
    assert info.value.field == field, str(info.value)
    assert info.value.reason == reason, str(info.value)
    assert str(info.value).startswith(f"{field}: ")
    assert isinstance(info.value, ValueError)
    return info.value


def test_encoders_reject_bad_input_naming_the_field():
    nan, inf = math.nan, math.inf
    _rejects("accel[2]", "not_finite", mm.encode_hil_sensor, 0, accel=[0, 0, nan])
    _rejects("gyro[0]", "out_of_range", mm.encode_hil_sensor, 0, gyro=[1e4, 0, 0])
    _rejects("accel[1]", "out_of_range", mm.encode_hil_sensor, 0, accel=[0, 9810.0 * 100, 0])
    _rejects("mag", "wrong_shape", mm.encode_hil_sensor, 0, mag=[0.2, 0.0])
    _rejects(
        "pressure_pa",
        "out_of_range",
        mm.encode_hil_sensor,
        0,
        pressure_pa=1013.25,
        pressure_alt_m=0.0,
        temperature_c=15.0,
    )  # hPa given as Pa
    _rejects(
        "temperature_c", "inconsistent", mm.encode_hil_sensor, 0, pressure_pa=1e5, pressure_alt_m=0
    )
    _rejects("t_us", "wrong_type", mm.encode_hil_sensor, 1.5)
    _rejects("t_us", "out_of_range", mm.encode_hil_sensor, -1)
    _rejects(
        "lat_deg", "out_of_range", mm.encode_hil_gps, 0, 91.0, 0, 0, [0, 0, 0], eph_m=1, epv_m=1
    )
    _rejects(
        "velocity[1]", "out_of_range", mm.encode_hil_gps, 0, 0, 0, 0, [0, 400, 0], eph_m=1, epv_m=1
    )
    _rejects("eph_m", "not_finite", mm.encode_hil_gps, 0, 0, 0, 0, [0, 0, 0], eph_m=inf, epv_m=1)
    _rejects("quaternion", "out_of_range", mm.encode_att_pos_mocap, 0, [0, 0, 0], [0.5, 0, 0, 0])
    _rejects("position[0]", "not_finite", mm.encode_att_pos_mocap, 0, [nan, 0, 0], [1, 0, 0, 0])
    _rejects(
        "rotor_speeds[3]",
        "not_finite",
        mm.encode_hil_actuator_controls,
        0,
        [1, 1, 1, nan],
        [0, 0],
        omega_max=1300,
        joint_torque_limit=2,
        armed=True,
    )
    _rejects(
        "omega_max",
        "out_of_range",
        mm.encode_hil_actuator_controls,
        0,
        [0] * 4,
        [0, 0],
        omega_max=0.0,
        joint_torque_limit=2,
        armed=True,
    )
    _rejects("angles[0]", "out_of_range", mm.encode_arm_encoders, 0, [90.0, 0.0])  # degrees!
    _rejects("torques[1]", "not_finite", mm.encode_arm_state, 0, [0, 0], [0, 0], [0, 0], [0, inf])
    _rejects(
        "omega_body[0]",
        "out_of_range",
        mm.encode_hil_state_quaternion,
        0,
        [1, 0, 0, 0],
        [1e3, 0, 0],
        0,
        0,
        0,
        [0, 0, 0],
        [0, 0, 0],
    )


def test_decoders_reject_garbage_from_the_wire_naming_the_field():
    nan = math.nan
    bad_imu = mavlink.MAVLink_hil_sensor_message(
        1, 0, nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0
    )
    _rejects("HIL_SENSOR.yacc", "not_finite", mm.decode_hil_sensor, wire(bad_imu))
    fast = mavlink.MAVLink_hil_sensor_message(1, 0, 0, 0, 0, 0, 99.0, 0, 0, 0, 0, 0, 0, 0, 0x38, 0)
    _rejects("HIL_SENSOR.zgyro", "out_of_range", mm.decode_hil_sensor, wire(fast))
    hpa_as_pa = mavlink.MAVLink_hil_sensor_message(
        1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 101325.0, 0, 0, 15, 0x1A00, 0
    )
    _rejects("HIL_SENSOR.abs_pressure", "out_of_range", mm.decode_hil_sensor, wire(hpa_as_pa))
    no_fix = mavlink.MAVLink_hil_gps_message(1, 1, 0, 0, 0, 0xFFFF, 0xFFFF, 0, 0, 0, 0, 0xFFFF, 0)
    _rejects("HIL_GPS.fix_type", "out_of_range", mm.decode_hil_gps, wire(no_fix))
    bad_lat = mavlink.MAVLink_hil_gps_message(1, 3, 950_000_000, 0, 0, 1, 1, 0, 0, 0, 0, 0, 8)
    _rejects("HIL_GPS.lat", "out_of_range", mm.decode_hil_gps, wire(bad_lat))
    controls = [0.5, 0.5, 1.5, 0.5] + [0.0] * 12
    over = mavlink.MAVLink_hil_actuator_controls_message(1, controls, 129, 1)
    _rejects(
        "HIL_ACTUATOR_CONTROLS.controls[2]",
        "out_of_range",
        mm.decode_hil_actuator_controls,
        wire(over),
        omega_max=1300,
        joint_torque_limit=2,
    )
    nan_joint = mavlink.MAVLink_hil_actuator_controls_message(
        1, [0.5] * 4 + [nan] + [0] * 11, 129, 1
    )
    _rejects(
        "HIL_ACTUATOR_CONTROLS.controls[4]",
        "not_finite",
        mm.decode_hil_actuator_controls,
        wire(nan_joint),
        omega_max=1300,
        joint_torque_limit=2,
    )
    zero_q = mavlink.MAVLink_att_pos_mocap_message(1, [0, 0, 0, 0], 0, 0, 0, [nan] + [0] * 20)
    _rejects("ATT_POS_MOCAP.q", "out_of_range", mm.decode_att_pos_mocap, wire(zero_q))
    nan_z = mavlink.MAVLink_att_pos_mocap_message(1, [1, 0, 0, 0], 0, 0, nan, [nan] + [0] * 20)
    _rejects("ATT_POS_MOCAP.z", "not_finite", mm.decode_att_pos_mocap, wire(nan_z))
    neg_var = mavlink.MAVLink_att_pos_mocap_message(1, [1, 0, 0, 0], 0, 0, 0, [-1.0] + [0] * 20)
    _rejects("ATT_POS_MOCAP.covariance[0]", "out_of_range", mm.decode_att_pos_mocap, wire(neg_var))
    nan_q = mavlink.MAVLink_hil_state_quaternion_message(
        1, [nan, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    _rejects(
        "HIL_STATE_QUATERNION.attitude_quaternion[0]",
        "not_finite",
        mm.decode_hil_state_quaternion,
        wire(nan_q),
    )
    arm = [nan, 0.0] + [0.0] * 56
    _rejects(
        "ARM_ENC.data[0]",
        "not_finite",
        mm.decode_arm_encoders,
        wire(mavlink.MAVLink_debug_float_array_message(1, b"ARM_ENC", 1, arm)),
    )
    v2 = mavlink.MAVLink_debug_float_array_message(1, b"ARM_ENC", 2, [0.0] * 58)
    _rejects("DEBUG_FLOAT_ARRAY.array_id", "unsupported", mm.decode_arm_encoders, wire(v2))
    _rejects(
        "DEBUG_FLOAT_ARRAY.name",
        "wrong_message",
        mm.decode_arm_setpoint,
        wire(mm.encode_arm_encoders(0, [0, 0])),
    )
    _rejects("message", "wrong_message", mm.decode_hil_gps, wire(mm.encode_hil_sensor(0)))


# =============================================================================== transport

TIMEOUT = 2.0  # s: generous for a loaded CI machine; a passing test never waits this long


def test_udp_round_trip_with_first_sender_rule():
    with (
        UdpEndpoint.server(0, host="127.0.0.1", system_id=1, component_id=1) as fc,
        UdpEndpoint.client("127.0.0.1", fc.local_address[1], system_id=1, component_id=51) as plant,
        UdpEndpoint.client("127.0.0.1", fc.local_address[1], system_id=9) as intruder,
    ):
        assert fc.peer is None
        assert not fc.send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))  # nobody yet
        assert fc.stats.unsent_no_peer == 1
        for k in range(20):  # a miniature lockstep: sensors out, controls back
            t = 4_000 * k
            assert plant.send(mm.encode_hil_sensor(t, accel=[0, 0, G], gyro=[0, 0, 0]))
            got = fc.wait_for("HIL_SENSOR", TIMEOUT)
            assert got is not None
            assert mm.decode_hil_sensor(got).t_us == t
            assert got.get_srcComponent() == 51
            assert fc.peer == plant.local_address  # the first sender, learned
            assert fc.send(
                mm.encode_hil_actuator_controls(
                    t, [800.0] * 4, [0.0, 0.0], omega_max=1300, joint_torque_limit=2, armed=True
                )
            )
            answer = plant.wait_for("HIL_ACTUATOR_CONTROLS", TIMEOUT)
            assert answer is not None and answer.time_usec == t
        # A second sender is not answered and its data does not get in.
        intruder.send(mm.encode_hil_sensor(999, gyro=[1, 1, 1]))
        deadline = time.monotonic() + TIMEOUT
        while fc.stats.foreign_datagrams == 0 and time.monotonic() < deadline:
            assert fc.recv(0.05) == []
        assert fc.stats.foreign_datagrams == 1 and fc.peer == plant.local_address
        assert fc.stats.messages_received == 20 and fc.stats.lost_messages == 0
        assert plant.stats.messages_received == 20 and plant.stats.receive_errors == 0
    assert fc.closed and plant.closed and intruder.closed


def test_send_many_is_one_datagram_of_every_message_in_order():
    with (
        UdpEndpoint.server(0, host="127.0.0.1") as fc,
        UdpEndpoint.client("127.0.0.1", fc.local_address[1], component_id=51) as plant,
    ):
        batch = [
            mm.encode_arm_encoders(2000, [0.1, -0.2]),
            mm.encode_att_pos_mocap(2000, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]),
            mm.encode_hil_sensor(2000, accel=[0, 0, G], gyro=[0, 0, 0]),
        ]
        assert plant.send_many(batch)
        assert plant.stats.messages_sent == 3
        assert fc.wait_for("HIL_SENSOR", TIMEOUT) is not None
        rest = fc.recv(0.0)
        assert [m.get_type() for m in rest] == ["DEBUG_FLOAT_ARRAY", "ATT_POS_MOCAP"]
        # One datagram, three frames, consecutive sequence numbers: nothing counted lost.
        assert fc.stats.datagrams_received == 1 and fc.stats.messages_received == 3
        assert fc.stats.lost_messages == 0 and fc.stats.receive_errors == 0
        assert plant.stats.bytes_sent == fc.stats.bytes_received


def test_pymavlink_uses_its_c_crc_in_this_and_a_fresh_process(monkeypatch):
    # pymavlink selects _x25crc_fast at import when fastcrc imports, else a Python loop.
    assert fast_crc_active()
    child = subprocess.run(
        [sys.executable, "-c", "from mavlink_bridge.transport import fast_crc_active as f; "
         "raise SystemExit(0 if f() else 1)"],
        timeout=60,
    )  # fmt: skip
    assert child.returncode == 0, "a process started like ams-fc/ams-plant lacks fastcrc"
    monkeypatch.setattr(mavlink, "x25crc", mavlink._x25crc_slow)  # the fallback is detected
    assert not fast_crc_active()


def test_udp_latest_policy_and_wait_for_keeps_other_messages():
    with (
        UdpEndpoint(("127.0.0.1", 0), ("127.0.0.1", 9), peer_policy="latest") as fc,
        UdpEndpoint.client("127.0.0.1", fc.local_address[1]) as a,
        UdpEndpoint.client("127.0.0.1", fc.local_address[1]) as b,
    ):
        assert fc.peer == ("127.0.0.1", 9)  # the default address until someone writes
        a.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        a.send(mm.encode_arm_setpoint(1, [0.1, 0.2], [0, 0], [0, 0]))
        sp = fc.wait_for(["DEBUG_FLOAT_ARRAY"], TIMEOUT)
        assert sp is not None and mm.decode_arm_setpoint(sp).angles[1] == pytest.approx(0.2)
        assert [m.get_type() for m in fc.recv(0.0)] == ["HEARTBEAT"]  # kept, in order
        assert fc.peer == a.local_address
        b.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        assert fc.wait_for("HEARTBEAT", TIMEOUT) is not None
        assert fc.peer == b.local_address  # answers whoever wrote last
        assert fc.wait_for("HEARTBEAT", 0.01) is None  # bounded wait, nothing there


def test_parser_counts_garbage_and_never_raises():
    ep = UdpEndpoint(peer_policy="latest")
    try:
        sender = ("127.0.0.1", 5)
        mav = mavlink.MAVLink(None, 1, 1)
        good = mm.encode_arm_encoders(3, [0.1, 0.2]).pack(mav)
        # corrupted CRC: counted, and the next datagram still parses
        bad = bytearray(good)
        bad[-1] ^= 0xFF
        assert ep.feed(bytes(bad), sender) == []
        assert ep.stats.bad_crc == 1
        assert [m.get_type() for m in ep.feed(good, sender)] == ["DEBUG_FLOAT_ARRAY"]
        # garbage before a frame in the same datagram: garbage counted, frame delivered
        assert len(ep.feed(b"\x00\x01\x02hello" + good, sender)) == 1
        assert ep.stats.bad_prefix >= 1
        # a datagram cut inside a frame: counted as truncated, and it does not swallow the next
        assert ep.feed(good[:-5], sender) == []
        assert ep.stats.truncated == 1
        assert len(ep.feed(good, sender)) == 1
        # a well-formed frame of a message the common set does not know
        unknown = bytearray(good)
        unknown[7:10] = (0xFFFF00).to_bytes(3, "little")
        assert ep.feed(bytes(unknown), sender) == []
        assert ep.stats.unknown_message == 1
        assert ep.stats.messages_received == 3
    finally:
        ep.close()


def test_first_sender_rule_ignores_junk_and_locks_on_the_first_mavlink_sender():
    ep = UdpEndpoint(peer_policy="first")
    try:
        scanner, plant = ("127.0.0.1", 7), ("127.0.0.1", 8)
        good = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mavlink.MAVLink(None))
        assert ep.feed(b"GET / HTTP/1.0\r\n\r\n", scanner) == [] and ep.peer is None
        assert len(ep.feed(good, plant)) == 1 and ep.peer == plant
        assert ep.feed(good, scanner) == [] and ep.stats.foreign_datagrams == 1
        assert ep.peer == plant
    finally:
        ep.close()


@settings(derandomize=True, max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_random_bytes_are_counted_not_raised(data):
    ep = UdpEndpoint(peer_policy="latest")
    try:
        out = ep.feed(data, ("127.0.0.1", 5))
        s = ep.stats
        assert s.datagrams_received == 1 and s.bytes_received == len(data)
        assert s.messages_received == len(out)
        # afterwards the endpoint still works
        good = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mavlink.MAVLink(None))
        assert [m.get_type() for m in ep.feed(good, ("127.0.0.1", 5))] == ["HEARTBEAT"]
    finally:
        ep.close()


def test_random_bytes_over_real_udp():
    rng = np.random.default_rng(3)
    with (
        UdpEndpoint.server(0, host="127.0.0.1") as fc,
        UdpEndpoint.client("127.0.0.1", fc.local_address[1]) as plant,
    ):
        for _ in range(50):
            plant._sock.sendto(rng.bytes(int(rng.integers(1, 300))), fc.local_address)
        plant.send(mm.encode_hil_sensor(77, gyro=[0, 0, 0]))
        got = fc.wait_for("HIL_SENSOR", TIMEOUT)
        assert got is not None and got.time_usec == 77
        assert fc.stats.datagrams_received == 51
        assert fc.stats.receive_errors > 0


# ================================================================================== tlog


def _read_tlog(path: Path) -> list[mavlink.MAVLink_message]:
    conn = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while (m := conn.recv_match()) is not None:
            out.append(m)
    finally:
        conn.close()
    return out


def _sample_messages() -> list[mavlink.MAVLink_message]:
    return [
        mavlink.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3),
        mm.encode_hil_sensor(4_000, accel=[0, 0, G], gyro=[0.01, 0, 0]),
        mm.encode_hil_gps(4_000, 47.397742, 8.545594, 488.0, [1, 0, 0], eph_m=0.3, epv_m=0.5),
        mm.encode_arm_state(4_000, [0.3, 0.5], [0, 0], [0.3, 0.5], [0.1, -0.1]),
    ]


def test_tlog_is_read_back_by_pymavlink(tmp_path):
    path = tmp_path / "run.tlog"
    base = 1_700_000_000_000_000
    with TlogWriter(path) as log:
        for k, m in enumerate(_sample_messages()):
            log.write(m, timestamp_us=base + 1_000 * k)
    got = _read_tlog(path)
    assert [m.get_type() for m in got] == [
        "HEARTBEAT",
        "HIL_SENSOR",
        "HIL_GPS",
        "DEBUG_FLOAT_ARRAY",
    ]
    assert [m._timestamp for m in got] == pytest.approx(
        [(base + 1_000 * k) * 1e-6 for k in range(4)]
    )
    assert mm.decode_arm_state(got[3]).torques[1] == pytest.approx(-0.1)
    assert mm.decode_hil_sensor(got[1]).accel[2] == pytest.approx(G)
    assert [m.get_seq() for m in got] == [0, 1, 2, 3]  # packed by the writer, in sequence


def test_tlog_is_read_by_mavlogdump(tmp_path):
    path = tmp_path / "run.tlog"
    with TlogWriter(path) as log:
        for m in _sample_messages():
            log.write(m)
    # pymavlink's mavlogdump run by this interpreter: the script on PATH may be a wrapper
    # that is no Python file (a pyenv shim is a shell script), or another installation's.
    cmd = [sys.executable, "-m", "pymavlink.tools.mavlogdump", str(path)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True).stdout
    for name in ("HEARTBEAT", "HIL_SENSOR", "HIL_GPS", "DEBUG_FLOAT_ARRAY", "ARM_STATE"):
        assert name in out


def test_endpoint_logs_both_directions(tmp_path):
    path = tmp_path / "link.tlog"
    with (
        TlogWriter(path) as log,
        UdpEndpoint.server(0, host="127.0.0.1", tlog=log) as fc,
        UdpEndpoint.client("127.0.0.1", fc.local_address[1]) as plant,
    ):
        plant.send(mm.encode_hil_sensor(1, gyro=[0, 0, 0]))
        assert fc.wait_for("HIL_SENSOR", TIMEOUT) is not None
        fc.send(
            mm.encode_hil_actuator_controls(
                1, [0] * 4, [0, 0], omega_max=1300, joint_torque_limit=2, armed=False
            )
        )
    assert [m.get_type() for m in _read_tlog(path)] == ["HIL_SENSOR", "HIL_ACTUATOR_CONTROLS"]


def test_tlog_reaches_the_disk_within_a_second_without_close(tmp_path):
    path = tmp_path / "live.tlog"
    log = TlogWriter(path, flush_interval_s=0.2)
    try:
        for m in _sample_messages():
            log.write(m)
        deadline = time.monotonic() + 1.0
        while len(_read_tlog(path)) < 4 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(_read_tlog(path)) == 4  # read by another handle, writer still open
    finally:
        log.close()
    with pytest.raises(ValueError, match="after close"):
        log.write(_sample_messages()[0])
    with pytest.raises(ValueError, match="flush_interval_s"):
        TlogWriter(tmp_path / "x.tlog", flush_interval_s=5.0)


@pytest.mark.skipif(os.name != "posix", reason="signals")
def test_tlog_survives_sigterm(tmp_path):
    path = tmp_path / "term.tlog"
    child = textwrap.dedent(f"""
        import sys, time
        from pymavlink.dialects.v20 import common as mavlink
        from mavlink_bridge.tlog import TlogWriter, exit_on_sigterm
        exit_on_sigterm()
        log = TlogWriter({str(path)!r}, flush_interval_s=1.0)  # no periodic flush in time
        for k in range(100):
            log.write(mavlink.MAVLink_heartbeat_message(2, 12, 0, k, 4, 3))
        print("ready", flush=True)
        time.sleep(30)
    """)
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 128 + signal.SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
    got = _read_tlog(path)
    assert len(got) == 100 and got[-1].custom_mode == 99
