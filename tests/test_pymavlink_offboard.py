"""A pymavlink-only offboard script (examples/pymavlink_offboard.py) flies the real
``ams-fc`` + ``ams-plant`` as it would fly PX4 SITL: arm, OFFBOARD, two position
setpoints within 0.2 m, land, disarm — checked against the plant's ground truth too."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from tests.helpers import HOST, sitl

ROOT = Path(__file__).resolve().parents[1]


def test_pymavlink_script_flies_two_setpoints_lands_and_disarms(tmp_path: Path) -> None:
    with sitl(tmp_path) as stack:
        run = subprocess.run(
            [sys.executable, str(ROOT / "examples" / "pymavlink_offboard.py"),
             "--connect", f"udpin:{HOST}:{stack.ground_ports[0]}", "--timeout", "20"],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert "reached point 1" in run.stdout and "reached point 2" in run.stdout
    assert "landed and disarmed" in run.stdout
    # Ground truth (NWU): the body was within 0.2 m of (0, 0, 2) and of (1, 0, 2).
    p = np.load(tmp_path / "truth.npy")["q"][:, 0:3]
    for target in ((0.0, 0.0, 2.0), (1.0, 0.0, 2.0)):
        assert np.linalg.norm(p - target, axis=1).min() < 0.2, target
    assert p[-1, 2] < 0.45  # back on its feet (0.40 m: config/default.toml's landing gear)
