"""Imports ``ams_common`` first: its settings for numba (the kernels' optimization level
and the cache stamp of ``ams_common.kernel_cache``) must be in place before any kernel of
this package is defined."""

import ams_common  # noqa: F401
