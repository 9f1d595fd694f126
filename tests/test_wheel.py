"""The package as a wheel: built from this checkout, installed into a fresh venv outside it, and
``jaxplan-train --config=smoke`` (the packaged config) run in a directory without ``configs/``.

The fresh venv gets jaxplan from the wheel only; its dependencies (jax, flax, ...) are not
downloaded again: a ``.pth`` file puts this interpreter's site-packages after the venv's own,
and the test checks that ``jaxplan`` is imported from the venv, never from the checkout.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import site
import subprocess
import sys
import sysconfig

ROOT = pathlib.Path(__file__).resolve().parent.parent
SKIP = {".git", ".venv", ".ci-venv", "runs", "build", "dist", "__pycache__", ".pytest_cache"}


def run(cmd, cwd, env=None, timeout=300):
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{cmd} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    return res.stdout


def test_wheel_installs_and_trains_outside_the_checkout(tmp_path):
    # Build from a copy, so that the checkout gets no build/ or egg-info of this build.
    src = tmp_path / "src"
    shutil.copytree(
        ROOT,
        src,
        ignore=lambda d, names: [n for n in names if n in SKIP or n.endswith(".egg-info")],
    )
    dist = tmp_path / "dist"
    run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist), "."], src)
    (wheel,) = dist.glob("jaxplan-*.whl")

    venv = tmp_path / "venv"
    run([sys.executable, "-m", "venv", str(venv)], tmp_path)
    py = venv / "bin" / "python"
    purelib = pathlib.Path(
        run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp_path
        ).strip()
    )
    run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], tmp_path)
    # Only now, after pip ran: a pip that saw this interpreter's packages would uninstall
    # their jaxplan (the checkout's editable install) to replace it.
    ours = site.getsitepackages() + [sysconfig.get_paths()["purelib"]]
    (purelib / "_deps_from_test_venv.pth").write_text("\n".join(dict.fromkeys(ours)) + "\n")

    work = tmp_path / "work"  # no configs/ here
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    where = run(
        [
            str(py),
            "-c",
            "import jaxplan, jaxplan.config as c; print(jaxplan.__file__); "
            "print(c.resolve('configs/paper.py')); print(c.load(None).train.num_envs)",
        ],
        work,
        env,
    ).split()
    assert where[0].startswith(str(venv)) and not where[0].startswith(str(ROOT)), where
    assert where[1].startswith(str(venv)) and where[1].endswith("jaxplan/configs/paper.py")
    assert where[2] == "1024"  # the default config, packaged
    # This interpreter still imports the checkout's jaxplan (nothing here was uninstalled).
    here = run([sys.executable, "-c", "import jaxplan; print(jaxplan.__file__)"], work)
    assert here.strip() == str(ROOT / "jaxplan" / "__init__.py")

    out = run(
        [
            str(venv / "bin" / "jaxplan-train"),
            # The sizes of tests/test_workdir_errors.py's TINY run: the same programs, so one
            # of the two loads them from the suite's compilation cache (tests/conftest.py).
            "--config=smoke",
            "--config.train.num_envs=8",
            "--config.train.num_steps=2",
            "--config.train.total_env_steps=64",
            "--config.train.hidden=(8,)",
            "--config.train.updates_per_chunk=2",
            "--config.train.phases=('lane_keep',)",  # one phase: half the compile time
            "--workdir=runs/wheel",
            "--no_progress",
        ],
        work,
        env,
    )
    assert "lane_keep: reward/decision" in out and "after 64 decisions" in out
    assert (work / "runs" / "wheel" / "params.msgpack").is_file()
    # The eval entry point is installed too (its argument check runs without a workdir).
    res = subprocess.run(
        [str(venv / "bin" / "jaxplan-eval")], cwd=work, env=env, capture_output=True, text=True
    )
    assert res.returncode == 2 and "--workdir is required" in res.stderr
