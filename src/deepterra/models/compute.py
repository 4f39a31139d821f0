"""How the nets compute on a CPU: training precision, and where large activations are allocated.

Precision: fp32, or bf16 autocast where the hardware does bf16 matrix maths natively.

``auto`` picks bf16 on a CPU with AMX-BF16 or AVX512-BF16 (Intel Xeon since Cooper Lake / Sapphire Rapids, AMD
Zen 4) and on a CUDA GPU that supports it — for the nets it speeds up (dense convolutions: the paper's CNNs, the
slip CNN, the TCN, the spectrogram CNN; measured in BENCHMARKS.md) — and fp32 elsewhere: on older AMD cores,
where bf16 would be emulated, and for the nets where casting costs more than it saves (the DNN, dtnet's depthwise
convolutions). Weights, optimizer state and the loss stay fp32; only the forward pass's matrix products and
convolutions run in bf16 (``torch.autocast``), and prediction always runs in fp32.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
from functools import lru_cache
from pathlib import Path

from ..errors import DeepterraError

PRECISIONS = ("auto", "fp32", "bf16")
#: /proc/cpuinfo flags that mean native bf16 matrix maths, with their names.
CPU_BF16_FLAGS = {"amx_bf16": "AMX-BF16", "avx512_bf16": "AVX512-BF16"}


@lru_cache(maxsize=1)
def cpu_bf16() -> str | None:
    """The instruction set that gives this CPU native bf16 (AMX-BF16 first), or None (also where unknown)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    flags = set(next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), []))
    return next((name for flag, name in CPU_BF16_FLAGS.items() if flag in flags), None)


def resolve_precision(precision: str, device: str = "cpu", pays: bool = True) -> str:
    """``fp32`` or ``bf16`` for ``--precision`` on ``device``, for a net where bf16 ``pays`` (or not); bf16 where
    it is not native is refused."""
    if precision not in PRECISIONS:
        raise DeepterraError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}", parameter="precision")
    if precision == "fp32":
        return precision
    if device == "cuda":
        import torch

        native, missing = torch.cuda.is_available() and torch.cuda.is_bf16_supported(), "a GPU with bf16 support"
    else:
        native, missing = (
            cpu_bf16() is not None,
            "AMX-BF16 or AVX512-BF16 (no amx_bf16 or avx512_bf16 flag in /proc/cpuinfo)",
        )
    if precision == "auto":
        return "bf16" if native and pays else "fp32"
    if not native:
        raise DeepterraError(
            f"precision bf16: this {'GPU' if device == 'cuda' else 'CPU'} lacks {missing}; use fp32 (or auto)",
            parameter="precision",
        )
    return precision


# -- allocations ---------------------------------------------------------------------------------------------

# glibc's mallopt parameters and their defaults (malloc.h).
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
_DEFAULT_TRIM, _DEFAULT_MMAP_MAX = 128 * 1024, 65536


@lru_cache(maxsize=1)
def _glibc():
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        return libc if libc is not None and hasattr(libc, "mallopt") and hasattr(libc, "gnu_get_libc_version") else None
    except OSError:
        return None


@contextlib.contextmanager
def heap_allocations(keep: bool = True):
    """While training: large blocks from the heap, kept for reuse, instead of a fresh mmap per tensor (``keep``
    False: glibc's defaults, for temporaries whose sizes change every batch and would fragment the kept heap).

    glibc serves every block over 32 MiB with mmap and returns it on free, so each batch's activations
    (100 MB for CNN1) arrive as new pages the kernel must fault in and zero, which slows training
    (BENCHMARKS.md, "Training speed"). PyTorch has no
    caching allocator on CPU; glibc's own knobs give one. Restored to glibc's defaults afterwards; elsewhere
    than glibc (macOS, musl) nothing changes."""
    libc = _glibc()
    if libc is None or not keep:
        yield
        return
    libc.mallopt(_M_MMAP_MAX, 0)
    libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)
    try:
        yield
    finally:
        libc.mallopt(_M_MMAP_MAX, _DEFAULT_MMAP_MAX)
        libc.mallopt(_M_TRIM_THRESHOLD, _DEFAULT_TRIM)
