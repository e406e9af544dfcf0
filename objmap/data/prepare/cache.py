r"""Building and reading a cache: ``OUT/<task>/<split>/`` with one ``.npz`` a shape and ``manifest.json`` last.

:func:`prepare` generates (or resumes) a cache, :func:`ensure_cache` is what ``train.py`` runs (build, resume or
extend, refuse other settings), :func:`read_manifest` checks a cache before it is read.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

import objmap
from objmap.data.frame import DataError
from objmap.data.prepare.completion import generate_completion_shape
from objmap.data.prepare.config import (
    FORMAT_VERSION,
    TASKS,
    _config_dict,
    _hashed_fields,
    _task_of,
    config_hash,
    make_config,
    prepare_command,
    task_dir,
    validate,
)
from objmap.data.prepare.deepsdf import generate_deepsdf_shape
from objmap.data.prepare.nocs import generate_nocs_shape
from objmap.data.prepare.pipeline import generate_pipeline_shape
from objmap.data.prepare.shapes import _is_real, item_file, shape_items

__all__ = ["MANIFEST", "SECONDS_PER_SHAPE", "prepare", "ensure_cache", "read_manifest"]


MANIFEST = "manifest.json"


log = logging.getLogger("objmap.data.prepare")


_GENERATORS = {
    "nocs": generate_nocs_shape,
    "deepsdf": generate_deepsdf_shape,
    "completion": generate_completion_shape,
    "pipeline": generate_pipeline_shape,
}


_N_SAMPLES = {
    "nocs": lambda a: len(a["R"]),
    "deepsdf": lambda a: 1,
    "completion": lambda a: len(a["n_views"]),
    "pipeline": lambda a: len(a["n_frames"]),
}


def _meta(cfg: Any) -> str:
    return json.dumps({"format_version": FORMAT_VERSION, "config_hash": config_hash(cfg)})


def _existing_ok(path: Path, cfg: Any) -> int | None:
    """The sample count of an existing shape file made with the same format and config, else ``None``."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            if str(z["meta"]) != _meta(cfg):
                return None
            return int(z["n_samples"])
    except Exception:  # a truncated or foreign file: regenerate it
        return None


def _generate_one(args: tuple) -> tuple[str, int, int, float, bool]:
    cfg, directory, index, seed = args
    path = Path(directory) / item_file(seed)
    n = _existing_ok(path, cfg)
    if n is not None:
        return path.name, seed, index, 0.0, False
    t0 = time.perf_counter()
    arrays = _GENERATORS[_task_of(cfg)](cfg, seed, index)
    n = _N_SAMPLES[_task_of(cfg)](arrays)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp.npz")  # per process: two builders never share one
    np.savez_compressed(tmp, meta=np.array(_meta(cfg)), n_samples=np.int64(n), **arrays)
    os.replace(tmp, path)
    return path.name, seed, index, time.perf_counter() - t0, True


def _init_worker() -> None:
    torch.set_num_threads(1)


