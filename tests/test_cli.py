"""The `mtaps` command, called in-process (its logic), plus one real subprocess."""

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mtaps_jax.cli import main

SHORT = ["--duration", "6", "--save-rate", "10"]
ROOT = Path(__file__).resolve().parent.parent


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_json(capsys):
    code, out, err = run(capsys, "simulate", "--json", *SHORT)
    assert code == 0, err
    r = json.loads(out)
    assert r["schema_version"] == 1
    angles = {"theta1", "psi1", "theta2", "psi2"}
    assert set(r["amplitude_deg"]) == angles
    assert set(r["reduction_pct"]) == angles | {"mean"}
    assert set(r["projected_area_m2"]) == {"aspd", "sbp"}
    assert len(r["peak_tension_N"]) == 4 and len(r["tension_band_N"]) == 4
    assert set(r["peak_operator_force_N"]) == {"in_plane", "out_of_plane"}
    assert set(r["saturation_pct"]) == {"tension", "operator"}
    assert r["safe_force_N"] == pytest.approx(239.0, abs=0.05)
    assert "settling_time_s" in r
    assert r["min_cable_tension_N"] > 0  # the hoist cable stays taut
    assert all(np.isfinite(v) for v in r["amplitude_deg"].values())


def test_simulate_reports_the_transients_settling(capsys):
    """After the paper's 10 deg sway, high gains bring the SBP to the run from rest
    within seconds (the tuning issue measured 1.3 to 1.7 s at full scale); without
    control the lightly damped pendulum has not settled in 12 s; from rest: n/a."""
    base = ["simulate", "--json", "--preset", "full-scale", "--sea", "ss3", "--duration", "12"]
    sway = ["--initial-deg", "theta1=10,theta2=10"]
    code, out, err = run(capsys, *base, *sway, "--set", "K=256000", "--set", "B=153600")
    assert code == 0, err
    r = json.loads(out)
    assert r["transient_status"] == "settled" and 0.5 < r["transient_settling_s"] < 3.0
    code, out, err = run(capsys, *base, *sway, "--control", "none")
    r = json.loads(out)
    assert r["transient_settling_s"] is None and r["transient_status"] == "not settled within the run"
    code, out, err = run(capsys, *base)
    r = json.loads(out)
    assert r["transient_settling_s"] is None and r["transient_status"].startswith("n/a")


def test_simulate_none_has_no_reduction(capsys):
    code, out, _ = run(capsys, "simulate", "--json", "--control", "none", *SHORT)
    assert code == 0 and "reduction_pct" not in json.loads(out)


def test_gain_options_and_set(capsys):
    _, base, _ = run(capsys, "simulate", "--json", *SHORT)
    _, out, _ = run(capsys, "simulate", "--json", "--K", "100", "--set", "B=10", *SHORT)
    assert json.loads(out)["amplitude_deg"] != json.loads(base)["amplitude_deg"]


def test_csv_plot_and_sidecar(capsys, tmp_path):
    csv, png = tmp_path / "run.csv", tmp_path / "run.png"
    args = ["simulate", "--control", "hmclm", "--csv", str(csv), "--plot", str(png),
            "--initial-deg", "theta1=10,theta2=10", *SHORT]
    code, _, err = run(capsys, *args)
    assert code == 0, err
    assert f"mtaps: wrote {csv}, {csv}.json, {png}\n" in err  # what it wrote, on stderr as every command
    header = csv.read_text().splitlines()[0].split(",")
    assert header[0] == "time [s]" and "theta2 [deg]" in header and "tension_cmd_F [N]" in header
    assert "cable_tension [N]" in header
    assert all("[" in h and h.endswith("]") for h in header)
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (61, len(header))
    assert data[0, header.index("theta1 [deg]")] == pytest.approx(10.0)
    meta = json.loads((tmp_path / "run.csv.json").read_text())
    assert meta["preset"] == "prototype" and meta["control"] == "hmclm" and meta["synthetic"] is True
    assert meta["parameters"]["beta1"] == {"value": pytest.approx(20.0), "unit": "deg"}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # nothing is overwritten without --force
    before = csv.read_text()
    code, _, err = run(capsys, *args)
    assert code == 2 and "--force" in err and csv.read_text() == before
    code, out, err = run(capsys, *args, "--force", "--quiet")
    assert code == 0 and "wrote" not in err + out  # --quiet says nothing
    assert not list(tmp_path.glob(".*.tmp"))


