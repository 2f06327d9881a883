"""`mdda` pins torch's CPU kernels to AVX2 so that outcomes match across CPU kinds, and results say so."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from maniskill_dda.kernels import NATIVE_KERNELS_ENV, PINNED_CAPABILITY
from maniskill_dda.provenance import cpu_isa

ROOT = Path(__file__).resolve().parents[1]
PIN = "from maniskill_dda.kernels import pin_cpu_kernels; print(pin_cpu_kernels())"


def _python(code: str, **env: str | None) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k not in ("ATEN_CPU_CAPABILITY", NATIVE_KERNELS_ENV)}
    full.update({k: v for k, v in env.items() if v is not None})
    return subprocess.run([sys.executable, "-c", code], env=full, capture_output=True, text=True, check=True)


def _has_avx2() -> bool:
    return cpu_isa() in ("avx2", "avx512")


@pytest.mark.skipif(not _has_avx2(), reason="this CPU has no AVX2")
def test_pin_chooses_avx2_unless_the_user_chose():
    assert _python(PIN).stdout.split()[-1] == PINNED_CAPABILITY.upper()
    native = _python("import torch; print(torch.backends.cpu.get_cpu_capability())").stdout.split()[-1]
    assert _python(PIN, **{NATIVE_KERNELS_ENV: "1"}).stdout.split()[-1] == native
    assert _python(PIN, ATEN_CPU_CAPABILITY="default").stdout.split()[-1] == "DEFAULT"  # the user's choice stands


@pytest.mark.skipif(not _has_avx2(), reason="this CPU has no AVX2")
def test_a_pin_that_comes_too_late_leaves_no_false_record():
    code = ("import os, torch; first = torch.backends.cpu.get_cpu_capability(); " + PIN.replace("; print", "; x =")
            + "; print(first, x, os.environ.get('ATEN_CPU_CAPABILITY'))")
    proc = _python(code)
    first, after, env = proc.stdout.split()[-3:]
    assert after == first
    if first != "AVX2":  # torch had chosen AVX-512: the pin could not apply, and no setting claims it did
        assert env == "None"
    else:
        assert env == "avx2"


@pytest.mark.skipif(not _has_avx2(), reason="this CPU has no AVX2")
def test_an_mdda_evaluation_runs_and_records_the_pinned_kernels(tmp_path):
    out = tmp_path / "oracle.json"
    env = {k: v for k, v in os.environ.items() if k not in ("ATEN_CPU_CAPABILITY", NATIVE_KERNELS_ENV)}
    subprocess.run([sys.executable, "-m", "maniskill_dda.cli", "eval", "--policy", "oracle", "--task",
                    "RLB-SlideBlock-v1", "--episodes", "1", "--out", str(out)], env=env, cwd=ROOT, check=True,
                   capture_output=True, text=True)
    platform = json.loads(out.read_text())["provenance"]["platform"]
    assert platform["torch_cpu_capability"] == "AVX2"
    assert platform["kernel_settings"]["ATEN_CPU_CAPABILITY"] == PINNED_CAPABILITY
