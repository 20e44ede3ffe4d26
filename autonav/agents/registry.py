"""The agent registry: one entry per agent kind, found by name (``--agent``) or by an ``agent.pt``'s format.

timm-style: a kind registers itself once, ``register_agent("gru", ...)``, and `autonav retrain` / `autonav
eval` dispatch through :func:`get_agent_kind` / :func:`kind_of_checkpoint` instead of testing kinds by hand.
Each kind provides

    build(arch, config, options)            a fresh, untrained agent in memory (what ``save`` writes)
    save(path, agent) / load(path, state)   its ``agent.pt`` (``state``: the already-read checkpoint or None)
    task_spec(agent, where)                 the :class:`~autonav.envs.task.TaskSpec` it was trained for
    retrain(arch, config, run, options)     `autonav retrain --agent NAME` (``run``: :class:`RetrainRun`)
    evaluator(agent, task, options, run)    an :class:`~autonav.evaluation.Evaluation` for `autonav eval`
                                            (``run``: :class:`~autonav.evaluation.EvalRun`)

and its own option dataclasses, ``retrain_options`` and ``eval_options``, whose fields are declared with
:func:`option`: each is one command-line flag that only this kind takes. The commands add every kind's
flags (:func:`add_option_flags`) and :func:`options_from_args` builds the chosen kind's options, refusing in
one line a flag that belongs to another kind.

The registry never names its members (timm's ``_registry.py`` does not either): each kind's module calls
:func:`register_agent` when it is imported, and :mod:`autonav.agents` imports the built-in ones
(:mod:`autonav.agents.gru`, :mod:`autonav.agents.topological`). The evaluation contract the kinds implement
lives below them, in :mod:`autonav.evaluation`. Importing this module stays cheap (no torch).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autonav.errors import CheckpointError, ConfigError

if TYPE_CHECKING:
    from autonav.evaluation import Evaluation

OPTION = "autonav.agent_option"
"""The ``dataclasses.field`` metadata key under which :func:`option` stores a field's flag."""

COMMANDS: tuple[str, ...] = ("retrain", "eval")


class UnknownAgentError(ConfigError):
    """An agent kind name nobody registered."""


@dataclass(frozen=True)
class RetrainRun:
    """The `autonav retrain` settings every kind shares."""

    out: Path
    stages: str | None = None
    """``--stages`` as given (each kind parses its own stage names); None: all that apply."""
    data_dir: str | None = None
    resume: bool = False
    progress: bool = True


@dataclass(frozen=True)
class AgentKind:
    """One registered agent kind (module docstring)."""

    name: str
    summary: str
    """One line for ``--help``."""
    formats: tuple[str, ...]
    """The ``format`` values of the ``agent.pt`` files it reads (the first is what it writes)."""
    retrain_options: type
    eval_options: type
    build: Callable[..., Any]
    save: Callable[[str | Path, Any], None]
    load: Callable[[str | Path, Mapping[str, Any] | None], Any]
    task_spec: Callable[[Any, str], Any]
    retrain: Callable[..., Any]
    evaluator: Callable[..., Evaluation]
    stages: tuple[str, ...] = ()
    """Its retrain stages in protocol order (what ``--stages`` takes for it)."""

    def options(self, command: str) -> type:
        """The options dataclass of ``command`` ("retrain" or "eval")."""
        if command not in COMMANDS:
            raise ValueError(f"options: expected one of {list(COMMANDS)}, got {command!r}")
        return self.retrain_options if command == "retrain" else self.eval_options


_KINDS: dict[str, AgentKind] = {}


def register_agent(name: str, *, summary: str, formats: Sequence[str], retrain_options: type, eval_options: type,
                   build: Callable[..., Any], save: Callable[..., None], load: Callable[..., Any],
                   task_spec: Callable[..., Any], retrain: Callable[..., Any],
                   evaluator: Callable[..., Evaluation], stages: Sequence[str] = ()) -> AgentKind:
    """Register agent kind ``name`` (module docstring); a name or a format registered twice is a ValueError."""
    if not name or not name.replace("-", "").replace("_", "").isalnum():
        raise ValueError(f"register_agent: expected a plain name, got {name!r}")
    if name in _KINDS:
        raise ValueError(f"register_agent: agent kind {name!r} is already registered")
    taken = {f: k.name for k in _KINDS.values() for f in k.formats}
    clash = next((f for f in formats if f in taken), None)
    if clash is not None or not formats:
        raise ValueError(f"register_agent: {name!r}: format {clash!r} is already read by {taken.get(clash)!r}"
                         if clash is not None else f"register_agent: {name!r}: give at least one checkpoint format")
    for cls in (retrain_options, eval_options):
        if not dataclasses.is_dataclass(cls):
            raise ValueError(f"register_agent: {name!r}: options must be dataclasses, got {cls!r}")
    kind = AgentKind(name=name, summary=summary, formats=tuple(formats), retrain_options=retrain_options,
                     eval_options=eval_options, build=build, save=save, load=load, task_spec=task_spec,
                     retrain=retrain, evaluator=evaluator, stages=tuple(stages))
    _KINDS[name] = kind
    return kind


