"""Lines of ``autonav/`` at git revisions: all lines, and code lines (no docstrings, comments or blanks).

    python benchmarks/tools/line_counts.py 14705de HEAD WORKTREE [--path autonav]

The measure the redesign issue asks for before and after. Code lines are those holding a token that is not
a comment and not part of a string statement (module, class, function and attribute docstrings).
"""

from __future__ import annotations

import argparse
import ast
import io
import subprocess
import tokenize
from collections.abc import Iterator
from pathlib import Path

SKIPPED = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER}


def code_lines(source: str) -> int:
    """Lines of ``source`` with code on them (docstrings and comments excluded)."""
    docs: set[int] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            docs.update(range(node.lineno, (node.end_lineno or node.lineno) + 1))
    lines: set[int] = set()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type not in SKIPPED:
            lines.update(n for n in range(tok.start[0], tok.end[0] + 1) if n not in docs)
    return len(lines)


WORKTREE = "WORKTREE"
"""The revision name that counts the files as they are on disk (uncommitted changes included)."""


def _sources(rev: str, path: str) -> Iterator[str]:
    """The text of every ``.py`` file under ``path`` at ``rev`` (:data:`WORKTREE`: on disk)."""
    if rev == WORKTREE:
        for file in sorted(Path(path).rglob("*.py")):
            yield file.read_text(encoding="utf-8")
        return
    names = subprocess.run(["git", "ls-tree", "-r", "--name-only", rev, path], capture_output=True, text=True,
                           check=True).stdout.split()
    for name in (n for n in names if n.endswith(".py")):
        yield subprocess.run(["git", "show", f"{rev}:{name}"], capture_output=True, text=True, check=True).stdout


def count(rev: str, path: str) -> tuple[int, int, int]:
    """(files, all lines, code lines) of the ``.py`` files under ``path`` at ``rev``."""
    files = total = code = 0
    for source in _sources(rev, path):
        files, total, code = files + 1, total + source.count("\n"), code + code_lines(source)
    return files, total, code


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("revs", nargs="+", help=f"git revisions, e.g. 14705de HEAD, or {WORKTREE} (the files on disk)")
    parser.add_argument("--path", default="autonav")
    args = parser.parse_args()
    for rev in args.revs:
        files, total, code = count(rev, args.path)
        print(f"{rev}: {files} files, {total} lines, {code} code lines, {total - code} docstring/comment/blank")


if __name__ == "__main__":
    main()
