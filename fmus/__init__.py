"""crbridge's own FMUs: C sources, variable tables and the on-demand builder.

``build_fmu(name, fmi_version)`` compiles one of :func:`available` with gcc against the FMI headers
shipped in fmpy and returns the cached ``.fmu`` path (see docs/fmus.md).
"""

from __future__ import annotations

from typing import Any

__all__ = ["available", "build_all", "build_fmu", "default_cache_dir"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from . import build

        return getattr(build, name)
    msg = f"module {__name__!r} has no attribute {name!r}"
    raise AttributeError(msg)
