"""Kill a Ray worker mid-trial: does a compare through Ray still complete, resumed from the trial's checkpoints?

    python benchmarks/tools/ray_fault.py [--out runs/ray_fault] [--seeds 1] [--trigger bc/checkpoint.pt] \\
        [--max-retries 2] [--no-sequential]

Runs a real compare (:mod:`autonav.bench.compare`) at a tiny budget (:data:`TINY`: 32x32 images, 6 auxiliary steps,
8 BC updates, 2 DAgger rounds, 64 PPO steps; 4 test episodes) with two trained agents (the SplitNet
baseline and the blind control) and the random-action floor, through a local Ray of 2 CPUs. Every trial
attempt appends its worker's PID to ``OUT/attempts/<trial>.pids``; a watcher thread SIGKILLs the worker of
the first agent trial whose ``--trigger`` file (a stage checkpoint) appears during its first attempt.
Ray runs the trial again in the same folder, where the retrain resumes: stages that were complete are
skipped (their outputs are checked to be untouched), the interrupted one continues from its checkpoint.

Prints compare's table, the kill, the attempts per trial and the retry count, and (unless
``--no-sequential``) whether the table's rows, and the killed trial's agent weights after each stage,
equal those of the same compare run sequentially without a kill (at this budget every agent scores
alike, so the weights are the sharper check). Exit status 0 when the run completed after the kill and the
retry left the earlier stages' outputs untouched, 1 when a check failed, 2 on bad input. ``OUT`` is
scratch: a folder this script made is cleared first.
"""

from __future__ import annotations

import argparse
import functools
import json
import shutil
import sys
from pathlib import Path
from typing import Any

from autonav.bench import compare
from autonav.bench.faults import Kill, Killer, Target, pid_file, recorded, retries
from autonav.utils.trials import LOCAL, TrialError, import_ray, ray_session

TINY = Path(__file__).resolve().parents[2] / "tests" / "data" / "tiny.yaml"
"""The tests' tiny experiment (search sections and a ``retrain:`` section), read as a file."""

AGENTS = ("baseline", "blind")
"""The trained agents of the run (``--no-random``); ``random-actions`` is the untrained third row."""

STAGE_OUTPUTS = ("aux/encoder.pt", "bc/agent.pt", "dagger/agent.pt", "ppo/agent.pt")
"""A retrain stage's completion files: one present at the kill must be untouched by the retry."""


# -- the run --------------------------------------------------------------------------------------------

def compare_argv(config: Path, out: Path, seeds: int, ray: bool, max_retries: int) -> list[str]:
    argv = ["--config", str(config), "--seeds", str(seeds), "--episodes", "4", "--workers", "0", "--no-random",
            "--no-progress", "--out", str(out)]
    return argv + (["--ray", "--max-retries", str(max_retries)] if ray else [])


def table_rows(out: Path) -> list[str]:
    """The table's rows (the header, with its wall time and load, left out)."""
    return [line for line in (out / "table.md").read_text().splitlines() if line.startswith("| ")]


def result_rows(out: Path) -> list[dict[str, Any]]:
    """``results.json``'s rows: every number of the table at full precision."""
    return json.loads((out / "results.json").read_text())["rows"]


def same_weights(a: Path, b: Path) -> dict[str, bool]:
    """Per retrain stage present in run folder ``a``: whether its agent's encoder and policy weights are
    bitwise those of run folder ``b``'s (a resumed trial against an uninterrupted one)."""
    import torch

    from autonav.retrain.agent import load_agent

    def state(path: Path) -> dict[str, Any]:
        agent = load_agent(path)
        return {f"{part}.{k}": v for part in ("encoder", "policy")
                for k, v in getattr(agent, part).state_dict().items()}

    same = {}
    for stage in ("bc", "dagger", "ppo"):
        if (a / stage / "agent.pt").is_file():
            x, y = state(a / stage / "agent.pt"), state(b / stage / "agent.pt")
            same[stage] = x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x)
    return same


