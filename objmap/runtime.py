r"""What the machine at hand runs well: reduced precision and the thread count, chosen by capability.

bfloat16 autocast is about 3.6x faster than float32 for the project's MLPs on a CPU with native bfloat16
instructions (AVX512-BF16 or AMX) and far slower where the CPU emulates it: on a 2-core AMD EPYC with AVX2
only, the mapper's coarse solve took 8.5 s an object under bf16 against 0.31 s in float32
(``bench/bench_precision.py`` compares both side by side on the machine it runs on). So nothing here is
hard-coded for one machine: every ``"auto"`` setting asks :func:`native_bf16`.

- :func:`native_bf16` — a device runs bfloat16 natively: a CUDA device that supports it
  (``torch.cuda.is_bf16_supported``), a CPU with AVX512-BF16 or AMX tiles (torch's own cpuinfo checks).
- :func:`resolve_autocast` — ``"auto" | "bf16" | "none"`` to ``"bf16" | "none"`` for one device (the mapper's
  :math:`F_0` under autocast in coarse estimation).
- :func:`resolve_trainer_precision` — Lightning's ``precision``: ``"auto"`` becomes ``"bf16-mixed"`` where
  bfloat16 is native on the accelerator that will train, ``"32-true"`` elsewhere; other values pass through.
- :func:`available_cpus` / :func:`resolve_threads` — the CPUs this process may really use (affinity and a
  cgroup CPU quota, which torch's default of one thread per physical core ignores: more threads than the
  quota allows are slower, not faster).
- :func:`describe` — the machine and the choices, for ``timing.json`` and the logs.
- :func:`rss_mb` / :func:`peak_rss_mb` — the process's resident memory now and at its peak (long runs).
- :func:`keep_freed_memory` — glibc's allocator told to reuse freed memory instead of mapping and unmapping
  every large block (every command of objmap calls it first, through :func:`objmap.cli.run_main`).

This module imports nothing of the project's, so every stage may use it.
"""

from __future__ import annotations

import ctypes
import math
import os
import platform
import sys
from pathlib import Path

import torch

__all__ = [
    "AUTOCAST_CHOICES",
    "TRAINER_PRECISIONS",
    "available_cpus",
    "cpu_name",
    "describe",
    "keep_freed_memory",
    "native_bf16",
    "peak_rss_mb",
    "resolve_autocast",
    "resolve_device",
    "resolve_threads",
    "resolve_trainer_precision",
    "rss_mb",
]

MALLOC_ENV = "OBJMAP_MALLOC"
"""``heap`` (the default): :func:`keep_freed_memory` applies; ``system``: the C library's own settings."""

_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4  # glibc's mallopt parameters (malloc.h)
_TRIM_THRESHOLD = 1 << 30  # free memory at the top of the heap returned to the system beyond 1 GiB
_malloc = "system"  # what keep_freed_memory chose (describe's "malloc")

#: torch's own thread count when this module was imported (before anything lowered it)
_DEFAULT_THREADS = torch.get_num_threads()

#: Lightning's ``precision`` values, and ``auto`` (checked before a Trainer is built: one clear line)
TRAINER_PRECISIONS = (
    "auto", "32-true", "bf16-mixed", "16-mixed", "bf16-true", "16-true", "64-true",
    "transformer-engine", "transformer-engine-float16", "64", "32", "16", "bf16",
)  # fmt: skip

#: The values of an autocast setting (``mapper.estimator.f0_autocast``).
AUTOCAST_CHOICES = ("auto", "bf16", "none")


def _cpu_flag(name: str) -> bool:
    fn = getattr(torch.cpu, name, None) or getattr(getattr(torch._C, "_cpu", None), name, None)
    try:
        return bool(fn()) if fn is not None else False
    except Exception:  # an old torch or an unusual platform: no such capability
        return False