def test_params_and_safety(capsys):
    code, out, _ = run(capsys, "params", "--preset", "full-scale", "--json", "--set", "K=123")
    p = json.loads(out)["parameters"]
    assert code == 0
    # K's plausible range: the full-scale band 2 delta = 2,354.4 N spanned at 60 deg to 0.01 deg of sway
    assert p["K"] == {"value": 123.0, "unit": "N/rad", "doc": p["K"]["doc"], "range": ">= 0",
                      "plausible": pytest.approx([2354.4 / math.radians(60), 2354.4 / math.radians(0.01)])}
    assert p["beta2"]["unit"] == "deg" and p["beta2"]["value"] == pytest.approx(20.0)
    for key in ("m1", "m2", "L1", "L2", "L_OD", "L_EF", "beta1", "B", "Ki", "Ko", "sbp_length",
                "joint_stiffness", "joint_damping", "cable_damping"):
        assert key in p
    code, out, _ = run(capsys, "safety", "--json")
    s = json.loads(out)
    assert code == 0 and set(s) == {"slip_limit_N", "tip_limit_N", "safety_factor", "safe_force_N"}
    _, out, _ = run(capsys, "safety", "--json", "--safety-factor", "1.0")
    assert json.loads(out)["safe_force_N"] == pytest.approx(286.79, abs=0.01)


