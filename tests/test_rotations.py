"""ams_common.rotations: the scalar kernels against independent references (elementary
rotations, Rodrigues), the array forms against the kernels, and the one-home rule (no other
module defines rotation math; the plant's sensors do not import the wire package)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ams_common import rotations as r
from tests.helpers import rot_x, rot_y, rot_z

ROOT = Path(__file__).resolve().parents[1]
angles = st.floats(-3.1, 3.1, allow_nan=False)  # away from the ±π wrap of atan2
pitches = st.floats(-1.5, 1.5, allow_nan=False)
rotvecs = st.tuples(*[st.floats(-1.8, 1.8, allow_nan=False)] * 3)  # |v| < π: Log's range


@settings(max_examples=200, deadline=None)
@given(angles, pitches, angles)
def test_every_euler_route_gives_the_elementary_product(phi, theta, psi):
    expected = rot_z(psi) @ rot_y(theta) @ rot_x(phi)
    np.testing.assert_allclose(r.rotation(phi, theta, psi), expected, atol=1e-12)
    np.testing.assert_allclose(
        r.quat_to_rotation(r.quat_from_euler(phi, theta, psi)), expected, atol=1e-12
    )
    np.testing.assert_allclose(r.rotation_from_euler([phi, theta, psi]), expected, atol=1e-12)
    np.testing.assert_allclose(r.euler_from_rotation(expected), [phi, theta, psi], atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(rotvecs)
def test_exp_is_rodrigues_and_log_inverts_it(v):
    v = np.array(v)
    angle = float(np.linalg.norm(v))
    K = r.skew(v / angle) if angle > 0 else np.zeros((3, 3))
    rodrigues = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    R = r.quat_to_rotation(r.quat_exp(*v))
    np.testing.assert_allclose(R, rodrigues, atol=1e-12)
    np.testing.assert_allclose(r.rotation_log(R), v, atol=1e-7)


@settings(max_examples=200, deadline=None)
@given(angles, pitches, angles)
def test_matrix_to_quaternion_is_the_inverse_with_the_canonical_sign(phi, theta, psi):
    R = r.rotation(phi, theta, psi)
    q = r.quat_from_rotation(R.tolist())
    np.testing.assert_allclose(r.quat_to_rotation(q), R, atol=1e-12)
    canonical = r.quaternion_from_rotation(R)
    assert canonical[0] >= 0.0
    np.testing.assert_allclose(canonical, r.quat_from_euler(phi, theta, psi), atol=1e-12)
    np.testing.assert_allclose(canonical, r.quat_normalize(q), rtol=0, atol=0)


def test_hamilton_product_composes_rotations():
    a, b = r.quat_from_euler(0.3, -0.2, 1.0), r.quat_from_euler(-1.1, 0.4, 0.2)
    np.testing.assert_allclose(
        r.quat_to_rotation(r.quat_multiply(a, b)),
        r.quat_to_rotation(a) @ r.quat_to_rotation(b),
        atol=1e-12,
    )


def test_euler_rates_invert_the_body_rate_matrix():
    from ams_common.rigid_body import body_rate_matrix

    euler, rates = np.array([0.4, -0.7, 2.0]), np.array([0.3, -1.2, 0.8])
    omega_b = body_rate_matrix(euler[0], euler[1]) @ rates
    np.testing.assert_allclose(r.euler_rates(euler, omega_b), rates, atol=1e-12)


def test_array_forms_keep_leading_axes_and_refuse_bad_shapes():
    e = np.random.default_rng(3).uniform(-1.0, 1.0, (2, 5, 3))
    R = r.rotation_from_euler(e)
    assert R.shape == (2, 5, 3, 3)
    np.testing.assert_array_equal(R[1, 2], r.rotation(*e[1, 2]))
    assert r.quaternion_from_rotation(R).shape == (2, 5, 4)
    assert r.euler_from_rotation(R).shape == (2, 5, 3)
    for bad, fn in (([1.0, 2.0], r.rotation_from_euler), (np.eye(2), r.euler_from_rotation)):
        with pytest.raises(ValueError, match="expected shape"):
            fn(bad)
    for bad in ([0.0, 0.0, 0.0, 0.0], [np.inf, 0.0, 0.0, 0.0], [np.nan, 1.0, 0.0, 0.0]):
        with pytest.raises(ValueError, match="quaternion"):
            r.rotation_from_quaternion(bad)


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
    return found


def test_the_sensor_models_do_not_import_the_wire_package():
    assert not any(m.startswith("mavlink_bridge") for m in _imports(ROOT / "sim_plant/sensors.py"))


# Names whose definition is rotation math: only ams_common/rotations.py may define them.
_ROTATION_DEFS = {"rotation", "rotation_from_euler", "euler_from_rotation", "quat_from_euler",
                  "quat_to_rotation", "quat_from_rotation", "quaternion_from_rotation",
                  "rotation_from_quaternion", "quat_multiply", "quat_exp", "rotation_log",
                  "_quaternion", "_quat_from_matrix"}  # fmt: skip


def test_rotation_math_has_one_home():
    homes = {}
    for package in ("ams_common", "ams_fc", "mavlink_bridge", "sim_plant", "tools"):
        for path in (ROOT / package).rglob("*.py"):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef) and node.name in _ROTATION_DEFS:
                    homes.setdefault(node.name, set()).add(str(path.relative_to(ROOT)))
    assert {
        name: paths for name, paths in homes.items() if paths != {"ams_common/rotations.py"}
    } == {}
