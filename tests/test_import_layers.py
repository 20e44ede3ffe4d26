"""The import-layer rule (redesign issue 13): no module of ``autonav`` imports from a higher stage layer.

Layers, lowest first (same-layer imports are allowed, downward imports are the point)::

    base                         autonav (the root's __version__), autonav.utils, autonav.errors, autonav.config
    sim                          autonav.sim
    envs                         autonav.envs, autonav.episodes, autonav.metrics, autonav.viz, autonav.evaluation
    data/search_space            autonav.data, autonav.search_space
    auxiliary                    autonav.auxiliary
    policy                       autonav.policy
    rl                           autonav.rl
    search/retrain/topological   autonav.search, autonav.retrain, autonav.topological, autonav.agents,
                                 autonav.experiment
    commands                     autonav.commands, autonav.cli, autonav.launch

The top-level modules sit where their imports put them: ``episodes`` (episode sets over sim scenes),
``metrics`` (SPL and friends, imports nothing), ``viz`` (maps of scenes and episodes) and ``evaluation``
(drives any policy object through the envs; imports envs, sim and the three above, nothing higher) are
all imported by ``autonav.envs`` or by stages above it, so they share the envs layer; ``cli`` dispatches
to ``autonav.commands``. ``experiment`` (:class:`~autonav.experiment.ExperimentConfig`, the root config of
every run) composes the sections of the stage packages and is what their run drivers take, so it shares
their layer: above them the drivers could not name it, below them it could not import their sections.

The checker reads every ``autonav/**/*.py`` with :mod:`ast`: ``import autonav.x``, ``from autonav.x import
y`` (``y`` resolved to ``autonav.x.y`` when that is a module), relative imports, imports inside functions
and under ``TYPE_CHECKING``, ``importlib.import_module("autonav....")`` with a literal name, and the
lazy re-exports of a package ``__init__`` (the string values of its ``_EXPORTS`` dict, see
:mod:`autonav.utils.lazy`).
"""

from __future__ import annotations

import ast
from collections.abc import Mapping, Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("base", ("autonav", "autonav.utils", "autonav.errors", "autonav.config")),
    ("sim", ("autonav.sim",)),
    ("envs", ("autonav.envs", "autonav.episodes", "autonav.metrics", "autonav.viz", "autonav.evaluation")),
    ("data/search_space", ("autonav.data", "autonav.search_space")),
    ("auxiliary", ("autonav.auxiliary",)),
    ("policy", ("autonav.policy",)),
    ("rl", ("autonav.rl",)),
    ("search/retrain/topological", ("autonav.search", "autonav.retrain", "autonav.topological", "autonav.agents",
                                    "autonav.experiment")),
    ("commands", ("autonav.commands", "autonav.cli", "autonav.launch")),
)

# (importing file, imported module) pairs that may cross the rule, each with its reason. Kept to the one
# structural case: the package root registers the gymnasium ids on ``import autonav`` (gymnasium 1.x has no
# plugin entry points), and every ``import autonav.x`` runs the root first whatever the table says.
ALLOWED: Mapping[tuple[str, str], str] = {
    ("autonav/__init__.py", "autonav.envs"): "the root registers the env ids (autonav.envs.register_envs)",
}


def module_name(path: Path, root: Path) -> str:
    """``autonav/a/b.py`` -> ``autonav.a.b``; ``autonav/a/__init__.py`` -> ``autonav.a``."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str, layers: Sequence[tuple[str, Sequence[str]]] = LAYERS) -> tuple[int, str] | None:
    """(rank, name) of the layer holding ``module`` (longest matching prefix), or None when unmapped."""
    best: tuple[int, int, str] | None = None
    for rank, (name, prefixes) in enumerate(layers):
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                if best is None or len(prefix) > best[0]:
                    best = (len(prefix), rank, name)
    return None if best is None else (best[1], best[2])


def _is_module(module: str, root: Path) -> bool:
    base = root.joinpath(*module.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def imported_modules(path: Path, root: Path) -> list[tuple[int, str]]:
    """(line, module) of every ``autonav`` import in ``path``, wherever it sits in the file."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join(parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                candidate = f"{base}.{alias.name}"
                found.append((node.lineno, candidate if _is_module(candidate, root) else base))
        elif (isinstance(node, ast.Call) and isinstance(node.func, (ast.Attribute, ast.Name))
              and (node.func.attr if isinstance(node.func, ast.Attribute) else node.func.id) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            found.append((node.lineno, node.args[0].value))
        elif isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(node.value, ast.Dict):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in targets):
                found += [(v.lineno, v.value) for v in node.value.values
                          if isinstance(v, ast.Constant) and isinstance(v.value, str)]
    return [(line, module) for line, module in found if module == "autonav" or module.startswith("autonav.")]