@pytest.mark.parametrize(
    "argv,match",
    [
        (["simulate", "--set", "m2=-1"], "m2 = -1 kg is out of range"),
        (["simulate", "--set", "L1=0"], "L1"),
        (["simulate", "--set", "F_s=10", "--set", "delta=20"], "inverted"),
        (["simulate", "--set", "K=nan"], "not finite"),
        (["simulate", "--set", "Kp=3"], "unknown parameter 'Kp'"),
        (["simulate", "--set", "K"], "malformed --set"),
        (["simulate", "--preset", "tiny"], "unknown preset"),
        (["simulate", "--sea", "ss9"], "unknown sea"),
        (["simulate", "--control", "pid"], "unknown control"),
        (["simulate", "--initial-deg", "theta1=ten"], "not a number"),
        (["simulate", "--initial-deg", "phi=3"], "unknown angle 'phi'"),
        (["simulate", "--initial-deg", "theta1=95"], "outside"),
        (["simulate", "--duration", "-3"], "duration"),
        (["params", "--set", "beta1=inf"], "not finite"),
        (["simulate", "--duration", "inf"], "finite"),
        (["simulate", "--duration", "5", "--save-rate", "0.001"], "at least 7"),
        (["simulate", "--set", "L_OK=3"], "outlet K is on the wrong side"),
        (["safety", "--H", "0"], "H"),
        (["safety", "--mu", "nan"], "mu = nan must be finite"),
        (["safety", "--mu", "-1"], "mu = -1.0 must be >= 0"),
        (["safety", "--lean-deg", "90"], "lean_deg = 90.0 deg must lie in (0, 90)"),
        (["batch-eval", "--K", "1,x"], "comma-separated numbers"),
        (["batch-eval", "--sea", "ss3,ss9"], "unknown sea"),
    ],
)
def test_bad_input_exits_2_without_traceback(capsys, argv, match):
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert match in err and "Traceback" not in err
    assert err.startswith("mtaps: error:")


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "mtaps_jax.cli", "safety", "--json"], capture_output=True, text=True)
    assert r.returncode == 0 and json.loads(r.stdout)["tip_limit_N"] == pytest.approx(286.79, abs=0.01)
    r = subprocess.run([sys.executable, "-m", "mtaps_jax.cli", "simulate", "--sea", "nope"], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr


LAUNCHER = [sys.executable, "-c", "import _mtaps_jax_cli; _mtaps_jax_cli.main()"]
"""The console script `mtaps` as installed (`_mtaps_jax_cli:main`)."""
LONG_BATCH = ["batch-eval", "--sea", "ss3,ss4", "--control", "mtaps,hmclm", "--K", "1e3,2e3,3e3,4e3,5e3",
              "--duration", "20000", "--quiet"]
"""Minutes of solving: still running whenever a Ctrl-C comes in these tests."""


def _interrupted(after_s: float, tmp_path) -> subprocess.CompletedProcess:
    """The console script on `LONG_BATCH` with a Ctrl-C (SIGINT) `after_s` s in, its
    SIGINT at the default as in a terminal (a background job of a script ignores it)."""
    import signal
    import time

    out = tmp_path / "grid"
    p = subprocess.Popen([*LAUNCHER, *LONG_BATCH, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(after_s)
    sent = time.perf_counter()
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    r = subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)
    r.waited = time.perf_counter() - sent  # type: ignore[attr-defined]
    assert not list(tmp_path.iterdir()), "an interrupted command left a file"
    return r


@pytest.mark.parametrize("after_s", [0.5, 1.5, 8.0], ids=["at start-up", "while importing", "while solving"])
def test_ctrl_c_is_one_line_and_exit_130_from_the_first_instant(after_s, tmp_path):
    """A Ctrl-C ends the command with one line and status 130 whenever it comes, within
    `HELD_GRACE_S` (the launcher's watchdog bound; at start-up it ends at once, measured
    0.01 to 0.03 s beside a tune)."""
    r = _interrupted(after_s, tmp_path)
    assert r.returncode == 130, r.stderr
    assert r.stderr == "mtaps: interrupted; no output file was written or left half-written\n", r.stderr
    assert r.waited < HELD_GRACE_S, r.waited  # type: ignore[attr-defined]


HELD_IN_C = """
import sys
import numpy as np
import _mtaps_jax_cli as launcher
from mtaps_jax import cli

def held(argv=None):  # as cli.main: a Ctrl-C is one line and exit 130
    a = np.random.default_rng(0).standard_normal((2000, 2000))
    try:
        print("computing", file=sys.stderr, flush=True)
        np.linalg.eigvals(a)  # 10 s or more in LAPACK, which checks no signal
        return 0
    except KeyboardInterrupt:
        print(launcher.INTERRUPTED, file=sys.stderr, flush=True)
        return launcher.EXIT_INTERRUPTED

cli.main = held
launcher.main()
"""
"""The console script's launcher around a command whose main thread is held in
compiled code that runs no Python signal handler until it returns (XLA's compiler was
seen to hold a Ctrl-C back 47 s)."""
SWALLOWED = """
import sys
import _mtaps_jax_cli as launcher
from mtaps_jax import cli

class Finalised:
    def __del__(self):  # as a Ctrl-C arriving in a gc callback: Python can only report it
        raise KeyboardInterrupt

def swallowed(argv=None):
    Finalised()
    print("ran on", file=sys.stderr, flush=True)
    return 0

cli.main = swallowed
launcher.main()
"""
"""A command in which a `KeyboardInterrupt` is raised where Python only reports it."""


def test_a_ctrl_c_python_can_only_report_ends_the_command(tmp_path):
    """Raised in a finaliser (or JAX's gc callback), the Ctrl-C ends the command there with
    the one line and status 130: no "Exception ignored" traceback, and the command does
    not run on."""
    script = tmp_path / "swallowed.py"
    script.write_text(SWALLOWED)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 130, r.stderr
    assert r.stderr == "mtaps: interrupted; no output file was written or left half-written\n", r.stderr


HELD_GRACE_S = 4.0
"""The launcher ends such a command `GRACE_S` (1 s) after the Ctrl-C: 4 s leaves room
for a loaded machine, against the 10 s or more the held call takes."""


def test_ctrl_c_while_held_in_compiled_code_is_acted_on_at_once(tmp_path):
    """A Ctrl-C while the main thread is held in compiled code ends the command within
    the launcher's grace, with the one line and exit 130, not when the call returns."""
    import signal
    import time

    script = tmp_path / "held.py"
    script.write_text(HELD_IN_C)
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert p.stderr is not None
    assert p.stderr.readline() == "computing\n"
    time.sleep(0.3)
    sent = time.perf_counter()
    p.send_signal(signal.SIGINT)
    _, rest = p.communicate(timeout=120)
    waited = time.perf_counter() - sent
    assert p.returncode == 130, rest
    assert rest == "mtaps: interrupted; no output file was written or left half-written\n", rest
    assert waited < HELD_GRACE_S, waited


def test_calm_sea_gives_null_reductions_in_strict_json(capsys):
    code, out, _ = run(capsys, "simulate", "--json", "--sea", "calm", *SHORT)
    assert code == 0
    r = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert r["reduction_pct"]["mean"] is None


def test_failed_solve_reports_one_line(capsys):
    code, _, err = run(capsys, "simulate", "--max-steps", "5", "--quiet", *SHORT)
    assert code == 3
    assert re.match(r"mtaps: error: mtaps_jax: \d+ of \d+ runs: the ODE solve failed", err) and "Traceback" not in err
    assert err.count("\n") == 1
    # the command line's own remedies, less the option already given (--max-steps)
    assert "Likely cause:" in err and "--solver ros34pw2" in err and "--rtol" in err and "higher --max-steps" not in err


def test_a_solve_failed_on_an_absurd_sea_names_the_sea(capsys):
    """A run that fails because its sea is absurd says so first (no solver setting
    fixes a roll of 1e6 deg), where it said no parameter was outside its range."""
    code, _, err = run(capsys, "simulate", "--sea", "sine:roll=1e6@13", "--quiet", *SHORT)
    assert code == 3
    *_, error = err.strip().splitlines()
    assert "Likely cause: the sea 'sine:roll=1e6@13' (roll amplitude 1e+06 deg is beyond the 30 deg" in error


def test_output_names_and_modes(capsys, tmp_path):
    csv = tmp_path / "run.json"  # a CSV named .json keeps its sidecar apart
    assert run(capsys, "simulate", "--csv", str(csv), *SHORT)[0] == 0
    assert (tmp_path / "run.json.json").exists()
    assert csv.read_text().startswith("time [s],")
    umask = os.umask(0)
    os.umask(umask)
    assert (csv.stat().st_mode & 0o777) == (0o666 & ~umask)


def test_batch_eval_failed_solve_reports_one_line(capsys):
    code, _, err = run(capsys, "batch-eval", "--sea", "ss3", "--duration", "6", "--set", "rigid_clamp=0",
                       "--set", "joint_stiffness=1e10", "--quiet")
    assert code == 3
    *warnings, error = err.strip().splitlines()  # the implausible stiffness is warned before the run
    assert all(w.startswith("mtaps: warning:") for w in warnings) and "joint_stiffness = 1e+10" in warnings[0]
    assert re.match(r"mtaps: error: mtaps_jax: \d+ of \d+ runs: the ODE solve failed", error) and "Traceback" not in err
    assert "Likely cause: joint_stiffness" in error and "a stiff problem" in error


def test_explicit_L2_wins_over_the_uniform_beam_rule(capsys):
    _, out, _ = run(capsys, "params", "--json", "--set", "L2=0.625", "--set", "sbp_length=2")
    assert json.loads(out)["parameters"]["L2"]["value"] == pytest.approx(0.625)


def _summary_of(irregular: bool) -> dict:
    """A result as `simulate --json` gives it, with round numbers (the text summary's input)."""
    angles = lambda v: {"theta1": v, "psi1": 2 * v, "theta2": v, "psi2": 2 * v}  # noqa: E731
    reduction = dict.fromkeys(("theta1", "psi1", "theta2", "psi2", "mean"), 90.0)
    r = {"preset": "prototype", "sea": "jonswap:Hs=0.5;Tp=5;heading=60", "control": "mtaps", "duration_s": 60.0,
         "initial_state_deg": dict.fromkeys(("theta1", "psi1", "theta2", "psi2"), 0.0),
         "amplitude_definition": "half of max - min over the last third of the run", "amplitude_deg": angles(0.05),
         "reduction_pct": reduction, "settling_time_s": None, "settling_status": "n/a: the run starts at rest",
         "transient_settling_s": None, "transient_status": "n/a: the run starts at rest", "transient_band_deg": 0.5,
         "projected_area_m2": {"aspd": 1e-5, "sbp": 4e-5}, "peak_tension_N": [7.5, 18.9, 19.0, 7.8],
         "tension_band_N": [[4.905, 44.145]] * 4, "saturation_pct": {"tension": 0.0, "operator": 0.0},
         "validity": {"valid": True, "warnings": [], "min_cable_tension_N": 118.4, "min_cable_tension_ratio": 0.88,
                      "static_cable_tension_N": 134.2, "slack_fraction": 0.1, "slack_time_pct": 0.0}}
    if irregular:
        r.update(rms_deg=angles(0.025), significant_amplitude_deg=angles(0.05), most_probable_max_deg=angles(0.1),
                 exposure_s=10800.0, reduction_significant_pct=reduction)
    return r


def test_the_text_summary_explains_its_terms_and_an_irregular_sea_s_significant_amplitude(capsys):
    """The summary names the angles and lines, notes the rigid clamp's identical rows
    (not the joint's), gives an irregular sea's significant amplitudes in deg (a regular
    sea's none), and its last line points to the table of terms in docs/cli.md."""
    from mtaps_jax.commands.simulate import SUMMARY_TERMS, _print_summary

    _print_summary(_summary_of(irregular=True), rigid=True)
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert "theta2, psi2 the SBP's" in lines[1] and "theta2 = theta1 and psi2 = psi1" in lines[2]
    assert "  significant psi1       0.100 deg (RMS 0.050 deg)  reduction   90.0 %  most probable max 0.200 deg" in lines
    assert "  mean significant reduction 90.0 %" in lines and "largest |angle| in 3 h" in out
    assert "F (front arm), N, S (side arms), K (boom)" in out and "band 4.9 to 44.1 N" in out
    assert lines[-1] == f"  terms: {SUMMARY_TERMS}; every value: --json"
    assert "### The text summary" in (ROOT / "docs" / "cli.md").read_text()
    _print_summary(_summary_of(irregular=False), rigid=False)
    out = capsys.readouterr().out
    assert "rigid clamp" not in out and "significant" not in out
