"""The precision and thread choices of objmap.runtime: by capability, never by what one machine did."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest
import torch

from objmap import runtime
from objmap.tracking.objects import ObjectEstimator, ObjectEstimatorConfig


@pytest.fixture
def cpu_bf16(monkeypatch):
    """Pretend the CPU has (``True``) or lacks (``False``) native bfloat16: AVX512-BF16 and AMX flags."""

    def set_native(avx512_bf16: bool, amx: bool = False) -> None:
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16, raising=False)
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx, raising=False)

    return set_native


@pytest.mark.parametrize(
    ("avx512_bf16", "amx", "native"), [(False, False, False), (True, False, True), (False, True, True)]
)
def test_native_bf16_follows_the_cpu_flags(cpu_bf16, avx512_bf16, amx, native):
    cpu_bf16(avx512_bf16, amx)
    assert runtime.native_bf16("cpu") is native
    assert runtime.resolve_autocast("auto", "cpu") == ("bf16" if native else "none")
    # forced settings are kept whatever the machine
    assert runtime.resolve_autocast("bf16", "cpu") == "bf16"
    assert runtime.resolve_autocast("none", "cpu") == "none"


def test_native_bf16_on_cuda_needs_ampere(monkeypatch):
    """Compute capability 8.0 and up; a T4 (7.5), where torch.cuda.is_bf16_supported() says yes (emulated), no."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    monkeypatch.setattr(torch.version, "hip", None)
    for cap, supported in (((8, 0), True), ((9, 0), True), ((7, 5), False)):
        monkeypatch.setattr(torch.cuda, "get_device_capability", lambda d=None, c=cap: c)
        assert runtime.native_bf16("cuda") is supported
        assert runtime.resolve_autocast("auto", "cuda:0") == ("bf16" if supported else "none")
    assert runtime.native_bf16("meta") is False


def test_bad_autocast_is_named():
    with pytest.raises(ValueError, match="autocast: expected one of auto, bf16, none, got 'fp8'"):
        runtime.resolve_autocast("fp8")
    with pytest.raises(ValueError, match="f0_autocast: expected one of auto, bf16, none"):
        ObjectEstimatorConfig(f0_autocast="bfloat16")


@pytest.mark.parametrize("native", [False, True])
def test_trainer_precision_auto(cpu_bf16, monkeypatch, native):
    cpu_bf16(native)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    want = "bf16-mixed" if native else "32-true"
    assert runtime.resolve_trainer_precision("auto", "auto") == want
    assert runtime.resolve_trainer_precision("auto", "cpu") == want
    assert runtime.resolve_trainer_precision("16-mixed", "cpu") == "16-mixed"  # explicit: untouched
    assert runtime.resolve_trainer_precision("bf16-mixed", "cpu") == "bf16-mixed"
    assert runtime.resolve_trainer_precision(32, "cpu") == "32"
    with pytest.raises(ValueError, match="trainer.precision: expected one of auto, 32-true"):
        runtime.resolve_trainer_precision("fp7", "cpu")


def test_trainer_precision_auto_on_a_gpu_without_bf16(cpu_bf16, monkeypatch):
    cpu_bf16(True)  # the CPU's flags do not decide for a GPU run
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.version, "hip", None)
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda d=None: (7, 0))
    assert runtime.resolve_trainer_precision("auto", "gpu") == "32-true"
    assert runtime.resolve_trainer_precision("auto", "cpu") == "bf16-mixed"


@pytest.mark.parametrize("native", [False, True])
def test_the_estimator_resolves_its_autocast_for_its_device(cpu_bf16, native):
    from objmap.networks.completion import CompletionNet
    from objmap.networks.deepsdf import DeepSDF
    from objmap.networks.nocs import NocsNet

    cpu_bf16(native)
    est = ObjectEstimator(NocsNet(), DeepSDF(), CompletionNet(), ObjectEstimatorConfig())
    assert est.f0_autocast == ("bf16" if native else "none")
    forced = ObjectEstimator(NocsNet(), DeepSDF(), CompletionNet(), ObjectEstimatorConfig(f0_autocast="bf16"))
    assert forced.f0_autocast == "bf16"