def prepare(out: Path) -> Path:
    """A clean ``out`` with the tiny config in it; refuses a folder this script did not make."""
    if out.exists():
        if not (out / "tiny.yaml").is_file():
            raise ValueError(f"{out} exists and is no ray_fault folder; choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    config = out / "tiny.yaml"
    shutil.copyfile(TINY, config)
    return config


def run_killed(config: Path, out: Path, seeds: int, trigger: str, max_retries: int) -> tuple[int, Kill | None]:
    """compare.py through a local Ray of 2 CPUs, one worker killed at ``trigger``; its exit status and the kill."""
    run_out, attempts = out / "ray", out / "attempts"
    targets = [Target(f"{slug}/seed{k}", run_out / "runs" / slug / f"seed{k}", pid_file(attempts, f"{slug}/seed{k}"))
               for slug in AGENTS for k in range(seeds)]
    killer = Killer(targets, trigger, finished="eval_ppo.json", kept=STAGE_OUTPUTS)
    trial_fn = functools.partial(recorded, attempts, compare.run_trial)
    with ray_session(LOCAL, num_cpus=2):
        killer.start()
        try:
            status = compare.main(compare_argv(config, run_out, seeds, True, max_retries), trial_fn)
        finally:
            kill = killer.stop()
    return status, kill


def report(out: Path, kill: Kill | None, status: int) -> list[str]:
    """The checks' failures (empty when all passed), after printing what happened."""
    counts = retries(out / "attempts")
    print("attempts per trial: " + ", ".join(f"{name} {n}" for name, n in counts.items()))
    print(f"retries: {sum(n - 1 for n in counts.values())}")
    failures = []
    if status != 0:
        failures.append(f"compare exited with status {status}")
    if kill is None:
        failures.append("no worker was killed (the trigger never appeared during a first attempt)")
        return failures
    print(f"killed worker PID {kill.pid} running {kill.trial} {kill.after_s:.1f} s into the run, once "
          f"{kill.trigger} appeared; stage outputs present then: {', '.join(sorted(kill.kept)) or 'none'}")
    tried = counts.get(pid_file(out, kill.trial).stem, 0)
    if tried != 2:
        failures.append(f"{kill.trial}: expected 2 attempts (the killed one and its retry), got {tried}")
    if status == 0:
        try:
            kept = kill.untouched(out / "ray" / "runs" / kill.trial)
            print(f"{kill.trial} retried and resumed: {', '.join(kept) or 'no stage'} kept from before the kill")
        except AssertionError as err:
            failures.append(str(err))
    return failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/ray_fault"), help="scratch folder (cleared first)")
    parser.add_argument("--seeds", type=int, default=1, choices=(1, 2), help="seeds per agent (default 1)")
    parser.add_argument("--trigger", default="bc/checkpoint.pt",
                        help="kill once this file appears in an agent's run folder (default: BC's checkpoint)")
    parser.add_argument("--max-retries", type=int, default=2, help="reruns of a trial whose worker dies")
    parser.add_argument("--no-sequential", action="store_true", help="skip the sequential run to compare with")
    args = parser.parse_args(argv)
    out = args.out.resolve()
    try:
        import_ray()
        config = prepare(out)
    except (TrialError, ValueError) as err:
        print(f"ray_fault: error: {err}", file=sys.stderr)
        return 2
    status, kill = run_killed(config, out, args.seeds, args.trigger, args.max_retries)
    failures = report(out, kill, status)
    if status == 0 and not args.no_sequential:
        print("the same compare sequentially, no Ray, no kill:", flush=True)
        if compare.main(compare_argv(config, out / "sequential", args.seeds, False, 0)) != 0:
            failures.append("the sequential compare failed")
        else:
            ray_run, sequential = out / "ray", out / "sequential"
            same = table_rows(ray_run) == table_rows(sequential)
            exact = result_rows(ray_run) == result_rows(sequential)
            print(f"table rows of the killed Ray run {'==' if same else '!='} the sequential run's "
                  f"(results.json rows at full precision: {'equal' if exact else 'different'})")
            if kill is not None:
                weights = same_weights(ray_run / "runs" / kill.trial, sequential / "runs" / kill.trial)
                print(f"{kill.trial}'s agents bitwise equal to the uninterrupted run's: "
                      + ", ".join(f"{stage} {'yes' if ok else 'no'}" for stage, ok in weights.items()))
    for failure in failures:
        print(f"FAIL: {failure}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
