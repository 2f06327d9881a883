"""Where a result came from: package version, git commit, library versions, CPU and renderer.

The CPU and the renderer are part of it because closed-loop outcomes depend on them: SAPIEN
renders on the CPU through Mesa's llvmpipe, whose generated code follows the CPU's vector
width ("256 bits" with AVX2, "512 bits" with AVX-512), so two machines render slightly
different pixels and a policy can take a different action from them. The same seed,
checkpoint, code and platform give the same episodes; another platform gives a statistically
equivalent but not identical set.
"""

from __future__ import annotations

import os
import subprocess
from importlib import metadata
from pathlib import Path

#: files that runs write into the source tree (results, generated tables and plots): changing them
#: does not change what runs, so they do not make a commit '+dirty'
GENERATED_PATHS = ("leaderboard/results", "leaderboard/platforms", "leaderboard/table.md", "leaderboard/plots",
                   "leaderboard/README.md", "README.md")


#: the source folders, relative to the checkout, whose untracked (and not ignored) *.py files run too:
#: a new task or policy module is imported by the discovery loops without being committed
SOURCE_DIRS = ("maniskill_dda", "tasks", "baselines")


def git_commit(root: Path | None = None) -> str | None:
    """The commit of the source tree this package runs from (or of `root`), with '+dirty' if a tracked
    file other than the `GENERATED_PATHS` is modified or an untracked, not ignored *.py file lies in
    one of the `SOURCE_DIRS`; None outside a git checkout."""
    root = root or Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        excluded = [f":(exclude){p}" for p in GENERATED_PATHS]
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", *excluded],
                               cwd=root, capture_output=True, text=True, timeout=5).stdout.strip()
        if not dirty:
            # In a pathspec `*` also matches '/', so `tasks/*.py` covers every subfolder.
            sources = [f"{d}/*.py" for d in SOURCE_DIRS]
            dirty = subprocess.run(["git", "ls-files", "--others", "--exclude-standard", "--", *sources, *excluded],
                                   cwd=root, capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def loaded_commit() -> str | None:
    """The commit of the code this process runs: `git_commit()` as it was when this module was first
    imported, so that a long run which writes its result at the end names the code it loaded, not
    a checkout that moved on while it ran."""
    return _LOADED_COMMIT


def provenance() -> dict:
    """Versions and commit (`loaded_commit`) to store next to every artefact."""
    def version(name: str) -> str | None:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    return {
        "maniskill_dda": version("maniskill-dda"),
        "mani_skill": version("mani-skill"),
        "sapien": version("sapien"),
        "torch": version("torch"),
        "git_commit": loaded_commit(),
        "platform": platform(),
    }


#: environment variables that choose numerical code paths; a result records the ones that are set
KERNEL_SETTINGS = ("ATEN_CPU_CAPABILITY", "LP_NATIVE_VECTOR_WIDTH", "MKL_ENABLE_INSTRUCTIONS", "OPENBLAS_CORETYPE")


def platform() -> dict:
    """What outcomes depend on beyond the code: the CPU, torch's CPU kernel set and thread count, the
    renderer, and the kernel-selecting environment variables that are set (`KERNEL_SETTINGS`)."""
    return {"cpu": cpu_model(), "cpu_isa": cpu_isa(), "torch_cpu_capability": torch_cpu_capability(),
            "torch_num_threads": torch_num_threads(), "renderer": renderer(),
            "kernel_settings": {k: os.environ[k] for k in KERNEL_SETTINGS if k in os.environ}}


def torch_num_threads() -> int | None:
    """torch's intra-op thread count in this process: it sets how reductions are split, so 1 and 2 threads
    round differently (one `mdda demo` episode of 15 turned on it); None without torch."""
    try:
        import torch
    except ImportError:
        return None
    return torch.get_num_threads()


def cpu_isa() -> str | None:
    """The widest x86 vector extension the CPU has: 'avx512' (AVX-512 F, BW, VL, DQ), 'avx2', else 'other';
    None where /proc/cpuinfo is not readable. MKL and oneDNN pick their kernels by it, whatever torch's own
    kernel set is, and the same model name ('AMD EPYC') covers CPUs with and without AVX-512."""
    try:
        flags = next((line.split(":", 1)[1].split() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("flags")), None)
    except OSError:
        return None
    if flags is None:
        return None
    if {"avx512f", "avx512bw", "avx512vl", "avx512dq"} <= set(flags):
        return "avx512"
    return "avx2" if "avx2" in flags else "other"


def describe_platform(record: dict | None) -> str:
    """A `platform()` record as one line, e.g. 'AMD EPYC, torch AVX512, llvmpipe (LLVM 15.0.6, 512 bits)';
    'not recorded' for None. Records made before the kernel set was recorded give 'CPU, renderer'."""
    if not record:
        return "not recorded"
    parts = [record.get("cpu"), f"{record['cpu_isa']} CPU" if record.get("cpu_isa") else None,
             f"torch {record['torch_cpu_capability']}" if record.get("torch_cpu_capability") else None,
             f"{record['torch_num_threads']} torch thread(s)" if record.get("torch_num_threads") else None,
             record.get("renderer")]
    parts += [f"{k}={v}" for k, v in sorted((record.get("kernel_settings") or {}).items())]
    return ", ".join(str(p) for p in parts if p)


#: the fields of a `platform()` record that outcomes depend on
PLATFORM_FIELDS = ("cpu", "cpu_isa", "torch_cpu_capability", "torch_num_threads", "renderer", "kernel_settings")


def platform_differences(a: dict | None, b: dict | None, unrecorded_differs: bool = False) -> list[str]:
    """The fields in which two `platform()` records differ ('cpu_isa: 'avx2' vs 'avx512'', ...).

    A field that only one record has (an older record lacks the kernel fields) counts as a
    difference when `unrecorded_differs`, and is left out otherwise; so is everything when a
    record is missing."""
    if not a or not b:
        return ["platform: not recorded"] if unrecorded_differs else []
    out = []
    for k in PLATFORM_FIELDS:
        if k in a and k in b:
            if a[k] != b[k]:
                out.append(f"{k}: {a[k]!r} vs {b[k]!r}")
        elif unrecorded_differs and (k in a or k in b):
            out.append(f"{k}: {a.get(k, 'not recorded')!r} vs {b.get(k, 'not recorded')!r}")
    return out


def torch_cpu_capability() -> str | None:
    """The CPU kernel set torch dispatches to in this process ('AVX2', 'AVX512', ...); None without torch."""
    try:
        import torch
    except ImportError:
        return None
    return torch.backends.cpu.get_cpu_capability()


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux, else ``platform.processor()``)."""
    import platform as host

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return host.processor() or host.machine()


def renderer() -> str | None:
    """SAPIEN's render device, e.g. ``llvmpipe (LLVM 15.0.6, 256 bits)``; None if it cannot be queried."""
    try:
        import sapien

        summary = sapien.render.get_device_summary()
    except Exception:  # noqa: BLE001  (no renderer is a fact to record, not an error)
        return None
    for line in summary.splitlines():
        if line.strip().startswith("GPU:"):
            return line.split(":", 1)[1].strip()
    return summary.strip().splitlines()[0] if summary.strip() else None


_LOADED_COMMIT = git_commit()
