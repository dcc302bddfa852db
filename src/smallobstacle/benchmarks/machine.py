"""The machine a benchmark ran on: CPU model, cores and the 8-bit dot-product extensions
(AVX-512 VNNI, AVX-VNNI) that onnxruntime's INT8 kernels use, as ``lscpu`` shows them."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_info() -> dict:
    """``{"model", "cores", "avx512_vnni", "avx_vnni"}`` from ``/proc/cpuinfo`` (Linux);
    elsewhere the model is ``platform.processor()`` and the flags are None (unknown)."""
    model, flags = platform.processor() or platform.machine(), None
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name" and model in ("", platform.machine()):
            model = value.strip()
        elif key.strip() == "flags" and flags is None:
            flags = set(value.split())
    return {"model": model, "cores": os.cpu_count(),
            "avx512_vnni": None if flags is None else "avx512_vnni" in flags,
            "avx_vnni": None if flags is None else "avx_vnni" in flags}
