"""Mixed precision: which arithmetic a run uses (``auto | bf16 | fp32``) and the autocast region for it.

``auto`` means bf16 where the hardware has native bf16 arithmetic -- a CUDA device that supports it, or a
CPU with AMX-BF16 or AVX512-BF16 (issue 12 measured 2.3x on the SplitNet encoder with AMX) -- and fp32
elsewhere, where bf16 would only be emulated and slower. An explicit ``bf16`` is honoured on any
hardware. Callers keep their losses in fp32 (``autonav.auxiliary.losses`` upcasts), and
:func:`fp32_modules` keeps chosen layers (GroupNorm by default) in fp32 inside the region, because CPU
autocast would otherwise run them in bf16. The GRU stays fp32 by itself: autocast leaves RNNs alone on
the CPU.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path

import torch
from torch import nn

PRECISIONS = ("auto", "bf16", "fp32")
"""Names a config or flag may give."""

_BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")
"""``/proc/cpuinfo`` flags of native bf16 arithmetic (oneDNN's bf16 kernels use them)."""


def check_precision(name: str, field: str = "precision") -> str:
    """Return ``name`` if it is a known precision, else raise ValueError naming ``field`` and the choices."""
    if name not in PRECISIONS:
        raise ValueError(f"{field}: expected one of {', '.join(PRECISIONS)}, got {name!r}")
    return name


@lru_cache(maxsize=1)
def cpu_has_bf16() -> bool:
    """True when the CPU has native bf16 (AMX-BF16 or AVX512-BF16) and oneDNN is available to use it.

    ``torch.backends.cpu.get_cpu_capability()`` reports only the vector ISA (``AVX512`` here, with or
    without the bf16 extension), so the kernel's flags in ``/proc/cpuinfo`` decide; off Linux this is False.
    """
    if not torch.backends.mkldnn.is_available():
        return False
    if not torch.backends.cpu.get_cpu_capability().startswith("AVX512"):  # ATen's own bf16 vector ops
        return False
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), [])
    return any(flag in flags for flag in _BF16_CPU_FLAGS)


def device_has_bf16(device: torch.device | str = "cpu") -> bool:
    """Native bf16 on ``device``: :func:`cpu_has_bf16` for the CPU, ``is_bf16_supported`` for CUDA."""
    kind = torch.device(device).type
    if kind == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    return kind == "cpu" and cpu_has_bf16()


def resolve_precision(name: str, device: torch.device | str = "cpu") -> str:
    """``auto`` -> ``bf16`` or ``fp32`` for ``device`` (module docstring); ``bf16``/``fp32`` unchanged."""
    check_precision(name)
    if name != "auto":
        return name
    return "bf16" if device_has_bf16(device) else "fp32"


def autocast_context(precision: str, device: torch.device | str = "cpu") -> contextlib.AbstractContextManager[None]:
    """The region a forward (and its backward) runs in: bf16 autocast on ``device``'s type, or nothing.

    ``precision`` may be ``auto`` (resolved for ``device``). Backward needs no region of its own:
    autograd replays each op in the dtype its forward used.
    """
    if resolve_precision(precision, device) == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)


def _to_fp32(_: nn.Module, args: tuple[object, ...]) -> tuple[object, ...]:
    return tuple(a.float() if isinstance(a, torch.Tensor) and a.is_floating_point() else a for a in args)


@contextlib.contextmanager
def fp32_modules(*modules: nn.Module, types: tuple[type[nn.Module], ...] = (nn.GroupNorm,)) -> Iterator[None]:
    """Within the block, every submodule of ``modules`` of one of ``types`` gets fp32 inputs.

    CPU autocast has no fp32 rule for ``group_norm`` (CUDA's has), so a bf16 input would stay bf16; a
    forward pre-hook upcasts it, the fp32 weights then give an fp32 output, and the next conv casts back
    to bf16. The hooks are removed on exit, so a model handed on afterwards carries none. On fp32
    inputs the hook is a no-op (``Tensor.float`` returns the tensor itself).
    """
    handles = [m.register_forward_pre_hook(_to_fp32) for root in modules for m in root.modules()
               if isinstance(m, types)]
    try:
        yield
    finally:
        for handle in handles:
            handle.remove()
