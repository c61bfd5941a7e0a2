"""What precision a run's matrix products really run at, and the machine facts recorded with it.

One capability probe decides everything bfloat16 on the CPU: :func:`implicit_bf16_rounds`
multiplies one small product under oneDNN's bfloat16 precision for float32 matmuls and checks
that the result is the bfloat16-rounded product, not the float32 one. torch's own flag
(``torch.ops.mkldnn._is_mkldnn_bf16_supported``) is true on any AVX512 CPU, where oneDNN then
computes float32 without saying so; the probe looks at what the hardware returns instead.

- :func:`resolve_matmul_dtype` turns ``Config.matmul_dtype`` ``auto`` into ``bfloat16`` where
  the probe passes (and on CUDA GPUs of compute capability 8.0 or higher), ``float32``
  elsewhere.
- :func:`precision_mode` names what a resolved dtype runs as on a device: ``float32``,
  ``bf16-implicit`` (oneDNN rounds the float32 operands while it packs them; only where the
  probe passes) or ``bf16-explicit`` (real bfloat16 casts of weights and activations: CUDA,
  and CPUs where the probe fails).
- :func:`announce_precision` says once per process when ``bfloat16`` asked for on a CPU
  runs the explicit casts, and what that costs.
- :func:`hardware_record` is what config.json records of the machine: the CPU model and its
  relevant flags (or the CUDA device's name and capability) and the torch thread count.
"""

from __future__ import annotations

import contextlib
import functools
import platform
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

#: The precision modes a run can record (config.json ``precision_mode``).
PRECISION_MODES = ("float32", "bf16-implicit", "bf16-explicit")

#: CPU flags that decide how fast (and whether) bfloat16 and float32 products run, recorded
#: with every run: x86 (/proc/cpuinfo ``flags``) and arm64 (``Features``).
RELEVANT_CPU_FLAGS = (
    "avx2", "fma", "avx512f", "avx512_bf16", "avx512_fp16", "avx512_vnni",
    "amx_bf16", "amx_tile", "amx_int8", "avx_vnni",
    "asimd", "bf16", "sve", "sve2", "i8mm",
)  # fmt: skip


@contextlib.contextmanager
def onednn_bf16(enabled: bool = True) -> Iterator[None]:
    """Float32 matmuls at oneDNN's bfloat16 precision inside the block (when ``enabled``)."""
    if not enabled:
        yield
        return
    matmul = torch.backends.mkldnn.matmul  # type: ignore[attr-defined]
    previous = matmul.fp32_precision
    matmul.fp32_precision = "bf16"
    try:
        yield
    finally:
        matmul.fp32_precision = previous


def probe_operands() -> tuple[torch.Tensor, torch.Tensor]:
    """The probe's product: ``[2, 32, 48] @ [2, 48, 32]`` of fixed normal draws, whose inputs
    are not representable in bfloat16 (each loses ~8 of its 24 significant bits)."""
    g = torch.Generator().manual_seed(12345)
    return torch.randn(2, 32, 48, generator=g), torch.randn(2, 48, 32, generator=g)


