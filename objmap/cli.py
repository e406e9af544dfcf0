r"""One line for every bad input: the error handling that every command of objmap shares.

Each entry point (``infer.py``, ``train.py``, ``python -m objmap.eval.nets``, ``python -m objmap.data.prepare``,
``python -m objmap.world.make_sequence``, ``python -m objmap.training.export``, the scripts in ``bench/``) runs
its work through :func:`run_main`. A user error — a bad file, a bad setting, an unknown override — ends the
command with one line on stderr and exit status 2::

    infer.py: error: data/seq/depth/0.033.png: expected 16-bit depth, got 8-bit (a depth image holds ...)
    infer.py: error: unknown key 'mapper.min_pixel' (did you mean 'mapper.min_pixels'?); valid keys under mapper: ...

User errors are the project's own exceptions (:class:`~objmap.data.frame.DataError`,
:class:`~objmap.networks.io.WeightsError`, :class:`~objmap.geometry.checks.ShapeError`, and every other
``ValueError``, ``TypeError`` or ``ImportError`` raised by objmap's code, Hydra or OmegaConf for a bad
setting or a missing extra), a missing or unreadable path (``FileNotFoundError``, ``IsADirectoryError``,
``NotADirectoryError``, ``PermissionError``), and Hydra's and OmegaConf's own errors (unknown override keys,
unknown config options, malformed overrides, missing keys, failed interpolations). Anything else is a bug and
keeps its traceback. ``OBJMAP_DEBUG=1`` re-raises every error with its full traceback, and so does Hydra's
``HYDRA_FULL_ERROR=1``.

``@hydra.main`` catches exceptions itself (it prints a shortened traceback and exits with status 1). While
:func:`run_main` runs a command it sets ``HYDRA_FULL_ERROR=1``, so that Hydra re-raises the errors of composing
the config; and the body of each ``@hydra.main`` function calls :func:`guard`, which ends the job by
``SystemExit`` (which Hydra lets through without its "Error executing job with overrides" line).
"""

from __future__ import annotations

import argparse
import difflib
import os
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

__all__ = [
    "DEBUG_ENV",
    "USER_ERROR_EXIT",
    "ArgumentParser",
    "error_message",
    "fail",
    "guard",
    "one_line",
    "run_main",
]

DEBUG_ENV = "OBJMAP_DEBUG"
"""Set to ``1`` to re-raise every error with its full traceback instead of the one line."""

USER_ERROR_EXIT = 2
"""Exit status of a command ended by a user error (as argparse's)."""

_HYDRA_ENV = "HYDRA_FULL_ERROR"
_OWNED_ENV = "_OBJMAP_CLI_SET_HYDRA_FULL_ERROR"  # marks a HYDRA_FULL_ERROR=1 that run_main set (inherited by DDP ranks)
_PACKAGE_DIR = Path(__file__).resolve().parent
_PROJECT_DIR = _PACKAGE_DIR.parent
# The project's own errors, by name (so that reporting a Hydra error imports no torch).
_OWN_ERRORS = frozenset(
    {"objmap.data.frame.DataError", "objmap.networks.io.WeightsError", "objmap.geometry.checks.ShapeError"}
)
# Modules whose ValueError / TypeError / ImportError is a user error (a setting they refused), not a bug.
_OWN_MODULES = ("objmap", "hydra", "omegaconf")


