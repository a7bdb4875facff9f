"""numba's cache, stamped with the source of every kernel file of the project, not one file.

numba stamps a cached kernel with its own source file (modification time and size) and
nothing else. But a kernel that calls another has the callee's machine code linked into
its own: ``inner_adaptive.law_step`` contains ``regressor.regressor``. Edit
``regressor.py`` and the next process compiles ``regressor`` anew but loads ``law_step`` —
with the *old* regressor inside — from the cache, silently: the firmware then flies code
that is no longer in the tree (measured here: a regressor 40 % faster in isolation and
``law_step`` unchanged, until the cache was deleted). For researchers who change the
controllers and the vehicle model that is a wrong result, not a slow one.

So the project's kernels get a locator that wraps the one numba would choose (the
package's ``__pycache__``, ``NUMBA_CACHE_DIR``, the per-user cache) and adds to its stamp a
digest of the contents of every ``.py`` file of the project's packages that defines
kernels (decorates a function with numba's ``njit`` or ``register_jitable``; this file
does not). Any edit to such a file makes every cached kernel of the project stale, and
each recompiles on its next call: conservative (about a minute of CPU for the whole
tree, which ``python -m tools.precompile`` pays up front), never wrong. A process reads
the files once, at its first kernel definition; any other function numba caches gets
numba's own locator, unwrapped.

numba takes the locator from ``NUMBA_CACHE_LOCATOR_CLASSES`` (numba ≥ 0.62), which
``ams_common`` sets on import unless the user did — without importing numba, so that
what does not compile (``ams-fc --help``) does not load it — and every package of the
project imports ``ams_common`` before it defines a kernel. Like ``NUMBA_OPT`` the variable
is inherited by the processes a runner starts (``ams-fc``, ``ams-plant``: they import this
package anyway); a foreign Python child that caches numba functions must be able to
import ``ams_common`` too, or be started without the variable.
"""

from __future__ import annotations

import hashlib
from functools import cache
from pathlib import Path

from numba.core.caching import CacheImpl, _CacheLocator

__all__ = ["PACKAGES", "ProjectKernelLocator", "kernel_sources_digest"]

#: The project's packages (siblings of this one, in the checkout or in site-packages).
PACKAGES = ("ams_common", "ams_fc", "mavlink_bridge", "sim_plant", "tools")
_ROOT = Path(__file__).resolve().parent.parent
# every kernel of the tree is a decorated function (spelt so that this file has no marker)
_MARKERS = tuple(b"@" + name for name in (b"njit", b"register_jitable"))


def _defines_kernels(path: Path) -> bool:
    text = path.read_bytes()
    return any(marker in text for marker in _MARKERS)


def kernel_sources_digest(root: Path, packages: tuple[str, ...]) -> str:
    """SHA-1 over the relative path and contents of every kernel-defining ``.py`` file of
    ``packages`` under ``root``, in sorted order."""
    digest = hashlib.sha1()
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            if _defines_kernels(path):
                digest.update(str(path.relative_to(root)).encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()


@cache
def _project_digest() -> str:
    return kernel_sources_digest(_ROOT, PACKAGES)


def _is_project_file(py_file: str) -> bool:
    path = Path(py_file).resolve()
    return any(path.is_relative_to(_ROOT / package) for package in PACKAGES)


class ProjectKernelLocator(_CacheLocator):
    """numba's own locator for the file, with the project's kernel digest in its stamp
    (a file of the project), or numba's own locator as it is (any other file)."""

    def __init__(self, inner: _CacheLocator) -> None:
        self._inner = inner

    def __getattr__(self, name: str):  # numba also reads the inner locator's ``_py_file``
        return getattr(self._inner, name)

    def ensure_cache_path(self) -> None:
        self._inner.ensure_cache_path()

    def get_cache_path(self) -> str:
        return self._inner.get_cache_path()

    def get_source_stamp(self) -> tuple:
        return (self._inner.get_source_stamp(), _project_digest())

    def get_disambiguator(self) -> str:
        return self._inner.get_disambiguator()

    @classmethod
    def from_function(cls, py_func, py_file):
        for numbas in CacheImpl._locator_classes:  # numba's default order
            inner = numbas.from_function(py_func, py_file)
            if inner is not None:
                return cls(inner) if _is_project_file(py_file) else inner
        return None