def agent_kinds() -> tuple[str, ...]:
    """Names of the registered kinds, in registration order (``gru`` first)."""
    return tuple(_KINDS)


def get_agent_kind(name: str) -> AgentKind:
    """The kind registered as ``name``; an unknown name is one line listing the known ones."""
    kind = _KINDS.get(name)
    if kind is None:
        raise UnknownAgentError(f"unknown agent kind {name!r} (known: {', '.join(_KINDS)})")
    return kind


def kind_of_checkpoint(state: Mapping[str, Any], where: str) -> AgentKind:
    """The kind that reads the checkpoint ``state`` (by its ``format``); anything else is one CheckpointError."""
    fmt = state.get("format") if isinstance(state, Mapping) else None
    for kind in _KINDS.values():
        if fmt in kind.formats:
            return kind
    known = ", ".join(f"{k.formats[0]} ({k.name})" for k in _KINDS.values())
    raise CheckpointError(f"{where}: not an agent checkpoint (format={fmt!r}; expected the agent.pt that "
                          f"`autonav retrain` writes: {known})")


# -------------------------------------------------------------------------------------------------- options
def option(default: Any, flag: str, help: str, *, metavar: str | None = None,
           type: Callable[[str], Any] | None = None) -> Any:
    """A field of a kind's options dataclass that is the command-line flag ``flag``.

    A ``bool`` field defaulting to False is a switch (``store_true``); any other field parses its value with
    ``type`` (default ``str``). ``help`` is the flag's help text.
    """
    if not flag.startswith("--"):
        raise ValueError(f"option: expected a --flag, got {flag!r}")
    return dataclasses.field(default=default, metadata={OPTION: {"flag": flag, "help": help, "metavar": metavar,
                                                                 "type": type}})


def option_flags(cls: type) -> dict[str, str]:
    """``{field name: flag}`` of an options dataclass."""
    return {f.name: f.metadata[OPTION]["flag"] for f in dataclasses.fields(cls) if OPTION in f.metadata}


def _dest(flag: str) -> str:
    return "agent_option_" + flag.lstrip("-").replace("-", "_")


def add_option_flags(parser: argparse.ArgumentParser, command: str) -> None:
    """Add every registered kind's ``command`` flags to ``parser``, each kind's in an argument group of its own
    (titled ``--agent NAME``, with its summary and, for retrain, its stages); a flag several kinds take is
    in the first one's group, its help naming them all.

    A flag not given leaves no attribute behind (``argparse.SUPPRESS``), which is how
    :func:`options_from_args` tells a given flag from a default.
    """
    groups = {}
    for name in agent_kinds():
        kind = _KINDS[name]
        stages = f" (stages: {','.join(kind.stages)})" if command == "retrain" and kind.stages else ""
        groups[name] = parser.add_argument_group(f"--agent {name}", f"{kind.summary}{stages}")
    owners: dict[str, list[str]] = {}
    specs: dict[str, tuple[dataclasses.Field, str]] = {}
    for name in agent_kinds():
        for f in dataclasses.fields(_KINDS[name].options(command)):
            spec = f.metadata.get(OPTION)
            if spec is None:
                continue
            owners.setdefault(spec["flag"], []).append(name)
            specs.setdefault(spec["flag"], (f, name))
    for flag, (f, first) in specs.items():
        spec = f.metadata[OPTION]
        who = ", ".join(owners[flag])
        kwargs: dict[str, Any] = {"dest": _dest(flag), "default": argparse.SUPPRESS,
                                  "help": f"{who} agent{'s' if command == 'eval' else ''}: {spec['help']}"}
        if f.default is False:
            kwargs["action"] = "store_true"
        else:
            kwargs["type"] = spec["type"] or str
            kwargs["metavar"] = spec["metavar"] or flag.lstrip("-").replace("-", "_").upper()
        groups[first].add_argument(flag, **kwargs)


def options_from_args(kind: AgentKind, command: str, args: argparse.Namespace, context: str) -> Any:
    """``kind``'s ``command`` options from parsed ``args``; a flag of another kind only is one ConfigError.

    ``context`` ends the message, e.g. ``"this run is --agent gru"``.
    """
    own = option_flags(kind.options(command))
    for other in agent_kinds():
        if other == kind.name:
            continue
        for flag in option_flags(_KINDS[other].options(command)).values():
            if flag not in own.values() and hasattr(args, _dest(flag)):
                owners = [k for k in agent_kinds() if flag in option_flags(_KINDS[k].options(command)).values()]
                what = " or ".join(f"--agent {k}" for k in owners) if command == "retrain" else \
                    " or ".join(f"{k} agents" for k in owners)
                raise ConfigError(f"{flag}: only for {what} ({context})")
    values = {name: getattr(args, _dest(flag)) for name, flag in own.items() if hasattr(args, _dest(flag))}
    try:
        return kind.options(command)(**values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(str(err)) from None


__all__ = ["AgentKind", "COMMANDS", "OPTION", "RetrainRun", "UnknownAgentError",
           "add_option_flags", "agent_kinds", "get_agent_kind", "kind_of_checkpoint", "option", "option_flags",
           "options_from_args", "register_agent"]
