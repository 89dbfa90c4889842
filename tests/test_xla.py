"""The CPU settings that `mtaps_jax` adds to XLA_FLAGS (`mtaps_jax._xla`)."""

import os
import subprocess
import sys

import jaxlib
import pytest

from mtaps_jax import _xla

FLAG = _xla.CPU_FLAGS[0]
OPTION = "=".join(_xla.BACKEND_OPTIONS[0])
DEFAULTS = f"{FLAG} {_xla.EXTRA_OPTIONS_FLAG}={OPTION}"
"""What the import adds to empty XLA_FLAGS."""
pytestmark = pytest.mark.skipif(
    not _xla.TESTED_JAXLIB[0] <= _xla._version(jaxlib.__version__) < _xla.TESTED_JAXLIB[1],
    reason="the flag is only given to the jaxlib versions it was measured on",
)


def test_added_to_empty_flags():
    assert _xla.merged_flags("") == (DEFAULTS, (FLAG, OPTION))


def test_appended_to_other_flags():
    flags, _ = _xla.merged_flags("--xla_force_host_platform_device_count=4")
    assert flags == f"--xla_force_host_platform_device_count=4 {DEFAULTS}"


def test_a_users_setting_wins():
    assert _xla.merged_flags("--xla_cpu_use_fusion_emitters=true") == (
        f"--xla_cpu_use_fusion_emitters=true {_xla.EXTRA_OPTIONS_FLAG}={OPTION}", (OPTION,))
    key = _xla.BACKEND_OPTIONS[0][0]
    mine = f"{_xla.EXTRA_OPTIONS_FLAG}=a=1,{key}=0"
    assert _xla.merged_flags(mine) == (f"{mine} {FLAG}", (FLAG,))


def test_the_backend_option_joins_a_users_other_options():
    flags, added = _xla.merged_flags(f"{FLAG} {_xla.EXTRA_OPTIONS_FLAG}=a=1,b=2 --xla_dump_to=/tmp/x")
    assert flags == f"{FLAG} {_xla.EXTRA_OPTIONS_FLAG}=a=1,b=2,{OPTION} --xla_dump_to=/tmp/x"
    assert added == (OPTION,)


def test_a_users_option_in_any_of_repeated_backend_flags_wins():
    # XLA adds repeated --xla_backend_extra_options up, later keys over earlier ones.
    key = _xla.BACKEND_OPTIONS[0][0]
    mine = f"{FLAG} {_xla.EXTRA_OPTIONS_FLAG}={key}=1024 {_xla.EXTRA_OPTIONS_FLAG}=a=1"
    assert _xla.merged_flags(mine) == (mine, ())


def test_opt_out():
    env = {_xla.OPT_OUT: "0"}
    assert _xla.apply_cpu_flags(env) == ()
    assert "XLA_FLAGS" not in env


def test_version_parsing():
    assert _xla._version("0.10.2") == (0, 10)
    assert _xla._version("0.11.0rc1") == (0, 11)


def _flags_after(code: str, **extra) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", _xla.OPT_OUT)} | extra
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return out.stdout.strip()


def test_import_sets_the_flag_before_any_computation():
    assert _flags_after("import os, mtaps_jax; print(os.environ.get('XLA_FLAGS', ''))") == DEFAULTS


def test_import_keeps_a_users_flags():
    code = "import os, mtaps_jax; print(os.environ.get('XLA_FLAGS', ''))"
    assert _flags_after(code, XLA_FLAGS="--xla_force_host_platform_device_count=2") == (
        f"--xla_force_host_platform_device_count=2 {DEFAULTS}")


def test_nothing_changes_after_a_computation():
    # XLA has read its flags; a changed XLA_FLAGS would claim a setting not in force.
    code = "import os, jax.numpy as jnp; jnp.ones(2).block_until_ready(); import mtaps_jax; print(os.environ.get('XLA_FLAGS', ''))"
    assert _flags_after(code) == ""


def _devices_after(code: str, **extra) -> str:
    return _flags_after("from mtaps_jax import _xla; " + code + "; import jax; print(jax.device_count())", **extra)


def test_console_scripts_give_xla_a_cpu_device_per_core():
    assert _devices_after("_xla.apply_cpu_devices(cores=2)") == "2"
    assert _devices_after("_xla.apply_cpu_devices(cores=1)") == "1"


def test_cpu_devices_keep_a_users_count_and_the_opt_out():
    flags = f"{_xla.DEVICES_FLAG}=3"
    assert _devices_after("_xla.apply_cpu_devices(cores=2)", XLA_FLAGS=flags) == "3"
    assert _devices_after("_xla.apply_cpu_devices(cores=2)", **{_xla.OPT_OUT: "0"}) == "1"
    env = {"XLA_FLAGS": flags}
    assert _xla.apply_cpu_devices(env, cores=2) == () and env == {"XLA_FLAGS": flags}


def test_cpu_devices_unchanged_after_a_computation():
    code = "import jax.numpy as jnp; jnp.ones(2).block_until_ready(); _xla.apply_cpu_devices(cores=2)"
    assert _devices_after(code) == "1"


def test_the_cli_applies_it_before_parsing(monkeypatch):
    from mtaps_jax import commands

    seen = []
    monkeypatch.setattr(commands, "apply_cpu_devices", lambda: seen.append(True))
    assert commands.main(["params", "--no-such-option"]) == commands.EXIT_BAD_INPUT  # refused by the parser
    assert seen == [True]


def test_the_backend_option_is_in_force():
    # A loop moving 32 KiB an iteration, 32 times XLA's default threshold: compiled into
    # one function (a call marked `xla_cpu_small_call`) only with the option given.
    code = ("import jax, jax.numpy as jnp, mtaps_jax\n"
            "f = lambda x: jax.lax.while_loop(lambda c: c[0] < 10, lambda c: (c[0] + 1, 1.01 * c[1]), (0, x))[1]\n"
            "print('xla_cpu_small_call' in jax.jit(f).lower(jnp.ones(4096)).compile().as_text())")
    assert _flags_after(code) == "True"
    assert _flags_after(code, **{_xla.OPT_OUT: "0"}) == "False"
