"""Small dense solves for code that runs every physics step or control tick.

``np.linalg.solve`` costs ~15 µs of Python-side overhead on a 2×2 or 3×3 system; the
compiled call below runs the same LAPACK ``gesv`` (numba's binding of it), so the result
is the same to the last bit — checked on this project's machines for 2×2 and 3×3.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["solve"]


@njit(cache=True)
def solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b, as ``np.linalg.solve(A, b)``."""
    return np.linalg.solve(A, b)
