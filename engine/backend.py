"""Taichi initialisation: once per process, the backend picked from an explicit list.

``ti.init(arch=ti.gpu)`` crashes on machines with neither a GPU nor a display, so the
backend is chosen from an explicit list and CPU is the default.
"""

from __future__ import annotations

import contextlib
import io
import os

from maps.errors import InputError

_STATE: dict = {"arch": None}


class BackendUnavailable(InputError):
    """The Taichi backend asked for does not exist on this machine."""


_CHOICES = ("cpu", "cuda", "vulkan", "auto")


def init_taichi(arch: str = "cpu", *, quiet: bool = True) -> str:
    """Initialise Taichi once and return the name of the backend in use.

    Args:
        arch: "cpu" (default), "cuda", "vulkan", or "auto" (cuda, then vulkan, then cpu).
        quiet: keep Taichi's banner and info logs off.

    A second call returns the backend already chosen (Taichi is initialised once per
    process); asking for a different explicit backend then is an error.
    """
    if arch not in _CHOICES:
        raise ValueError(f"arch must be one of {', '.join(_CHOICES)}, got {arch!r}")
    if _STATE["arch"] is not None:
        if arch not in ("auto", _STATE["arch"]):
            raise RuntimeError(
                f"Taichi is already initialised on {_STATE['arch']}; cannot switch to {arch}")
        return _STATE["arch"]
    if quiet:
        os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")  # the import banner
    import taichi as ti

    candidates = ["cuda", "vulkan", "cpu"] if arch == "auto" else [arch]
    last_error: Exception | None = None
    for name in candidates:
        try:
            with contextlib.redirect_stdout(io.StringIO()) if quiet else contextlib.nullcontext():
                ti.init(arch=getattr(ti, name), offline_cache=True, log_level=ti.WARN,
                        default_fp=ti.f64, random_seed=0)
        except Exception as exc:  # noqa: BLE001 - a missing backend raises many kinds
            last_error = exc
            continue
        got = _arch_name(ti)
        if got != name:
            # Taichi fell back silently (no such device); try the next candidate
            ti.reset()
            continue
        _STATE["arch"] = got
        return got
    raise BackendUnavailable(
        f"--arch {arch}: no Taichi backend among {', '.join(candidates)} could start on this "
        f"machine (use --arch cpu or auto)" + (f": {last_error}" if last_error else ""))


def current_arch() -> str:
    """The backend Taichi runs on now ("cpu", "cuda", "vulkan", ...), whoever started it."""
    if _STATE["arch"] is not None:
        return _STATE["arch"]
    import taichi as ti

    return _arch_name(ti)


def _arch_name(ti) -> str:
    """Taichi's current arch as a backend name (the CPU archs x64/arm64 are "cpu")."""
    got = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
    return "cpu" if got in ("x64", "arm64") else got
