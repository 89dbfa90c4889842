"""Every case of tests/cli_cases.toml gets the outcome it expects (tests/cli_cases.py):
a one-line error naming the field, a warning naming the value, or a valid run; never a
traceback, never a silent acceptance."""

import pytest
from cli_cases import load_cases, run_case, verdict

CASES = load_cases()


def test_enough_cases_across_every_command():
    from mtaps_jax.commands import COMMANDS

    assert len(CASES) >= 200
    names = {c["argv"][0] for c in CASES if c["argv"]}
    assert {m.__name__.rsplit(".", 1)[1].replace("_", "-") for m in COMMANDS} <= names


@pytest.mark.parametrize("case", CASES, ids=[c["id"] for c in CASES])
def test_case(case, tmp_path):
    outcome = run_case(case, tmp_path)
    assert verdict(case, outcome) == "pass", (
        f"expected {case['expect']} naming {case.get('match', '')!r}, got {outcome.kind} "
        f"(exit {outcome.code}):\n{outcome.stderr}"
    )