def _env_flag(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() not in ("", "0", "false", "no")


def one_line(text: str) -> str:
    """``text`` as one line: lines stripped and joined with ``"; "``, a line ending in ``:`` joined to the list
    of indented lines below it with ``", "``, Hydra's "Config search path" section dropped.

    Example:
        >>> one_line("Could not find 'segmentation/foo'\\n\\nAvailable options in 'segmentation':\\n\\tgt\\n\\tnone")
        "Could not find 'segmentation/foo'; Available options in 'segmentation': gt, none"
    """
    parts: list[str] = []
    listing = False
    for raw in str(text).splitlines():
        line = raw.strip()
        if not line:
            listing = False
            continue
        if line.startswith("Config search path"):
            break
        if listing and raw[:1] in ("\t", " "):
            parts[-1] += (" " if parts[-1].endswith(":") else ", ") + line
            continue
        listing = line.endswith(":")
        parts.append(line)
    return "; ".join(p.rstrip(";") for p in parts).strip()


def _is_own(exc: BaseException) -> bool:
    """Whether ``exc`` was raised by objmap's code (the package, the entry points, bench/), Hydra or OmegaConf:
    the innermost Python frame of its traceback decides (an error of a C function, e.g. a numpy method, counts
    as its caller's)."""
    tb = exc.__traceback__
    if tb is None:
        return False
    path = Path(traceback.extract_tb(tb)[-1].filename)
    parts = path.parts
    site = [i for i, p in enumerate(parts) if p in ("site-packages", "dist-packages")]
    if site:
        i = site[-1] + 1
        return i < len(parts) - 1 and parts[i] in _OWN_MODULES
    try:
        path.resolve().relative_to(_PROJECT_DIR)
    except (ValueError, OSError):
        return False
    return True


def _omegaconf_key_message(exc: BaseException) -> str | None:
    """An unknown-key message with the valid keys and the closest match, from an OmegaConf key error."""
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError

    if not isinstance(exc, (ConfigAttributeError, ConfigKeyError)):
        return None
    full_key = getattr(exc, "full_key", None) or getattr(exc, "key", None)
    if not full_key:
        return None
    parent = getattr(exc, "parent_node", None)
    valid: list[str] = []
    try:
        valid = [str(k) for k in parent.keys()] if parent is not None else []
    except Exception:  # a node that cannot list its keys: no list in the message
        valid = []
    prefix, _, last = str(full_key).rpartition(".")
    msg = f"unknown key '{full_key}'"
    close = difflib.get_close_matches(last, valid, n=1)
    if close:
        msg += f" (did you mean '{prefix + '.' if prefix else ''}{close[0]}'?)"
    if valid:
        msg += f"; valid keys {'under ' + prefix if prefix else 'at the top level'}: {', '.join(valid)}"
    return msg + "; check the spelling (--cfg job prints the composed config)"


def _hydra_message(exc: BaseException) -> str | None:
    """The one-line message of a Hydra or OmegaConf error, or ``None`` if ``exc`` is neither."""
    from hydra.errors import HydraException, InstantiationException
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(exc, InstantiationException):
        cause = exc.__cause__
        inner = error_message(cause) if cause is not None else None
        if cause is not None and inner is None:
            return None  # a bug inside a constructor: keep its traceback
        text = str(exc)
        key = next((ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.startswith("full_key:")), None)
        if inner is not None:
            return f"{key}: {inner}" if key else inner
        return one_line(text)
    if isinstance(exc, HydraException):
        cause = exc.__cause__
        if cause is not None:
            keyed = _omegaconf_key_message(cause)
            if keyed is not None:
                return keyed
            return one_line(f"{exc}\n{getattr(cause, 'msg', None) or cause}")
        return one_line(str(exc))
    if isinstance(exc, OmegaConfBaseException):
        keyed = _omegaconf_key_message(exc)
        if keyed is not None:
            return keyed
        msg = one_line(getattr(exc, "msg", None) or str(exc))
        full_key = getattr(exc, "full_key", None)
        if full_key and str(full_key) not in msg:
            msg = f"{full_key}: {msg}"
        return msg
    return None


def error_message(exc: BaseException) -> str | None:
    """The one-line message of a user error (see the module docstring), or ``None`` when ``exc`` is a bug."""
    hydra_msg = _hydra_message(exc)
    if hydra_msg is not None:
        return hydra_msg
    if any(f"{c.__module__}.{c.__qualname__}" in _OWN_ERRORS for c in type(exc).__mro__):
        return one_line(str(exc))
    if isinstance(exc, (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)):
        if exc.filename is not None:
            return one_line(f"{exc.filename}: {exc.strerror or exc}")
        return one_line(str(exc))
    if isinstance(exc, (ValueError, TypeError, ImportError)) and _is_own(exc):
        return one_line(str(exc)) or type(exc).__name__
    return None


def fail(prog: str, message: str | BaseException, code: int = USER_ERROR_EXIT) -> int:
    """Print ``<prog>: error: <message as one line>`` on stderr and return ``code`` (for ``return fail(...)``
    in a ``main`` that returns its exit status)."""
    text = message if isinstance(message, str) else (error_message(message) or one_line(str(message)))
    print(f"{prog}: error: {one_line(text)}", file=sys.stderr, flush=True)
    return code


def _debug() -> bool:
    """``OBJMAP_DEBUG=1``, or a ``HYDRA_FULL_ERROR=1`` that the user set (not :func:`run_main`)."""
    return _env_flag(DEBUG_ENV) or (_env_flag(_HYDRA_ENV) and not _env_flag(_OWNED_ENV))


def guard(prog: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``, its result returned; a user error prints the one line and raises
    ``SystemExit(2)``, ``KeyboardInterrupt`` prints ``<prog>: interrupted`` and raises ``SystemExit(130)``.

    For the body of a ``@hydra.main`` function: Hydra catches every ``Exception`` of its job (and prints
    "Error executing job with overrides" before re-raising it) but lets ``SystemExit`` through. Bugs, and every
    error under ``OBJMAP_DEBUG=1`` / a user's ``HYDRA_FULL_ERROR=1``, propagate unchanged.

    Example::

        @hydra.main(config_path="conf", config_name="infer", version_base="1.3")
        def main(cfg):
            return guard("infer.py", run, cfg)
    """
    try:
        return fn(*args, **kwargs)
    except KeyboardInterrupt:
        if _debug():
            raise
        print(f"{prog}: interrupted", file=sys.stderr, flush=True)
        raise SystemExit(130) from None
    except Exception as e:
        if _debug():
            raise
        msg = error_message(e)
        if msg is None:
            raise
        fail(prog, msg)
        raise SystemExit(USER_ERROR_EXIT) from None


def run_main(prog: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> int:
    """Run a command's ``fn(*args, **kwargs)`` and return its exit status: ``fn``'s ``int`` result (``0`` for
    ``None`` or any other result), or :data:`USER_ERROR_EXIT` after printing the one line of a user error
    (130 after ``<prog>: interrupted`` for Ctrl-C).

    While ``fn`` runs, ``HYDRA_FULL_ERROR=1`` is set so that a ``@hydra.main`` function re-raises its
    composition errors (unknown keys, missing config options, malformed overrides) here instead of printing
    them itself. A bug (an exception :func:`error_message` does not recognise) propagates with its traceback,
    and so does every error under ``OBJMAP_DEBUG=1`` or a ``HYDRA_FULL_ERROR=1`` that the user set.
    An integer ``SystemExit`` (``--help``, argparse, :func:`guard`) becomes the returned status. Before ``fn``,
    :func:`objmap.runtime.keep_freed_memory` sets up the allocator (``OBJMAP_MALLOC``).

    Example::

        if __name__ == "__main__":
            sys.exit(run_main("objmap.eval.nets", main))
    """
    from objmap.runtime import keep_freed_memory

    try:
        keep_freed_memory()
    except ValueError as e:
        return fail(prog, e)
    user_full_error = _env_flag(_HYDRA_ENV) and not _env_flag(_OWNED_ENV)
    saved = {k: os.environ.get(k) for k in (_HYDRA_ENV, _OWNED_ENV)}
    if not user_full_error:
        os.environ[_HYDRA_ENV] = "1"
        os.environ[_OWNED_ENV] = "1"
    try:
        result = guard(prog, fn, *args, **kwargs)
    except SystemExit as e:
        if isinstance(e.code, int) and not isinstance(e.code, bool):
            return e.code
        raise
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return result if isinstance(result, int) and not isinstance(result, bool) else 0


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are the one line (``<prog>: error: <message>; see --help``, exit
    status 2) without the usage block above it."""

    def error(self, message: str) -> NoReturn:
        fail(self.prog, f"{message} (--help lists the options)")
        raise SystemExit(USER_ERROR_EXIT)