def prepare(cfg: Any, out: str | os.PathLike, progress: bool = False) -> dict:
    """Generate (or resume) the cache of ``cfg``'s task and split under ``out``; write the manifest last.

    A shape whose file exists with the same config hash and format is kept (so an interrupted run resumes);
    any other file of the shapes asked for is regenerated (:func:`ensure_cache` refuses to do that to a file
    made with other settings unless told to).

    Args:
        cfg: a :class:`NocsConfig`, :class:`DeepSdfConfig` or :class:`CompletionConfig`.
        out: the cache root (``out/<task>/<split>/`` is written).
        progress: show a progress bar (tqdm, on stderr) over the shapes.

    Returns:
        The manifest (also written to ``out/<task>/<split>/manifest.json``) with ``generated`` and
        ``skipped`` counts of this run added.
    """
    validate(cfg)
    task = _task_of(cfg)
    directory = task_dir(out, task, cfg.split)
    directory.mkdir(parents=True, exist_ok=True)
    manifest_path = directory / MANIFEST
    if manifest_path.exists():
        manifest_path.unlink()  # the cache is incomplete until this run's manifest is written
    seeds = shape_items(cfg)
    jobs = [(cfg, str(directory), i, seed) for i, seed in enumerate(seeds)]
    done = {i for i, seed in enumerate(seeds) if _existing_ok(directory / item_file(seed), cfg) is not None}
    results = [(item_file(seed), seed, i, 0.0, False) for i, seed in enumerate(seeds) if i in done]
    todo = [job for job in jobs if job[2] not in done]
    bar = tqdm(
        total=len(jobs),
        initial=len(done),
        desc=f"{task}/{cfg.split}",
        unit="shape",
        disable=not progress,
        file=sys.stderr,
        dynamic_ncols=True,
    )
    with bar:
        if cfg.workers > 1 and len(todo) > 1:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(cfg.workers, initializer=_init_worker) as pool:
                for r in pool.imap(_generate_one, todo):
                    results.append(r)
                    bar.update()
        else:
            for job in todo:
                results.append(_generate_one(job))
                bar.update()
    results.sort(key=lambda r: r[2])
    files = []
    for name, seed, index, _, _ in results:
        with np.load(directory / name) as z:
            n = int(z["n_samples"])
        if _is_real(seed):
            entry = {"file": name, "shape_seed": -1, "shape_folder": seed[1].folder, "shape_key": seed[1].key}
            files.append({**entry, "shape_index": int(index), "n_samples": n})
        else:
            files.append({"file": name, "shape_seed": int(seed), "shape_index": int(index), "n_samples": n})
    times = [r[3] for r in results if r[4]]
    manifest = {
        "task": task,
        "split": cfg.split,
        "format_version": FORMAT_VERSION,
        "objmap_version": objmap.__version__,
        "config": _config_dict(cfg),
        "config_hash": config_hash(cfg),
        "files": files,
        "counts": {"shapes": len(files), "samples": sum(f["n_samples"] for f in files)},
        "seconds_per_shape": (sum(times) / len(times)) if times else None,
    }
    tmp = manifest_path.with_name(f"{MANIFEST}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(manifest, indent=2))
    os.replace(tmp, manifest_path)
    return {**manifest, "generated": sum(r[4] for r in results), "skipped": sum(not r[4] for r in results)}


#: Seconds to generate one shape with each task's default settings, measured with the CLI (``limit=2``, one
#: process, ``OMP_NUM_THREADS=1``) on the 2-core AMD EPYC (KVM) machine of the README, lightly loaded; the
#: first shape of a run costs more (imports, first mesh). Used only for the estimate :func:`ensure_cache` logs.
SECONDS_PER_SHAPE = {"deepsdf": 0.8, "nocs": 2.5, "completion": 4.0, "pipeline": 3.0}


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _settings_diff(theirs: dict, cfg: Any) -> str:
    diff = [
        f"{k}: cache {theirs.get(k)!r} vs asked {v!r}" for k, v in _hashed_fields(cfg).items() if theirs.get(k) != v
    ]
    return "; ".join(diff) or "config hash differs"


def _file_meta(path: Path) -> str | None:
    """The ``meta`` of a shape file (``None``: no file, or one that cannot be read: safe to regenerate)."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            return str(z["meta"])
    except Exception:
        return None


def _duration(seconds: float) -> str:
    return (
        f"{seconds:.0f} s"
        if seconds < 90
        else f"{seconds / 60:.0f} min"
        if seconds < 5400
        else f"{seconds / 3600:.1f} h"
    )


def ensure_cache(
    task: str,
    root: str | os.PathLike,
    split: str = "train",
    limit: int | None = None,
    *,
    build_missing: bool = True,
    overwrite_cache: bool = False,
    progress: bool = True,
    **settings: Any,
) -> dict:
    """Make sure the cache of ``task`` / ``split`` under ``root`` holds the first ``limit`` shapes made with
    ``settings``, building or extending it with :func:`prepare` (the code of the CLI) when it does not.

    - A complete cache with the same settings and at least ``limit`` shapes: nothing is done.
    - No cache, an interrupted one (no manifest) or one with fewer shapes, with the same settings: the missing
      shapes are generated (with a progress bar), the others kept, so an interrupted build continues where it
      stopped; a line is logged with the number of shapes to generate and a rough time
      (:data:`SECONDS_PER_SHAPE`, or the cache's own measured time).
    - Shape files made with other settings or an older format where the asked shapes go: refused (a
      :class:`~objmap.data.frame.DataError` naming the differing settings and the fix) unless
      ``overwrite_cache``, which regenerates them. Nothing is ever deleted otherwise.

    Args:
        task: ``nocs``, ``deepsdf``, ``completion`` or ``pipeline``.
        root: the cache root (the ``out=`` of the CLI).
        split: ``train``, ``val`` or ``test``.
        limit: the number of shapes needed, the first of the split (``None``: the whole split).
        build_missing: generate what is missing; ``False``: raise a ``DataError`` naming the command instead.
        overwrite_cache: regenerate shape files made with other settings (the data there is replaced).
        progress: show a progress bar while generating.
        **settings: the task's settings (see :func:`make_config`), e.g. ``seed=1``, ``n_points=5000``,
            ``workers=2`` (processes; not part of the data's settings).

    Returns:
        The cache's manifest (with ``generated`` / ``skipped`` counts when this call built anything).

    Raises:
        DataError: the cache is missing or short and ``build_missing`` is false, or it was made with other
            settings (and ``overwrite_cache`` is false); one line naming the folder, the cause and the fix.
        ValueError: an unknown or invalid setting, or a ``limit`` beyond the split.
    """
    cfg = make_config(task, split=split, limit=limit, **settings)
    seeds = shape_items(dataclasses.replace(cfg, limit=None))
    if limit is not None and limit > len(seeds):
        raise ValueError(f"limit: the {split} split has {len(seeds)} shapes, asked for {limit}")
    seeds = seeds if limit is None else seeds[:limit]
    directory = task_dir(root, task, split)
    fix = prepare_command(task, root, split, cfg)
    manifest = _read_json(directory / MANIFEST)
    same = manifest is not None and manifest.get("config_hash") == config_hash(cfg) and manifest.get("task") == task
    if same:
        listed = [f["file"] for f in manifest.get("files", [])]
        if set(map(item_file, seeds)) <= set(listed) and all((directory / f).is_file() for f in listed):
            return manifest
        # keep every shape the manifest listed in the rebuilt one
        cfg = dataclasses.replace(cfg, limit=max(len(seeds), len(listed)))
    ours = _meta(cfg)
    metas = {item_file(seed): _file_meta(directory / item_file(seed)) for seed in seeds}
    foreign = [seed for seed, m in metas.items() if m is not None and m != ours]
    n_todo = sum(m != ours for m in metas.values())
    if foreign and not overwrite_cache:
        if manifest is not None and manifest.get("format_version") == FORMAT_VERSION and not same:
            why = f"built with other settings ({_settings_diff(manifest.get('config', {}), cfg)})"
        elif manifest is not None and manifest.get("format_version") != FORMAT_VERSION:
            why = f"stale cache (format version {manifest.get('format_version')}, this code writes {FORMAT_VERSION})"
        else:
            why = f"{len(foreign)} shape files made with other settings or another format (no manifest to name them)"
        raise DataError(
            f"{directory}: {why}; not overwritten: ask for the cache's settings, use another root, set "
            f"overwrite_cache=true to regenerate its {len(foreign)} shapes, or rebuild it with `{fix}`"
        )
    if not build_missing:
        what = "no cache" if not directory.is_dir() else f"{n_todo} of the {len(seeds)} shapes asked for are missing"
        raise DataError(
            f"{directory}: {what} for task {task!r}, split {split!r} (build_missing=false); build it with `{fix}`"
        )
    per_shape = (manifest or {}).get("seconds_per_shape") if same else None
    source = "as measured for this cache" if per_shape else "for the default settings on a 2-core machine"
    per_shape = per_shape or SECONDS_PER_SHAPE[task]
    workers = max(1, min(cfg.workers, os.cpu_count() or 1))
    log.info(
        "%s/%s cache %s: generating %d of %d shapes (%d kept), about %.1f s a shape (%s) -> ~%s%s; an "
        "interrupted build resumes where it stopped (build_missing=false turns building off)",
        task,
        split,
        directory,
        n_todo,
        len(seeds),
        len(seeds) - n_todo,
        per_shape,
        source,
        _duration(n_todo * per_shape / workers),
        f" on {workers} processes" if workers > 1 else "",
    )
    if foreign:
        log.warning(
            "%s: overwriting %d shape files made with other settings (overwrite_cache=true)", directory, len(foreign)
        )
    return prepare(cfg, root, progress=progress)


def read_manifest(root: str | os.PathLike, task: str, split: str, cfg: Any = None) -> tuple[Path, dict]:
    """The folder and manifest of a cache, checked: present, complete, current format, same config.

    Args:
        root: the cache root (the ``out=`` of the prepare command).
        task, split: which cache.
        cfg: the settings the caller expects (``None``: accept any config of the current format).

    Raises:
        DataError: missing cache or manifest, stale format or objmap version, another config, a listed file
            missing; the message names the folder and the command that rebuilds it.
    """
    if task not in TASKS:
        raise ValueError(f"task: expected one of {sorted(TASKS)}, got {task!r}")
    directory = task_dir(root, task, split)
    fix = prepare_command(task, root, split, cfg)
    path = directory / MANIFEST
    if not path.is_file():
        what = "no cache" if not directory.is_dir() else "no manifest.json (generation incomplete or interrupted)"
        raise DataError(f"{directory}: {what} for task {task!r}, split {split!r}; build it with `{fix}`")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DataError(f"{path}: unreadable manifest ({e}); rebuild the cache with `{fix}`") from None
    if manifest.get("format_version") != FORMAT_VERSION or manifest.get("task") != task:
        raise DataError(
            f"{path}: stale cache (format version {manifest.get('format_version')}, this code reads "
            f"{FORMAT_VERSION}); rebuild it with `{fix}`"
        )
    if cfg is not None and manifest.get("config_hash") != config_hash(cfg):
        raise DataError(
            f"{path}: stale cache, built with other settings ({_settings_diff(manifest.get('config', {}), cfg)}); "
            f"rebuild it with `{fix}`"
        )
    for f in manifest.get("files", []):
        if not (directory / f["file"]).is_file():
            raise DataError(f"{directory / f['file']}: listed in the manifest but missing; rebuild with `{fix}`")
    return directory, manifest