def violations(root: Path, layers: Sequence[tuple[str, Sequence[str]]] = LAYERS,
               allowed: Mapping[tuple[str, str], str] = ALLOWED) -> tuple[list[str], set[tuple[str, str]]]:
    """Every upward (or unmapped) import under ``root/autonav``, and the ``allowed`` entries that were used."""
    found: list[str] = []
    used: set[tuple[str, str]] = set()
    for path in sorted((root / "autonav").rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        own = layer_of(module_name(path, root), layers)
        if own is None:
            found.append(f"{rel}: not in the layer table")
            continue
        for line, module in imported_modules(path, root):
            target = layer_of(module, layers)
            if target is None:
                found.append(f"{rel}:{line} imports {module} (not in the layer table)")
                continue
            if target[0] <= own[0]:
                continue
            key = next(((rel, p) for p in layers[target[0]][1] if (rel, p) in allowed
                        and (module == p or module.startswith(p + "."))), None)
            if key is not None:
                used.add(key)
                continue
            found.append(f"{rel} imports {module} (layer {target[1]} above {own[1]})")
    return found, used


def test_no_module_imports_from_a_higher_layer() -> None:
    found, used = violations(REPO)
    assert not found, "import-layer violations:\n" + "\n".join(found)
    assert used == set(ALLOWED), f"stale ALLOWED entries: {sorted(set(ALLOWED) - used)}"


def test_retrain_and_topological_import_nothing_of_the_search() -> None:
    """Within the top stage layer, the retrain and the topological agent import nothing from
    :mod:`autonav.search`, not even its config: the root config they run under is
    :class:`autonav.experiment.ExperimentConfig`, the sections they share with the search live below
    (``EncoderConfig`` in :mod:`autonav.search_space`, ``FramesConfig`` in :mod:`autonav.auxiliary`,
    ``DemoConfig`` in :mod:`autonav.policy`), and what both need of Stage 2 (the demonstrations, the chunk
    stream) lives in :mod:`autonav.policy`."""
    found = []
    for package in ("retrain", "topological"):
        for path in sorted((REPO / "autonav" / package).rglob("*.py")):
            found += [f"{path.relative_to(REPO).as_posix()}:{line} imports {module}"
                      for line, module in imported_modules(path, REPO)
                      if module == "autonav.search" or module.startswith("autonav.search.")]
    assert not found, "\n".join(found)


def test_only_the_experiment_root_composes_every_section() -> None:
    """The search's own config module holds the search's own section only: nothing under
    :mod:`autonav.search` imports the retrain's or the topological agent's packages, so the search does not
    depend on the retrains (the experiment root composes them)."""
    found = []
    for path in sorted((REPO / "autonav" / "search").rglob("*.py")):
        found += [f"{path.relative_to(REPO).as_posix()}:{line} imports {module}"
                  for line, module in imported_modules(path, REPO)
                  if any(module == p or module.startswith(p + ".") for p in ("autonav.retrain", "autonav.topological"))]
    assert not found, "\n".join(found)


def test_every_package_is_in_the_table() -> None:
    """A new package (or top-level module) must be given a layer, not fall through to a prefix."""
    tops = {p.name if p.is_dir() else p.stem for p in (REPO / "autonav").iterdir()
            if (p.is_dir() and (p / "__init__.py").is_file()) or (p.suffix == ".py" and p.stem != "__init__")}
    mapped = {prefix.split(".")[1] for _, prefixes in LAYERS for prefix in prefixes if "." in prefix}
    assert tops == mapped, f"unmapped: {sorted(tops - mapped)}, gone: {sorted(mapped - tops)}"


def test_checker_reports_a_synthetic_violation(tmp_path: Path) -> None:
    pkg = tmp_path / "autonav"
    for sub in ("", "sim", "policy", "commands"):
        (pkg / sub).mkdir(parents=True, exist_ok=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "commands" / "eval.py").write_text("def scene_record(): ...\n")
    (pkg / "policy" / "bc.py").write_text("X = 1\n")
    (pkg / "sim" / "low.py").write_text(
        "from autonav.policy.bc import X\n"            # module level, absolute
        "def f():\n"
        "    from ..commands import eval\n"            # function level, relative, a module
        "    import autonav.sim\n"                     # same layer: fine
        "    from autonav.errors import E\n")          # lower layer: fine
    (pkg / "policy" / "up.py").write_text("from .bc import X\nfrom . import bc\n")  # same layer: fine
    layers = (("base", ("autonav", "autonav.errors")), ("sim", ("autonav.sim",)),
              ("policy", ("autonav.policy",)), ("commands", ("autonav.commands",)))
    found, _ = violations(tmp_path, layers, allowed={})
    assert found == [
        "autonav/sim/low.py imports autonav.policy.bc (layer policy above sim)",
        "autonav/sim/low.py imports autonav.commands.eval (layer commands above sim)",
    ]
