"""The subprocess tier of the census (tests/cli_census_subprocess.py) on a few cases: a
clear error and a valid run through the console script, a Ctrl-C at start-up, and a
long job that reaches its timeout and is interrupted cleanly (not a hang)."""

from cli_cases import verdict
from cli_census_subprocess import LONG_JOB, environment, interrupt_at, run_case_subprocess, solved


def test_an_error_and_a_valid_run_are_classified_as_in_process(tmp_path):
    env = environment(tmp_path / "cache")
    error = {"argv": ["simulate", "--set", "Kp=3"], "expect": "error", "match": "unknown parameter 'Kp'"}
    outcome = run_case_subprocess(error, tmp_path / "error", env)
    assert (outcome.kind, outcome.code, verdict(error, outcome)) == ("error", 2, "pass"), outcome.stderr
    ok = {"argv": ["params"], "expect": "ok"}
    outcome = run_case_subprocess(ok, tmp_path / "ok", env)
    assert (outcome.kind, outcome.code, verdict(ok, outcome)) == ("ok", 0, "pass"), outcome.stderr


def test_a_long_job_at_its_timeout_is_interrupted_cleanly_not_a_hang(tmp_path):
    """The job ends at once on its Ctrl-C at the timeout: an accepted long job, not a hang."""
    case = {"argv": LONG_JOB, "expect": "ok"}
    outcome = run_case_subprocess(case, tmp_path / "long", environment(tmp_path / "cache"), timeout=6.0)
    assert outcome.timed_out and outcome.code == 130, outcome.stderr
    assert (outcome.kind, verdict(case, outcome)) == ("ok", "pass"), outcome.stderr


def test_a_ctrl_c_at_start_up_is_exit_130_and_leaves_nothing(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    row = interrupt_at([*LONG_JOB, "--out", "grid"], "start-up", folder, environment(tmp_path / "cache"))
    assert row["exit"] == 130 and not row["traceback"] and not row["left"], row


def test_a_case_run_to_its_end_is_judged_by_its_solved_expectation():
    """A case whose real run rightly warns on its result carries `solved_expect`, which
    this tier judges it by (the in-process tier, stopping before the fit, by `expect`)."""
    case = {"argv": ["identify"], "expect": "ok", "solved_expect": "warning", "solved_match": "residual"}
    assert solved(case)["expect"] == "warning" and solved(case)["match"] == "residual"
    assert solved({"argv": ["params"], "expect": "ok"})["expect"] == "ok"
