"""Command-line helpers shared by the tools and bench scripts that take a workdir and
``--name=value`` options (imported as ``_cli``: a script's own directory, or tools/, is first
on ``sys.path``)."""

from __future__ import annotations


def opt(argv: list[str], name: str, default):
    """The value of ``--name=value`` in ``argv`` (the first one), else ``default``."""
    return next((a.split("=", 1)[1] for a in argv if a.startswith(f"--{name}=")), default)


def one_workdir(argv: list[str], doc: str) -> str:
    """The one positional argument; without exactly one, exits with the usage line of ``doc``
    (the script's docstring, whose third line is the command)."""
    wds = [a for a in argv if not a.startswith("--")]
    if len(wds) != 1:
        raise SystemExit(doc.strip().splitlines()[2].strip())
    return wds[0]
