"""The import-layer rule (redesign issues 13 and 26): no module of ``autonav`` imports from a higher layer,
and no module imports itself back through others (no import circle).

Layers, lowest first (same-layer imports are allowed, downward imports are the point)::

    base               autonav (the root's __version__), autonav.utils, autonav.errors, autonav.config
    sim                autonav.sim
    envs               autonav.envs, autonav.episodes, autonav.metrics, autonav.viz, autonav.evaluation
    data/search_space  autonav.data, autonav.search_space
    auxiliary          autonav.auxiliary
    policy             autonav.policy
    rl                 autonav.rl
    experiment         autonav.experiment (the root config of every run)
    search             autonav.search (Stage 2)
    retrain            autonav.retrain (Stage 3, the GRU agent)
    topological        autonav.topological (the topological agent; borrows the GRU retrain's pieces)
    siamese            autonav.siamese (the siamese-reward agent: an SCNN's reward for SB3's DQN)
    dsac               autonav.dsac (the target-driven siamese actor-critic; borrows the DAgger driver)
    agents             autonav.agents (the registry and the kinds that adapt retrain / topological to it)
    studies            autonav.studies (the ranking study: searches and retrains composed)
    bench              autonav.bench (the runners the benchmarks/ scripts share; nothing imports them)
    commands           autonav.commands, autonav.cli, autonav.launch

The top-level modules sit where their imports put them: ``episodes`` (episode sets over sim scenes),
``metrics`` (SPL and friends, imports nothing), ``viz`` (maps of scenes and episodes) and ``evaluation``
(drives any policy object through the envs, and the contract an agent kind's evaluator keeps; imports envs,
sim and the three above, nothing higher) are all imported by ``autonav.envs`` or by stages above it, so they
share the envs layer; ``cli`` dispatches to ``autonav.commands``. ``experiment``
(:class:`~autonav.experiment.ExperimentConfig`) is what the run drivers of search, retrain and topological
take, so it sits below them; it composes their config sections, which is the one upward edge the table
allows (:data:`ALLOWED`); :func:`import_cycles` proves that no section module, nor anything it imports,
imports the experiment back (no such edge closes a circle).

The checker reads every ``autonav/**/*.py`` with :mod:`ast`: ``import autonav.x``, ``from autonav.x import
y`` (``y`` resolved to ``autonav.x.y`` when that is a module), relative imports, imports inside functions
and under ``TYPE_CHECKING``, ``importlib.import_module("autonav....")`` with a literal name, and the
lazy re-exports of a package ``__init__`` (the string values of its ``_EXPORTS`` dict, see
:mod:`autonav.utils.lazy`). Every function takes the repository root, so the same checks run on another
checkout (e.g. ``git worktree add /tmp/old HEAD`` to show that they fail on an old tree).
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
    ("experiment", ("autonav.experiment",)),
    ("search", ("autonav.search",)),
    ("retrain", ("autonav.retrain",)),
    ("topological", ("autonav.topological",)),
    ("siamese", ("autonav.siamese",)),
    ("dsac", ("autonav.dsac",)),
    ("agents", ("autonav.agents",)),
    ("studies", ("autonav.studies",)),
    ("bench", ("autonav.bench",)),
    ("commands", ("autonav.commands", "autonav.cli", "autonav.launch")),
)

# (importing file, imported module prefix) pairs that may cross the rule, each with its reason. Two structural
# cases: the package root registers the gymnasium ids on ``import autonav`` (gymnasium 1.x has no plugin entry
# points), and the root config composes the stage packages' sections (their config modules import nothing of
# the drivers above the experiment, which ``test_no_import_circle`` checks).
ALLOWED: Mapping[tuple[str, str], str] = {
    ("autonav/__init__.py", "autonav.envs"): "the root registers the env ids (autonav.envs.register_envs)",
    ("autonav/experiment.py", "autonav.search.config"): "the root config composes the search: section",
    ("autonav/experiment.py", "autonav.retrain.config"): "the root config composes the retrain: section",
    ("autonav/experiment.py", "autonav.topological.config"): "the root config composes the topological: section",
    ("autonav/experiment.py", "autonav.siamese.config"): "the root config composes the siamese: section",
    ("autonav/experiment.py", "autonav.dsac.config"): "the root config composes the dsac: section",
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
            key = next(((r, p) for r, p in allowed if r == rel and (module == p or module.startswith(p + "."))),
                       None)
            if key is not None:
                used.add(key)
                continue
            found.append(f"{rel} imports {module} (layer {target[1]} above {own[1]})")
    return found, used


def import_graph(root: Path) -> dict[str, set[str]]:
    """``{module: modules it imports}`` over ``root/autonav``, every kind of import counted (module docstring).

    A ``from autonav.x import y`` of a name (not a module) is an edge to ``autonav.x``; importing a submodule
    also runs its parent packages' ``__init__``, but that edge is Python's, not the code's, so it is left out.
    """
    files = sorted((root / "autonav").rglob("*.py"))
    known = {module_name(path, root) for path in files}
    return {module_name(path, root): {m for _, m in imported_modules(path, root) if m in known} - {module_name(path, root)}
            for path in files}


def import_cycles(root: Path) -> list[list[str]]:
    """The import circles under ``root/autonav``: each strongly connected component of :func:`import_graph`
    with more than one module, sorted (Tarjan's algorithm, iterative)."""
    graph = import_graph(root)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return sorted(found)


def test_no_import_circle() -> None:
    """Issue 26's target: no module reaches itself through its imports, lazy and function-level ones included."""
    cycles = import_cycles(REPO)
    assert not cycles, "import circles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_cycle_checker_finds_a_synthetic_circle(tmp_path: Path) -> None:
    """A circle closed by a function-level import and a lazy ``_EXPORTS`` entry is found; a chain is not."""
    pkg = tmp_path / "autonav" / "kinds"
    pkg.mkdir(parents=True)
    (tmp_path / "autonav" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text('_EXPORTS = {"build": "autonav.kinds.registry"}\n')
    (pkg / "registry.py").write_text("def load():\n    import autonav.kinds.member\n")
    (pkg / "member.py").write_text("from autonav.kinds import build\n")
    (pkg / "leaf.py").write_text("from autonav.kinds.registry import load\n")
    assert import_cycles(tmp_path) == [["autonav.kinds", "autonav.kinds.member", "autonav.kinds.registry"]]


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