def native_bf16(device: str | torch.device = "cpu") -> bool:
    """Whether ``device`` runs bfloat16 arithmetic natively (not emulated).

    Args:
        device: ``"cpu"``, ``"cuda"``, ``"cuda:1"``, a :class:`torch.device`.

    Returns:
        CUDA: compute capability 8.0 or more (Ampere and later; ROCm: ``is_bf16_supported``);
        CPU: AVX512-BF16 or AMX tiles present;
        anything else (MPS, ...): ``False``.
    """
    dev = torch.device(device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            return False
        if torch.version.hip is not None:  # ROCm: torch's own answer
            return bool(torch.cuda.is_bf16_supported())
        # bf16 tensor cores from Ampere (compute capability 8.0) on; is_bf16_supported() also says yes where
        # it is emulated (T4, V100)
        return torch.cuda.get_device_capability(dev)[0] >= 8
    if dev.type == "cpu":
        return _cpu_flag("_is_avx512_bf16_supported") or _cpu_flag("_is_amx_tile_supported")
    return False


def resolve_autocast(setting: str, device: str | torch.device = "cpu") -> str:
    """``"bf16"`` or ``"none"`` for an autocast setting on ``device``.

    Args:
        setting: ``"auto"`` (bf16 where :func:`native_bf16`), ``"bf16"`` or ``"none"`` (forced).
        device: where the network runs.

    Raises:
        ValueError: another setting.
    """
    if setting not in AUTOCAST_CHOICES:
        raise ValueError(f"autocast: expected one of {', '.join(AUTOCAST_CHOICES)}, got {setting!r}")
    if setting == "auto":
        return "bf16" if native_bf16(device) else "none"
    return setting


def resolve_device(device: str | torch.device | None) -> torch.device:
    """``"auto"`` / ``None`` -> CUDA when present, else the CPU; an explicit CUDA device must exist.

    Raises:
        ValueError: a CUDA device was asked for on a machine without one (or an unknown device string).
    """
    if device is None or str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except RuntimeError as e:
        raise ValueError(f"device: expected auto, cpu or cuda[:N], got {device!r} ({e})") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device: {device!r} asked for, but torch sees no CUDA device (use device=cpu or auto)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device: {device!r} asked for, but there are {torch.cuda.device_count()} CUDA devices")
    return dev


def resolve_trainer_precision(precision, accelerator: str = "auto") -> str:
    """Lightning's ``precision`` with ``"auto"`` resolved for the accelerator that will train.

    Args:
        precision: ``"auto"``, or any value Lightning accepts (returned as is, as a string).
        accelerator: the trainer's ``accelerator`` (``"auto"``: CUDA when present).

    Returns:
        ``"bf16-mixed"`` where that accelerator runs bfloat16 natively, else ``"32-true"`` (for ``"auto"``).

    Raises:
        ValueError: a value Lightning does not know (named, with the valid ones).
    """
    if str(precision) not in TRAINER_PRECISIONS:
        raise ValueError(f"trainer.precision: expected one of {', '.join(TRAINER_PRECISIONS)}, got {precision!r}")
    if str(precision) != "auto":
        return str(precision)
    acc = str(accelerator)
    if acc in ("auto", "gpu", "cuda"):
        device = "cuda" if torch.cuda.is_available() else "cpu"
    else:
        device = "cpu"
    return "bf16-mixed" if native_bf16(device) else "32-true"


def _cgroup_quota() -> float | None:
    """CPUs allowed by a cgroup (v2 ``cpu.max`` or v1 ``cfs_quota_us``), ``None`` when unlimited/unknown."""
    try:
        text = Path("/sys/fs/cgroup/cpu.max").read_text().split()
        if text and text[0] != "max":
            return float(text[0]) / float(text[1])
    except (OSError, ValueError, IndexError):
        pass
    try:
        quota = float(Path("/sys/fs/cgroup/cpu/cpu.cfs_quota_us").read_text())
        period = float(Path("/sys/fs/cgroup/cpu/cpu.cfs_period_us").read_text())
        if quota > 0 and period > 0:
            return quota / period
    except (OSError, ValueError):
        pass
    return None


def available_cpus() -> int:
    """CPUs this process may use: its affinity mask, lowered to a cgroup CPU quota (rounded up), at least 1."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    quota = _cgroup_quota()
    if quota is not None:
        n = min(n, max(1, math.ceil(quota)))
    return max(1, n)


def resolve_threads(setting: int | str | None = "auto") -> int:
    """The intra-op thread count to use.

    Args:
        setting: ``"auto"`` / ``None``: ``OMP_NUM_THREADS`` where the user set it (taken as it is), else
            torch's default at import (one per physical core) capped at :func:`available_cpus`; an integer
            >= 1: that many.

    Raises:
        ValueError: anything else.
    """
    if setting is None or setting == "auto":
        if os.environ.get("OMP_NUM_THREADS", "").strip().isdigit():
            return max(1, int(os.environ["OMP_NUM_THREADS"]))
        return max(1, min(_DEFAULT_THREADS, available_cpus()))
    if isinstance(setting, bool) or not isinstance(setting, int) or setting < 1:
        raise ValueError(f"threads: expected 'auto' or an integer >= 1, got {setting!r}")
    return int(setting)


def cpu_name(cpuinfo: str | None = None) -> str:
    """The CPU's model name with its family and model numbers, e.g. ``"AMD EPYC (family 25, model 1)"``.

    Virtual machines often report a bare ``"AMD EPYC"``; the family and model numbers tell the generations apart
    (AMD family 25 is Zen 3 / Zen 4, family 26 Zen 5), which matters for timings. Read from ``/proc/cpuinfo``
    (or the text given), else :func:`platform.processor`.

    Args:
        cpuinfo: the text of a ``/proc/cpuinfo``; None reads this machine's.
    """
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    fields: dict[str, str] = {}
    for line in cpuinfo.strip().split("\n\n", 1)[0].splitlines():  # the first processor's block
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name")
    if not name:
        return platform.processor() or platform.machine()
    if "cpu family" in fields and "model" in fields:
        name += f" (family {fields['cpu family']}, model {fields['model']})"
    return name


def describe(device: str | torch.device = "cpu", **choices) -> dict:
    """The machine and the choices made on it (``timing.json``'s ``"runtime"`` entry).

    Args:
        device: the device the work runs on.
        choices: the resolved settings to record (e.g. ``f0_autocast="none"``).
    """
    dev = torch.device(device)
    out = {
        "device": str(dev),
        "cpu": cpu_name(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "native_bf16": native_bf16(dev),
        "threads": torch.get_num_threads(),
        "available_cpus": available_cpus(),
        "malloc": _malloc,
        "torch": torch.__version__,
    }
    if dev.type == "cuda" and torch.cuda.is_available():
        out["gpu"] = torch.cuda.get_device_name(dev)
    out.update(choices)
    return out


def keep_freed_memory() -> str:
    """Make glibc's ``malloc`` serve large blocks from its heap and keep freed ones for reuse.

    By default glibc maps every block above a threshold (at most 32 MiB) with ``mmap`` and unmaps it when it
    is freed, so each new tensor of that size costs a system call and a page fault per 4 KiB page, which the
    kernel fills with zeros. F1 on 64^3 volumes allocates and frees hundreds of MiB a training step: there
    60% of the CPU time was system time. ``mallopt(M_MMAP_MAX, 0)`` (no ``mmap`` for blocks; glibc still falls
    back to it where the heap cannot grow) and a 1 GiB ``M_TRIM_THRESHOLD`` keep that memory in the process:
    40 training steps of ``experiment=completion_real64`` took 128 s instead of 293 s, system time 1.3 s
    instead of 32 s (2-core AMD EPYC Zen 4, README). The resident memory stays near its peak instead of
    falling back after each step.

    ``OBJMAP_MALLOC=system`` leaves the C library's settings alone; so does any other C library than glibc.

    Returns:
        ``"heap"`` where the settings were applied, else ``"system"``.

    Raises:
        ValueError: ``OBJMAP_MALLOC`` is neither ``heap`` nor ``system``.
    """
    choice = os.environ.get(MALLOC_ENV, "heap").strip().lower() or "heap"
    if choice not in ("heap", "system"):
        raise ValueError(f"{MALLOC_ENV}: expected 'heap' or 'system', got {os.environ[MALLOC_ENV]!r}")
    if choice == "system" or not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        return "system"
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return "system"
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    global _malloc
    ok = mallopt(_M_MMAP_MAX, 0) == 1 and mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD) == 1
    _malloc = "heap" if ok else "system"
    return _malloc


def rss_mb() -> float:
    """Resident memory of this process now, MiB (``/proc/self/statm``; the peak where that is unavailable)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError, AttributeError):
        return peak_rss_mb()


def peak_rss_mb() -> float:
    """Peak resident memory of this process, MiB (``getrusage``; 0 where unavailable)."""
    try:
        import resource

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    except (ImportError, OSError):
        return 0.0
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024