def rounds_to_bfloat16(out: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> bool:
    """Whether ``out`` is ``a @ b`` of bfloat16-rounded inputs rather than the float32 one:
    ``out`` differs from the float32 product, and lies at least 10x closer to the product of
    the rounded inputs (accumulated in float32) than the float32 product does."""
    full = torch.bmm(a, b)
    rounded = torch.bmm(a.bfloat16().float(), b.bfloat16().float())
    if torch.equal(out, full):
        return False
    gap = float((full - rounded).abs().max())
    return float((out - rounded).abs().max()) <= 0.1 * gap


@functools.cache
def implicit_bf16_rounds() -> bool:
    """The capability probe: whether float32 matmuls on this CPU really round to bfloat16
    under oneDNN's bfloat16 precision (``torch.backends.mkldnn.matmul.fp32_precision =
    "bf16"``), so that the implicit mode computes bfloat16 and not float32.

    True only on CPUs whose oneDNN has bfloat16 kernels (AMX or AVX512-BF16 in practice);
    False on AVX2 and AVX512F-only x86 CPUs, on torch builds without the setting (< 2.9) or
    without oneDNN, and wherever the product raises. Cached: one product per process.
    """
    try:
        _ = torch.backends.mkldnn.matmul.fp32_precision  # type: ignore[attr-defined]
        if not torch.backends.mkldnn.is_available():
            return False
        a, b = probe_operands()
        with onednn_bf16():
            out = torch.bmm(a, b)
        return rounds_to_bfloat16(out, a, b)
    except (AttributeError, RuntimeError):
        return False


def resolve_matmul_dtype(name: str, device: torch.device) -> str:
    """``Config.matmul_dtype`` as run on ``device``: ``auto`` is bfloat16 on a CPU where
    :func:`implicit_bf16_rounds` passes and on CUDA GPUs of compute capability 8.0 or higher
    (bfloat16 tensor cores), float32 elsewhere (where bfloat16 would be slower than float32);
    other values are kept."""
    if name != "auto":
        return name
    if device.type == "cuda":
        return "bfloat16" if torch.cuda.get_device_capability(device) >= (8, 0) else "float32"
    if device.type == "cpu" and implicit_bf16_rounds():
        return "bfloat16"
    return "float32"


def precision_mode(matmul_dtype: str, device: torch.device) -> str:
    """What a resolved ``matmul_dtype`` runs as on ``device`` (one of :data:`PRECISION_MODES`):
    ``float32``; ``bf16-implicit`` on a CPU where :func:`implicit_bf16_rounds` passes;
    ``bf16-explicit`` elsewhere (CUDA, and CPUs where oneDNN would compute float32)."""
    if matmul_dtype == "auto":
        raise ValueError("resolve 'auto' first (resolve_matmul_dtype)")
    if matmul_dtype == "float32":
        return "float32"
    if matmul_dtype != "bfloat16":
        raise ValueError(f"unknown matmul_dtype {matmul_dtype!r}")
    if device.type == "cpu" and implicit_bf16_rounds():
        return "bf16-implicit"
    return "bf16-explicit"


class ExplicitBfloat16Notice(UserWarning):
    """bfloat16 asked for on a CPU whose oneDNN would compute float32: the run casts."""


_announced = False


def announce_precision(mode: str, device: torch.device) -> None:
    """Say once per process that ``bf16-explicit`` on a CPU is real bfloat16 casts (slow:
    without bfloat16 units they run in software, measured ~35x slower than float32 on an AVX2
    CPU, docs/performance.md), because oneDNN's implicit mode would compute float32 here."""
    global _announced
    if _announced or mode != "bf16-explicit" or device.type != "cpu":
        return
    _announced = True
    warnings.warn(
        "this CPU has no bfloat16 units that oneDNN uses (its implicit mode would compute "
        "float32), so --matmul-dtype bfloat16 runs explicit bfloat16 casts: real bfloat16 "
        "rounding, but much slower than float32 here; config.json records 'bf16-explicit'",
        ExplicitBfloat16Notice,
        stacklevel=3,
    )


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of Linux's /proc/cpuinfo ({} elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {}
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def cpu_record() -> dict[str, Any]:
    """The CPU's model, architecture and :data:`RELEVANT_CPU_FLAGS` it has, torch's SIMD
    capability, and the probe's answer."""
    info = _cpuinfo()
    flags = set((info.get("flags") or info.get("Features") or "").split())
    model = info.get("model name") or info.get("Model") or platform.processor() or "unknown"
    try:
        capability = str(torch.backends.cpu.get_cpu_capability())
    except (AttributeError, RuntimeError):
        capability = "unknown"
    return {
        "model": model,
        "arch": platform.machine(),
        "flags": [f for f in RELEVANT_CPU_FLAGS if f in flags],
        "torch_capability": capability,
        "implicit_bf16_rounds": implicit_bf16_rounds(),
    }


def hardware_record(device: torch.device) -> dict[str, Any]:
    """What config.json records of the machine a run ran on: the device, the CPU
    (:func:`cpu_record`), the CUDA device's name and compute capability where the run is on
    one, and torch's intra-op thread count."""
    record: dict[str, Any] = {"device": str(device), "cpu": cpu_record()}
    if device.type == "cuda":
        major, minor = torch.cuda.get_device_capability(device)
        record["cuda"] = {
            "name": torch.cuda.get_device_name(device),
            "capability": f"{major}.{minor}",
        }
    record["torch_threads"] = torch.get_num_threads()
    return record
