"""jaxplan.runtime: the host-device flag and the compilation-cache directory (no timing)."""

from __future__ import annotations

import os

import jax
import pytest

from jaxplan import runtime


def test_existing_xla_flag_wins(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_foo=1 --xla_force_host_platform_device_count=3")
    monkeypatch.setenv(runtime.DEVICES_VAR, "2")
    assert runtime.use_host_devices(2) == 3
    assert os.environ["XLA_FLAGS"] == "--xla_foo=1 --xla_force_host_platform_device_count=3"


def test_env_var_one_device_leaves_flags(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_foo=1")
    for value in ("1", "0", "off"):
        monkeypatch.setenv(runtime.DEVICES_VAR, value)
        assert runtime.use_host_devices(2) == 1
    assert os.environ["XLA_FLAGS"] == "--xla_foo=1"
    monkeypatch.setenv(runtime.DEVICES_VAR, "two")
    with pytest.raises(ValueError, match=runtime.DEVICES_VAR):
        runtime.use_host_devices(2)


def test_refuses_after_backend_init(monkeypatch):
    jax.devices()  # the backends are initialised in this process
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv(runtime.DEVICES_VAR, raising=False)
    with pytest.raises(RuntimeError, match="before JAX initialises"):
        runtime.use_host_devices(2)
    assert "XLA_FLAGS" not in os.environ


def test_cache_dir(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv(runtime.CACHE_VAR, raising=False)
    assert runtime.cache_dir() == os.path.expanduser(runtime.DEFAULT_CACHE_DIR)
    monkeypatch.setenv(runtime.CACHE_VAR, str(tmp_path / "c"))
    assert runtime.cache_dir() == str(tmp_path / "c")
    monkeypatch.setenv(runtime.CACHE_VAR, "off")
    assert runtime.cache_dir() is None
    assert runtime.use_compilation_cache() is None
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "user"))
    assert runtime.cache_dir() == str(tmp_path / "user")


def test_cache_threshold_from_the_environment(monkeypatch):
    monkeypatch.delenv(runtime.MIN_COMPILE_VAR, raising=False)
    assert runtime.min_compile_seconds() == 0.5
    monkeypatch.setenv(runtime.MIN_COMPILE_VAR, " 0 ")
    assert runtime.min_compile_seconds() == 0.0
    monkeypatch.setenv(runtime.MIN_COMPILE_VAR, "1.25")
    assert runtime.min_compile_seconds() == 1.25
    for bad in ("fast", "-1", "nan"):
        monkeypatch.setenv(runtime.MIN_COMPILE_VAR, bad)
        with pytest.raises(ValueError, match=f"{runtime.MIN_COMPILE_VAR}='{bad}' is invalid"):
            runtime.min_compile_seconds()
