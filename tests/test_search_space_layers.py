"""The layers inside ``autonav.search_space`` (redesign issue 13, item 6), lowest first::

    layer_spec, config            the shape contract of one layer, the encoder: config section (no torch)
    blocks, complexity            the torch building blocks of the ops, the params / MACs counter
    ops                           the op registry (no torch at import; built-in factories import blocks)
    spaces                        the search spaces (no torch)
    architecture                  the Architecture value and the field validators (no torch)
    encoder                       the standalone Encoder, build_encoder
    strategies                    path sampling, against the SupernetLike protocol
    supernet                      the weight-sharing Supernet, Supernet.extract(arch) -> Encoder
    record                        the architecture JSON (params / MACs measured on the built encoder)

Every module imports only modules of a strictly lower layer (so there is no cycle), wherever the import sits
(module level, in a function, under ``TYPE_CHECKING``); the imports are read with the parser of
``tests/test_import_layers.py``. The package ``__init__`` re-exports lazily and sits on top.
"""

from __future__ import annotations

import ast
import inspect
import subprocess
import sys
from pathlib import Path

from test_import_layers import imported_modules

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "autonav.search_space"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("layer_spec", "config"),
    ("blocks", "complexity"),
    ("ops",),
    ("spaces",),
    ("architecture",),
    ("encoder",),
    ("strategies",),
    ("supernet",),
    ("record",),
)

TORCH_FREE = ("layer_spec", "config", "ops", "spaces", "architecture")
"""Importing these (and so the package root and ``autonav``) loads no torch."""


def rank(name: str, layers: tuple[tuple[str, ...], ...] = LAYERS) -> int | None:
    return next((i for i, names in enumerate(layers) if name in names), None)


def order_violations(root: Path, layers: tuple[tuple[str, ...], ...] = LAYERS) -> list[str]:
    """Every import inside the package of a module in the same or a higher layer (or of an unplaced one)."""
    found = []
    for path in sorted((root / "autonav" / "search_space").glob("*.py")):
        if path.name == "__init__.py":
            continue
        own = rank(path.stem, layers)
        if own is None:
            found.append(f"{path.name}: not in the layer table")
            continue
        for line, module in imported_modules(path, root):
            if not module.startswith(PACKAGE + "."):
                continue
            target = module[len(PACKAGE) + 1:].split(".")[0]
            theirs = rank(target, layers)
            if theirs is None or theirs >= own:
                found.append(f"{path.name}:{line} imports {module} (not below {path.stem})")
    return found


def torch_imports(path: Path, *, module_level_only: bool) -> list[int]:
    """Lines importing torch: anywhere in the file, or only those that run at import (not in a function or
    under ``if TYPE_CHECKING``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skipped: set[int] = set()
    if module_level_only:
        for node in ast.walk(tree):
            lazy = isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) or (
                isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING")
            if lazy:
                skipped |= {id(n) for n in ast.walk(node) if n is not node}
    lines = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
        if any(n == "torch" or n.startswith("torch.") for n in names):
            lines.append(node.lineno)
    return lines


def test_every_module_imports_only_lower_layers() -> None:
    found = order_violations(REPO)
    assert not found, "search_space layer violations:\n" + "\n".join(found)


def test_every_module_is_in_the_layer_table() -> None:
    files = {p.stem for p in (REPO / "autonav" / "search_space").glob("*.py")} - {"__init__"}
    assert files == {name for names in LAYERS for name in names}


def test_the_checker_reports_an_upward_import_and_a_cycle(tmp_path: Path) -> None:
    pkg = tmp_path / "autonav" / "search_space"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "architecture.py").write_text("def f():\n    from autonav.search_space.encoder import Encoder\n")
    (pkg / "encoder.py").write_text("from autonav.search_space import architecture\n")
    (pkg / "ops.py").write_text("from .ops import x\n")
    assert order_violations(tmp_path) == [
        "architecture.py:2 imports autonav.search_space.encoder (not below architecture)",
        "ops.py:1 imports autonav.search_space.ops (not below ops)",
    ]


def test_the_value_layer_has_no_torch_import() -> None:
    for name in ("layer_spec", "config", "spaces", "architecture"):
        assert torch_imports(REPO / "autonav" / "search_space" / f"{name}.py", module_level_only=False) == [], name
    # The registry imports the torch blocks only inside the built-in factories (and for type checking).
    assert torch_imports(REPO / "autonav" / "search_space" / "ops.py", module_level_only=True) == []


def test_importing_the_architecture_loads_no_torch() -> None:
    """In a fresh interpreter: ``autonav``, the package root and the torch-free modules load no torch, and an
    Architecture can be built, validated and printed there; building an encoder is what brings torch in."""
    modules = ", ".join(f"{PACKAGE}.{name}" for name in TORCH_FREE)
    code = (
        f"import sys, {modules}\n"
        "from autonav.search_space import Architecture, baseline_architecture, list_ops\n"
        "from autonav.errors import ArchitectureError\n"
        "arch = Architecture.from_string('L:s3e6-id-c1-p3-s5e3-s7e6-id', 4, 64)\n"
        "assert arch.to_string() == 'L:s3e6-id-c1-p3-s5e3-s7e6-id' and arch.indices == (4, 1, 2, 0, 5, 8, 1)\n"
        "assert str(baseline_architecture(4, 64)) == 'S:c7-c3-c3-c3' and 'conv3x3' in list_ops()\n"
        "try:\n"
        "    Architecture('S', ('conv3x3',) * 3, 4, 64)\n"
        "except ArchitectureError as err:\n"
        "    assert 'searchable layers' in str(err)\n"
        "else:\n"
        "    raise AssertionError('no error')\n"
        "assert 'torch' not in sys.modules, sorted(m for m in sys.modules if m.startswith('torch'))[:5]\n"
        "from autonav.search_space import build_encoder\n"
        "assert 'torch' in sys.modules\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert done.returncode == 0, done.stderr[-2000:]


def test_build_encoder_knows_no_supernet_and_extract_is_on_the_supernet() -> None:
    from autonav.search_space import Encoder, Supernet, build_encoder

    assert list(inspect.signature(build_encoder).parameters) == ["arch", "feature_dim"]
    assert inspect.signature(Supernet.extract).return_annotation in (Encoder, "Encoder")
