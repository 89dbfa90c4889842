"""The CPU settings of `mtaps_jax._xla`: importing the package changes no setting; the
console scripts and `configure_cpu` give XLA its CPU settings; the package's programs
carry the per-program one."""

import os
import subprocess
import sys

import jaxlib
import pytest

from mtaps_jax import _xla

FLAG = _xla.CPU_FLAGS[0]
OPTION = "=".join(_xla.BACKEND_OPTIONS[0])
DEFAULTS = f"{FLAG} {_xla.EXTRA_OPTIONS_FLAG}={OPTION}"
"""What `configure_cpu(devices=False)` adds to empty XLA_FLAGS."""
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
    assert _xla.configure_cpu(env) == ()
    assert "XLA_FLAGS" not in env


def test_version_parsing():
    assert _xla._version("0.10.2") == (0, 10)
    assert _xla._version("0.11.0rc1") == (0, 11)


def _flags_after(code: str, **extra) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", _xla.OPT_OUT, "EQX_ON_ERROR")} | extra
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip()


_SETTINGS = ("import os, sys, jax, equinox._errors as E\n"
             "def settings(): return (os.environ.get('XLA_FLAGS'), jax.config.jax_enable_x64, E.EQX_ON_ERROR)\n")


def test_importing_the_package_changes_no_setting():
    # The package and every submodule: XLA_FLAGS, float64 and equinox's error mode.
    code = _SETTINGS + (
        "before = settings()\n"
        "import importlib, pkgutil, mtaps_jax\n"
        "names = [m.name for m in pkgutil.walk_packages(mtaps_jax.__path__, 'mtaps_jax.')]\n"
        "for name in names: importlib.import_module(name)\n"
        "print(len(names), before == settings(), settings())")
    count, same, after = _flags_after(code).split(" ", 2)
    assert int(count) > 40 and same == "True", after


def test_configure_cpu_sets_the_flags_before_any_computation():
    code = "import os, mtaps_jax; mtaps_jax.configure_cpu(devices=False); print(os.environ.get('XLA_FLAGS', ''))"
    assert _flags_after(code) == DEFAULTS


def test_configure_cpu_keeps_a_users_flags():
    code = "import os, mtaps_jax; mtaps_jax.configure_cpu(devices=False); print(os.environ.get('XLA_FLAGS', ''))"
    assert _flags_after(code, XLA_FLAGS="--xla_force_host_platform_device_count=2") == (
        f"--xla_force_host_platform_device_count=2 {DEFAULTS}")


def test_configure_cpu_after_a_computation_changes_nothing_and_warns():
    # XLA has read its flags; a changed XLA_FLAGS would claim a setting not in force.
    code = ("import os, warnings, jax.numpy as jnp, mtaps_jax; jnp.ones(2).block_until_ready()\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always'); added = mtaps_jax.configure_cpu()\n"
            "print(repr(os.environ.get('XLA_FLAGS', '')), added, 'first computation' in str(w[0].message))")
    assert _flags_after(code) == "'' () True"


def test_the_console_scripts_set_what_they_need():
    code = _SETTINGS + (
        "from mtaps_jax import commands\n"
        "commands.configure_process()\n"
        "x64 = jax.config.jax_enable_x64\n"
        "with commands.error_checks_as_nan(): during = E.EQX_ON_ERROR\n"
        "print(x64, during, E.EQX_ON_ERROR, jax.device_count(), settings()[0])")
    x64, during, after, devices, flags = _flags_after(code).split(" ", 4)
    assert (x64, during, after) == ("True", "nan", "raise")
    assert flags.startswith(DEFAULTS) and int(devices) == _xla.cpu_cores()


def test_a_users_diffeqsolve_still_raises_after_a_simulate():
    # The package never sets equinox's mode, so a user's own program on a grid of the
    # same length still gets diffrax's check of its save times.
    code = _SETTINGS + (
        "jax.config.update('jax_enable_x64', True)\n"
        "import diffrax, jax.numpy as jnp, mtaps_jax as m\n"
        "p = m.preset('prototype', 'calm', 'none')\n"
        "ts = jnp.linspace(0.0, 1.0, 11)\n"
        "jax.block_until_ready(jax.jit(lambda p, ts: m.simulate(p, ts, throw=False).q)(p, ts))\n"
        "mode = E.EQX_ON_ERROR\n"
        "def solve(ts): return diffrax.diffeqsolve(diffrax.ODETerm(lambda t, y, a: -y), diffrax.Tsit5(), 0.0, 1.0, 0.1, 1.0,\n"
        "    saveat=diffrax.SaveAt(ts=ts)).ys\n"
        "try:\n"
        "    jax.block_until_ready(jax.jit(solve)(ts[::-1])); print(mode, 'returned')\n"
        "except Exception as err: print(mode, 'raised', 'saveat.ts must be increasing' in str(err))")
    assert _flags_after(code) == "raise raised True"


def test_the_package_programs_carry_the_emitter_option():
    # An option XLA does not know fails the compile: the ones given are taken.
    f = _xla.jit(lambda x: 2.0 * x)
    assert float(f(1.5)) == 3.0
    assert _xla.COMPILER_OPTIONS == {"xla_cpu_use_fusion_emitters": False}
    with pytest.raises(Exception, match="No such compile option"):
        _xla.jit(lambda x: 2.0 * x, compiler_options={"xla_no_such_option": True})(1.5)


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
    monkeypatch.setattr(commands, "configure_cpu", lambda **kw: seen.append(True))
    assert commands.main(["params", "--no-such-option"]) == commands.EXIT_BAD_INPUT  # refused by the parser
    assert seen == [True]


def test_the_backend_option_is_in_force():
    # A loop moving 32 KiB an iteration, 32 times XLA's default threshold: compiled into
    # one function (a call marked `xla_cpu_small_call`) only with the option given.
    code = ("import jax, jax.numpy as jnp, mtaps_jax\n"
            "mtaps_jax.configure_cpu(devices=False)\n"
            "f = lambda x: jax.lax.while_loop(lambda c: c[0] < 10, lambda c: (c[0] + 1, 1.01 * c[1]), (0, x))[1]\n"
            "print('xla_cpu_small_call' in jax.jit(f).lower(jnp.ones(4096)).compile().as_text())")
    assert _flags_after(code) == "True"
    assert _flags_after(code, **{_xla.OPT_OUT: "0"}) == "False"


def test_importing_the_package_does_not_set_the_backend_option():
    code = ("import jax, jax.numpy as jnp, mtaps_jax\n"
            "f = lambda x: jax.lax.while_loop(lambda c: c[0] < 10, lambda c: (c[0] + 1, 1.01 * c[1]), (0, x))[1]\n"
            "print('xla_cpu_small_call' in jax.jit(f).lower(jnp.ones(4096)).compile().as_text())")
    assert _flags_after(code) == "False"


def test_a_package_program_runs_inside_a_users_jit():
    # JAX takes compiler options on the outermost jit only: under a user's jit (and
    # vmap) the package's jitted functions fall back to a plain jit.
    import jax
    import jax.numpy as jnp

    f = _xla.jit(lambda x: jnp.sin(x) * 2.0)
    x = jnp.linspace(0.0, 1.0, 3)
    assert jnp.allclose(jax.jit(f)(x), f(x))
    assert jnp.allclose(jax.jit(jax.vmap(f))(x), f(x))
    assert jnp.allclose(jax.grad(lambda y: f(y).sum())(x), 2.0 * jnp.cos(x))
