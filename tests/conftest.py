"""Shared fixtures: every op is tested in float32 and float64, on CPU and (where present) CUDA."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import torch

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(params=[torch.float32, torch.float64], ids=["float32", "float64"])
def dtype(request) -> torch.dtype:
    return request.param


@pytest.fixture
def shared_data() -> Path:
    """The real data beside the project (``../shared/data``); tests using it skip where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data not found at {SHARED_DATA} (see the README: it lives beside the repository)")
    return SHARED_DATA


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture
def tol(dtype: torch.dtype) -> float:
    """An absolute tolerance that fits the precision of ``dtype``."""
    return 1e-4 if dtype == torch.float32 else 1e-9


def _imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(Path(path).read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


@pytest.fixture(scope="session")
def imported_modules():
    """``imported_modules(path)``: the modules a Python file imports, anywhere in it (absolute imports;
    ``from m import n`` counts as ``m`` and ``m.n``), for the tests of the package's layout."""
    return _imported_modules
