"""One set of torch CPU kernels for every `mdda` command, so that outcomes match across CPU kinds.

torch picks its vectorised CPU kernels once per process, at the first operation that needs
them: AVX-512 where the CPU has it, else AVX2. The two round differently, and a closed-loop
episode can turn on one rounding: the committed 3D Diffuser Actor checkpoint, evaluated on
the 15 `mdda demo` episodes on an AVX-512 machine, reproduced 14 of the outcomes an AVX2
machine recorded with the machine's own kernels and all 15 with ``ATEN_CPU_CAPABILITY=avx2``
(changing Mesa's llvmpipe vector width with ``LP_NATIVE_VECTOR_WIDTH=256`` changed none).

So `mdda` pins ``ATEN_CPU_CAPABILITY=avx2`` (`pin_cpu_kernels`) before torch chooses, unless
the user set ``ATEN_CPU_CAPABILITY`` or ``MDDA_NATIVE_KERNELS=1``. Spawned workers inherit it.
The kernel set that ran is recorded in every result (`maniskill_dda.provenance.platform`).
Python users who want the same outcomes call `pin_cpu_kernels()` before their first torch
operation.
"""

from __future__ import annotations

import os

__all__ = ["PINNED_CAPABILITY", "NATIVE_KERNELS_ENV", "pin_cpu_kernels"]

#: the value of ATEN_CPU_CAPABILITY that `mdda` sets: every x86-64 CPU this project runs on has AVX2
PINNED_CAPABILITY = "avx2"
#: set to 1 to let torch use the machine's own best kernels (faster on some CPUs, other outcomes)
NATIVE_KERNELS_ENV = "MDDA_NATIVE_KERNELS"


def pin_cpu_kernels() -> str:
    """Pin torch to the AVX2 kernels unless the user chose (``ATEN_CPU_CAPABILITY`` or
    ``MDDA_NATIVE_KERNELS=1``); returns the capability torch now runs ('AVX2', 'AVX512', ...).

    If torch had already chosen before this call (a caller that ran torch code first, such as a
    notebook or a test calling `maniskill_dda.cli.main`), the pin cannot take effect: the
    variable is removed again, so that the recorded settings stay true, and the kernel set that
    torch runs is what results record.
    """
    import torch

    from maniskill_dda.provenance import cpu_isa

    if os.environ.get(NATIVE_KERNELS_ENV) == "1" or "ATEN_CPU_CAPABILITY" in os.environ:
        return torch.backends.cpu.get_cpu_capability()
    os.environ["ATEN_CPU_CAPABILITY"] = PINNED_CAPABILITY
    capability = torch.backends.cpu.get_cpu_capability()
    if capability != PINNED_CAPABILITY.upper() and cpu_isa() in ("avx2", "avx512"):
        del os.environ["ATEN_CPU_CAPABILITY"]
    return capability
