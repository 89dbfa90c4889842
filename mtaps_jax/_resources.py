"""The files the package's commands read at run time, installed with it: the paper's
numbers and tables (`paper/`), the committed Table 2 fit (`identified/`), the
committed reproduction, whose calibration `mtaps reproduce --quick` reads (`report/`),
the tune configurations with the committed gain tables (`tuning/`) and a ship-motion
record for `--sea-record` (`ships/`).

They live in `mtaps_jax/resources/` and are read through `importlib.resources`, so an
installed wheel finds them as a checkout does; the wheel carries the text files
(CSV, JSON, Markdown, TOML), the repository also the figures beside them.
`mtaps_jax/resources/README.md` lists every file and the command that writes it."""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from ._errors import ParameterError

PACKAGE = __package__ or "mtaps_jax"
ROOT: Traversable = resources.files(PACKAGE).joinpath("resources")
LABEL = f"{PACKAGE}/resources"
"""How results name a packaged file: by its place in the package, the same in a
checkout and in an installed wheel (`label`)."""
TUNE_CONFIGS = "tuning"
"""The folder of the packaged tune configurations (`tune --config NAME`)."""
DEFAULT_TUNE = "full-scale"
SHIP_RECORDS = "ships"
"""The folder of the packaged ship-motion records (`--sea-record NAME`)."""


def resource(*parts: str) -> Traversable:
    """The packaged file `mtaps_jax/resources/<parts>`, an `importlib.resources`
    traversable (`.read_text()`, `.is_file()`; a `pathlib.Path` in an ordinary install),
    for example `resource("tuning", "gains-full-scale.json")`, the committed full-scale
    gain table. It may not exist: the readers say so, naming the file."""
    return ROOT.joinpath(*parts)


def readable(path: str | Path | Traversable) -> Traversable:
    """`path` as something to read: a packaged resource as it is, a path as a `Path`."""
    return path if isinstance(path, Traversable) else Path(path)


def label(path: str | Path | Traversable) -> str:
    """The name a result records for a file it read: `mtaps_jax/resources/...` for a
    packaged one, else its path as given."""
    try:
        rel = Path(str(path)).resolve().relative_to(Path(str(ROOT)).resolve())
    except ValueError:
        return str(path)
    return LABEL if rel == Path() else f"{LABEL}/{rel.as_posix()}"


def tune_configs() -> dict[str, Traversable]:
    """The packaged tune configurations by name (`full-scale` for `tuning/full-scale.toml`)."""
    return _packaged(TUNE_CONFIGS, ".toml")


def _packaged(folder: str, suffix: str) -> dict[str, Traversable]:
    root = ROOT.joinpath(folder)
    return {f.name.removesuffix(suffix): f for f in sorted(root.iterdir(), key=lambda f: f.name)
            if f.name.endswith(suffix)}


def ship_record(name: str) -> Traversable:
    """The ship-motion record `--sea-record name` names: an existing file, else the
    packaged record of that name (`ship-ss3-irregular` for `ships/ship-ss3-irregular.csv`,
    written by `data/make_ship_record.py`), so that the documented example runs from any
    folder; a missing path is left to the record reader, which names it, and a bare
    name that is neither is an error listing the packaged names."""
    if Path(name).is_file():
        return Path(name)
    packaged = _packaged(SHIP_RECORDS, ".csv")
    if name in packaged:
        return packaged[name]
    if name.endswith(".csv") or "/" in name or "\\" in name:
        return Path(name)  # the record reader names the missing file
    raise ParameterError(f"--sea-record {name}: neither a file nor a packaged ship-motion record; the packaged "
                         f"records are {', '.join(packaged)}, or give a record CSV's path (docs/data.md)")


def tune_config(name: str) -> Traversable:
    """The configuration `--config name` names: an existing file, else the packaged
    configuration of that name; neither is an error listing the packaged names."""
    if Path(name).is_file():
        return Path(name)
    packaged = tune_configs()
    if name in packaged:
        return packaged[name]
    looks_like_path = name.endswith(".toml") or "/" in name or "\\" in name
    raise ParameterError(
        f"--config {name}: " + ("no such file" if looks_like_path else "neither a file nor a packaged configuration")
        + f"; the packaged configurations are {', '.join(packaged)} (for example `--config {DEFAULT_TUNE}`), "
        "or give a TOML file's path (docs/tuning.md)")
