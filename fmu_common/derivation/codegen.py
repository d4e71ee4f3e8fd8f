"""The command line of a generator of a committed Python module (the law's and the observer's kernels)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path


def main(target: Path, generate: Callable[[], str], description: str, argv: list[str] | None = None) -> int:
    """Write ``generate()`` to ``target``, or with ``--check`` compare it with the file (exit status 1 if it differs).

    Parameters
    ----------
    target : Path
        The generated module.
    generate : callable
        Returns the module's text.
    description : str
        The command's one-line help.
    argv : list of str, optional
        The arguments (default: the process's).
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--check", action="store_true", help="compare with the file instead of writing it")
    args = parser.parse_args(argv)
    text = generate()
    if args.check:
        same = target.exists() and target.read_text() == text
        print(f"{target}: {'up to date' if same else 'differs from its generator: regenerate it'}")
        return 0 if same else 1
    target.write_text(text)
    print(f"wrote {target}")
    return 0
