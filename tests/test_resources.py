"""The package's data (`mtaps_jax/_resources.py`, mtaps_jax/resources/): every file a
command reads is there, once, read through importlib.resources, named by its place in
the package, and of a kind the wheel carries (CI installs the wheel and runs the
commands outside the checkout: `.ci/wheel-check`)."""

import fnmatch
import hashlib
import tomllib
from pathlib import Path

import pytest

from mtaps_jax import _resources
from mtaps_jax._errors import ParameterError
from mtaps_jax.paper import inputs, table2

ROOT = Path(__file__).resolve().parent.parent
RESOURCES = ROOT / "mtaps_jax" / "resources"
READ_AT_RUN_TIME = {
    "the paper's numbers": inputs.NUMBERS_CSV,
    "Table 2": table2.TABLE2_CSV,
    "the Table 2 fit": inputs.TABLE2_FIT,
    "the committed reproduction": inputs.COMMITTED_REPORT,
    **{f"the {k} gain table": v for k, v in inputs.TUNED_TABLES.items()},
    **{f"the {k} tune configuration": v for k, v in _resources.tune_configs().items()},
    "the ship-motion record": _resources.ship_record("ship-ss3-irregular"),
    "the ship-motion record's sidecar": _resources.resource("ships", "ship-ss3-irregular.csv.json"),
}
REPOSITORY_FOLDERS = ("data", "tuning", "identification", "docs", "benchmarks", "tests")
"""Where the files lived before they moved into the package, and the other folders a
stale copy could sit in."""


def _wheel_patterns() -> list[str]:
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return doc["tool"]["setuptools"]["package-data"]["mtaps_jax"]


def _in_wheel(rel: str) -> bool:
    """Whether `rel` (relative to mtaps_jax/) matches a package-data pattern, as
    setuptools reads `**` (any depth, none included)."""
    return any(fnmatch.fnmatch(rel, p) or fnmatch.fnmatch(rel, p.replace("/**/", "/")) for p in _wheel_patterns())


@pytest.mark.parametrize("what", sorted(READ_AT_RUN_TIME))
def test_every_file_a_command_reads_is_packaged_and_in_the_wheel(what):
    res = READ_AT_RUN_TIME[what]
    assert res.is_file(), f"{what}: {res} is missing"
    label = _resources.label(res)
    assert label.startswith("mtaps_jax/resources/"), label
    rel = label.removeprefix("mtaps_jax/")
    assert _in_wheel(rel), f"{what} ({rel}) is not matched by pyproject's package-data, so a wheel lacks it"


def test_the_wheel_patterns_leave_out_the_figures_and_take_every_text_file():
    files = [p.relative_to(RESOURCES.parent).as_posix() for p in RESOURCES.rglob("*") if p.is_file()]
    figures = [f for f in files if f.endswith((".png", ".gif"))]
    assert figures and not any(_in_wheel(f) for f in figures)
    text = [f for f in files if f.endswith((".csv", ".json", ".md", ".toml"))]
    assert len(text) + len(figures) == len(files), sorted(set(files) - set(text) - set(figures))
    assert all(_in_wheel(f) for f in text)


def test_each_packaged_file_is_the_only_copy_in_the_repository():
    digest = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    packaged = {digest(p): p for p in RESOURCES.rglob("*") if p.is_file()}
    copies = [(p, packaged[d]) for folder in REPOSITORY_FOLDERS for p in (ROOT / folder).rglob("*")
              if p.is_file() and p.stat().st_size > 0 and (d := digest(p)) in packaged]
    assert not copies, copies


def test_a_label_names_a_packaged_file_by_its_place_and_any_other_by_its_path(tmp_path):
    assert _resources.label(_resources.resource("paper", "paper_numbers.csv")) == \
        "mtaps_jax/resources/paper/paper_numbers.csv"
    assert _resources.label(_resources.ROOT) == "mtaps_jax/resources"
    assert _resources.label(RESOURCES / "tuning" / "prototype.toml") == "mtaps_jax/resources/tuning/prototype.toml"
    assert _resources.label(tmp_path / "mine.json") == str(tmp_path / "mine.json")
    assert _resources.label("relative/mine.json") == "relative/mine.json"


def test_a_tune_configuration_is_named_or_a_file(tmp_path, monkeypatch):
    names = _resources.tune_configs()
    assert set(names) == {"full-scale", "full-scale-irregular", "prototype", "prototype-irregular",
                          "sea-schedule-full-scale"}
    assert _resources.tune_config("full-scale").read_text() == (RESOURCES / "tuning" / "full-scale.toml").read_text()
    mine = tmp_path / "full-scale"  # a file of the same name in the working folder wins
    mine.write_text("preset = 'prototype'\n")
    monkeypatch.chdir(tmp_path)
    assert _resources.tune_config("full-scale") == Path("full-scale")
    with pytest.raises(ParameterError, match=r"--config nosuch: neither a file nor a packaged configuration.*"
                                             r"full-scale-irregular, full-scale, prototype-irregular, prototype"):
        _resources.tune_config("nosuch")
    with pytest.raises(ParameterError, match=r"--config gone\.toml: no such file; the packaged"):
        _resources.tune_config("gone.toml")


def test_the_readers_take_a_packaged_file_and_a_path_alike(tmp_path):
    path = tmp_path / "numbers.csv"
    path.write_text(inputs.NUMBERS_CSV.read_text())
    assert inputs.paper_numbers(path) == inputs.paper_numbers()
    assert inputs.paper_numbers(str(path)) == inputs.paper_numbers()
    fit = tmp_path / "fit.json"
    fit.write_text(inputs.TABLE2_FIT.read_text())
    assert inputs.read_table2_fit(fit) == inputs.read_table2_fit()
    assert inputs.tuned_rows(str(inputs.TUNED_TABLES["full-scale"]))["source"] == \
        "mtaps_jax/resources/tuning/gains-full-scale.json"


def test_a_ship_record_is_named_or_a_file(tmp_path, monkeypatch):
    """`--sea-record ship-ss3-irregular` works from any folder; a file of that name wins;
    a bare unknown name lists the packaged ones; a missing path is the reader's to name.
    The packaged record is small, covers the documented 300 s run, and its sidecar's
    significant amplitudes are its own series' (2 x RMS)."""
    import json

    import numpy as np

    from mtaps_jax.sea.records import read_record

    packaged = _resources.ship_record("ship-ss3-irregular")
    assert Path(str(packaged)) == RESOURCES / "ships" / "ship-ss3-irregular.csv"
    assert Path(str(packaged)).stat().st_size < 300_000
    rec = read_record(packaged, motion_only=True)
    meta = json.loads((RESOURCES / "ships" / "ship-ss3-irregular.csv.json").read_text())
    assert rec.time[0] == 0 and rec.time[-1] >= 300 and meta["sea"] == "ss3-irregular;seed=1"
    got = {"roll_deg": 2 * np.degrees(np.std(rec["roll"])), "pitch_deg": 2 * np.degrees(np.std(rec["pitch"])),
           "heave_m": 2 * np.std(rec["heave"])}
    assert got == pytest.approx(meta["significant_amplitude"], rel=1e-3)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "ship-ss3-irregular").write_text("time [s],roll [deg],pitch [deg]\n")
    assert _resources.ship_record("ship-ss3-irregular") == Path("ship-ss3-irregular")
    with pytest.raises(ParameterError, match="--sea-record nosuch: neither a file nor a packaged ship-motion record; "
                                             "the packaged records are ship-ss3-irregular"):
        _resources.ship_record("nosuch")
    assert _resources.ship_record("gone.csv") == Path("gone.csv")
