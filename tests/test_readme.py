"""The README's library section runs as written: every ```python block of README.md is executed
in a fresh Python process (its own namespace), from an empty temporary directory (where anything
the block writes lands), with this checkout's jaxplan on the path."""

from __future__ import annotations

import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.DOTALL | re.MULTILINE)


def python_blocks(text: str) -> list[str]:
    """The contents of every ```python fenced block of a Markdown text, in order."""
    return FENCE.findall(text)


BLOCKS = python_blocks((ROOT / "README.md").read_text())


def test_python_blocks_are_found():
    """The extraction itself, on a text worked out by hand: two python blocks, a bash block and
    an unclosed-looking inline mention that must not count."""
    text = (
        "intro ```python inline``` text\n"
        "```python\nx = 1\n```\n"
        "```bash\nls\n```\n"
        "```python\ny = 2\nprint(y)\n```\n"
    )
    assert python_blocks(text) == ["x = 1\n", "y = 2\nprint(y)\n"]
    assert len(BLOCKS) >= 2, "the README's library section has lost its python blocks"


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs(index, tmp_path, subprocess_env):
    """Block ``index`` of README.md exits with 0 and prints something (each block ends with a
    print of what it computed)."""
    env = subprocess_env(1)
    env["PYTHONPATH"] = str(ROOT) + (":" + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    res = subprocess.run(
        [sys.executable, "-c", BLOCKS[index]],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        timeout=900,
    )
    assert res.returncode == 0, (
        f"README.md python block {index} failed:\n{BLOCKS[index]}\n{res.stderr.decode()[-3000:]}"
    )
    assert res.stdout.strip(), f"README.md python block {index} printed nothing"