def test_threads_are_capped_by_the_cgroup_quota(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(runtime.os, "sched_getaffinity", lambda pid: set(range(8)), raising=False)
    monkeypatch.setattr(runtime, "_cgroup_quota", lambda: 1.5)
    assert runtime.available_cpus() == 2
    monkeypatch.setattr(runtime, "_DEFAULT_THREADS", 8)
    assert runtime.resolve_threads("auto") == 2
    monkeypatch.setattr(runtime, "_cgroup_quota", lambda: None)
    assert runtime.available_cpus() == 8 and runtime.resolve_threads(None) == 8
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # the user's own choice wins
    assert runtime.resolve_threads("auto") == 1
    assert runtime.resolve_threads(3) == 3
    with pytest.raises(ValueError, match="threads: expected 'auto' or an integer >= 1, got 0"):
        runtime.resolve_threads(0)


def test_cgroup_quota_is_read_from_cpu_max(tmp_path, monkeypatch):
    cg = tmp_path / "cpu.max"
    cg.write_text("150000 100000\n")
    real = runtime.Path

    def fake(p, *a):
        return real(cg) if str(p) == "/sys/fs/cgroup/cpu.max" else real(tmp_path / "absent")

    monkeypatch.setattr(runtime, "Path", fake)
    assert runtime._cgroup_quota() == pytest.approx(1.5)
    cg.write_text("max 100000\n")
    assert runtime._cgroup_quota() is None


def test_describe_names_the_machine_and_the_choices():
    d = runtime.describe("cpu", f0_autocast="none")
    assert d["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert d["threads"] == torch.get_num_threads() and d["f0_autocast"] == "none"
    assert isinstance(d["native_bf16"], bool) and d["cpu"]


def test_resolve_device():
    assert runtime.resolve_device("cpu") == torch.device("cpu")
    assert runtime.resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="torch sees no CUDA device"):
            runtime.resolve_device("cuda")
    with pytest.raises(ValueError, match="device: expected auto, cpu or cuda"):
        runtime.resolve_device("gpu0")


_HEAP_PROBE = r"""
import sys
import numpy as np
from objmap import runtime

def in_heap(a):
    addr = a.ctypes.data
    for line in open("/proc/self/maps"):
        if line.rstrip().endswith("[heap]"):
            lo, hi = (int(x, 16) for x in line.split()[0].split("-"))
            if lo <= addr < hi:
                return True
    return False

before = in_heap(np.ones(2**23))  # 64 MiB: above glibc's largest mmap threshold
choice = runtime.keep_freed_memory()
after = in_heap(np.ones(2**23))
print(before, choice, after, runtime.describe("cpu")["malloc"])
"""


@pytest.mark.skipif(
    not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc's allocator only"
)
@pytest.mark.parametrize(
    ("env", "expected"), [("heap", "False heap True heap"), ("system", "False system False system")]
)
def test_keep_freed_memory_serves_large_blocks_from_the_heap(env, expected):
    """A 64 MiB array is mapped on its own by default and lies in the process's [heap] once the allocator keeps
    freed memory (``/proc/self/maps``), unless ``OBJMAP_MALLOC=system``."""
    out = subprocess.run(
        [sys.executable, "-c", _HEAP_PROBE], env={**os.environ, runtime.MALLOC_ENV: env},
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert out.stdout.strip() == expected


def test_keep_freed_memory_refuses_an_unknown_setting(monkeypatch):
    monkeypatch.setenv(runtime.MALLOC_ENV, "tcmalloc")
    with pytest.raises(ValueError, match="OBJMAP_MALLOC: expected 'heap' or 'system', got 'tcmalloc'"):
        runtime.keep_freed_memory()


_CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 1
model name\t: AMD EPYC
flags\t\t: fpu avx2

processor\t: 1
vendor_id\t: AuthenticAMD
cpu family\t: 26
model\t\t: 2
model name\t: Other CPU
"""


def test_cpu_name_gives_family_and_model_of_the_first_processor():
    assert runtime.cpu_name(_CPUINFO) == "AMD EPYC (family 25, model 1)"
    # no family/model lines (e.g. some ARM kernels): the bare name
    assert runtime.cpu_name("processor\t: 0\nmodel name\t: Neoverse\n") == "Neoverse"
    # no model name at all: platform's answer, never empty
    assert runtime.cpu_name("processor\t: 0\nBogoMIPS\t: 50\n")
