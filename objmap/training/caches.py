"""The training-set caches a data module reads, and building the missing ones in Lightning's ``prepare_data``.

A data module of :mod:`objmap.training` lists the caches it reads as :class:`CacheSpec` s (task, root, split,
the number of shapes and the prepare settings). :class:`CachedDataModule` (their base class) goes through them in
``prepare_data`` (Lightning calls it once per node, on local rank 0, with the other ranks waiting at a barrier
without a timeout, and before ``setup`` on every rank) and calls :func:`objmap.data.prepare.ensure_cache`, the
code of ``python -m objmap.data.prepare``: a missing, interrupted or short cache is generated with a progress
bar (resumable: the shapes already written are kept), unless ``build_missing=False``; a cache made with other
settings is refused with the fix unless ``overwrite_cache=True``. ``setup`` then opens the datasets, checking the
settings again (:func:`~objmap.data.prepare.read_manifest`) and taking the first ``shapes`` shapes.

A spec with ``shapes=None`` is a cache used as it is: never built nor extended, its settings not checked
(``cache_shapes: null`` in a data config, or a bare path in ``extra_train_roots``); when it is missing,
``prepare_data`` says so with the command that builds it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import lightning as L
from omegaconf import DictConfig, ListConfig, OmegaConf

from objmap.data.frame import DataError
from objmap.data.prepare import ensure_cache, make_config, read_manifest

__all__ = ["CacheSpec", "CachedDataModule", "extra_spec"]


def _plain(x: Any) -> Any:
    """Plain Python containers for OmegaConf ones (Hydra passes ``DictConfig`` / ``ListConfig`` through)."""
    return OmegaConf.to_container(x, resolve=True) if isinstance(x, (DictConfig, ListConfig)) else x


@dataclass(frozen=True)
class CacheSpec:
    """One cache a data module reads: ``root/<task>/<split>``, its first ``shapes`` shapes made with ``settings``.

    Attributes:
        task: ``nocs``, ``deepsdf``, ``completion`` or ``pipeline``.
        root: the cache root (the ``out=`` of ``python -m objmap.data.prepare``).
        split: ``train``, ``val`` or ``test``.
        shapes: shapes needed (the prepare command's ``limit``); ``None``: the cache as it is (not built).
        settings: prepare settings beyond the task's defaults (e.g. ``{"seed": 1}``), the same for every split.
        origin: where the spec comes from, for messages (e.g. ``extra_train_roots[0]``).
    """

    task: str
    root: str
    split: str
    shapes: int | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)
    origin: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", str(self.root))
        object.__setattr__(self, "settings", dict(_plain(self.settings) or {}))
        fixed = sorted({"split", "limit"} & set(self.settings))
        if fixed:
            raise ValueError(
                f"{self.origin or 'cache_settings'}: {', '.join(fixed)} is set by the data module (its split and "
                "cache_shapes), not in cache_settings"
            )
        if self.shapes is not None and int(self.shapes) < 1:
            raise ValueError(
                f"{self.origin or 'cache_shapes'}: expected a number of shapes >= 1 or null, got {self.shapes}"
            )

    def config(self) -> Any:
        """The prepare config the datasets check the cache against (``None`` for a cache used as it is)."""
        if self.shapes is None:
            return None
        return make_config(self.task, split=self.split, limit=int(self.shapes), **self.settings)

    def dataset_args(self) -> dict[str, Any]:
        """``config`` and ``shapes`` keyword arguments for the datasets of :mod:`objmap.data.training_sets`."""
        return {"config": self.config(), "shapes": self.shapes}

    @property
    def key(self) -> tuple[str, str, str]:
        return self.task, str(Path(self.root).resolve()), self.split


def extra_spec(entry: Any, task: str, split: str, index: int, base_settings: Mapping[str, Any] | None) -> CacheSpec:
    """The spec of one ``extra_train_roots`` entry.

    Args:
        entry: a path (the cache used as it is), or a mapping ``{root: ..., cache_shapes: N, cache_settings:
            {...}}`` (built when missing, like the main cache), whose settings are the main cache's with its
            own ``cache_settings`` on top.
        task, split: the data module's task and training split.
        index: the entry's position, for messages.
        base_settings: the main cache's ``cache_settings``.
    """
    entry = _plain(entry)
    origin = f"extra_train_roots[{index}]"
    if isinstance(entry, (str, os.PathLike)):
        return CacheSpec(task, str(entry), split, None, {}, origin)
    if not isinstance(entry, Mapping) or "root" not in entry or set(entry) - {"root", "cache_shapes", "cache_settings"}:
        raise ValueError(
            f"{origin}: expected a path or a mapping with root, cache_shapes and cache_settings, got {entry!r}"
        )
    settings = {**(_plain(base_settings) or {}), **(_plain(entry.get("cache_settings")) or {})}
    return CacheSpec(task, entry["root"], split, entry.get("cache_shapes"), settings, origin)


class CachedDataModule(L.LightningDataModule):
    """A data module over caches of :mod:`objmap.data.prepare` that builds the missing ones in ``prepare_data``.

    Subclasses implement :meth:`caches`.

    Args:
        build_missing: generate a missing, interrupted or short cache in ``prepare_data`` (``False``: a
            :class:`~objmap.data.frame.DataError` naming the prepare command instead).
        overwrite_cache: regenerate a cache made with other settings (``False``: refused, naming the settings).
    """

    def __init__(self, build_missing: bool = True, overwrite_cache: bool = False) -> None:
        super().__init__()
        self.build_missing, self.overwrite_cache = bool(build_missing), bool(overwrite_cache)

    def caches(self) -> list[CacheSpec]:
        """Every cache this data module reads."""
        raise NotImplementedError(f"{type(self).__name__}.caches(): return the CacheSpec of every cache it reads")

    def cache_specs(self) -> list[CacheSpec]:
        """:meth:`caches` with the specs of one folder merged (the most shapes); conflicting settings for one
        folder are a ``ValueError``."""
        merged: dict[tuple, CacheSpec] = {}
        for spec in self.caches():
            old = merged.get(spec.key)
            if old is None or (old.shapes is None and spec.shapes is None):
                merged.setdefault(spec.key, spec)
                continue
            if old.shapes is not None and spec.shapes is not None and old.settings != spec.settings:
                raise ValueError(
                    f"{Path(spec.root) / spec.task / spec.split}: asked for with settings {old.settings} "
                    f"({old.origin}) and {spec.settings} ({spec.origin}); one cache has one set of settings"
                )
            best = max((old, spec), key=lambda s: -1 if s.shapes is None else s.shapes)
            merged[spec.key] = best
        return list(merged.values())

    def prepare_data(self) -> None:
        """Build (or resume, or extend) every cache of :meth:`caches` that needs it; see the module docstring."""
        for spec in self.cache_specs():
            if spec.shapes is None:
                try:
                    read_manifest(spec.root, spec.task, spec.split)
                except DataError as e:
                    where = spec.origin or "cache_shapes"
                    raise DataError(
                        f"{e} ({where}: a cache used as it is, never built; give its number of shapes to have it built)"
                    ) from None
                continue
            ensure_cache(
                spec.task,
                spec.root,
                spec.split,
                int(spec.shapes),
                build_missing=self.build_missing,
                overwrite_cache=self.overwrite_cache,
                **spec.settings,
            )
