"""Process-wide Taichi initialisation guard.

Taichi has one global runtime per process; re-initialising it destroys every field.  The fluid
library therefore initialises it once, on the first solver construction, and refuses a second
solver on a different arch instead of silently resetting the runtime.
"""

from __future__ import annotations

import taichi as ti

_DEVICES = {"cpu": ti.cpu, "cuda": ti.cuda}
_arch: object | None = None


def ensure_taichi(device: str) -> object:
    """Initialise Taichi for ``device`` ("cpu" or "cuda") once; return the arch in use."""
    global _arch
    if device not in _DEVICES:
        raise ValueError(f"device must be one of {sorted(_DEVICES)}, got {device!r}")
    want = _DEVICES[device]
    from taichi.lang import impl

    prog = getattr(impl.get_runtime(), "prog", None)
    if prog is not None:
        current = impl.current_cfg().arch
        if current != want:
            raise ValueError(
                f"taichi is already initialised on {current} in this process; fluid was asked "
                f"for device={device!r}. Use device matching the existing runtime or initialise "
                "taichi only once per process."
            )
        _arch = current
        return current
    # Default thread count on CPU (all cores); f32 everywhere for speed.
    ti.init(arch=want, default_fp=ti.f32, default_ip=ti.i32, offline_cache=True,
            log_level=ti.WARN)
    current = impl.current_cfg().arch
    if current != want:
        raise ValueError(
            f"device={device!r} was requested but taichi fell back to {current} "
            "(is a CUDA GPU available?)"
        )
    _arch = current
    return current
