"""The output rules every command follows, checked before anything runs: each output's
folder exists and is writable, the path is not a folder, no two outputs are one file,
a plot's name says it is an image, an existing file is kept unless `--force`. One rule
for `--out` in a command that writes a set of files: a prefix, any extension of the
set stripped; `-` is standard output where one file is written, refused elsewhere."""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path

from .._errors import ParameterError

STDOUT = "-"
IMAGE_SUFFIXES = (".png",)
"""What a plot may be named: the plots are drawn as PNG, so only `.png` says truly
what the file holds."""


@dataclasses.dataclass(frozen=True)
class Output:
    """One file a command will write: the option that names it, its path, and whether
    it is an image."""

    option: str
    path: Path
    image: bool = False


def out_prefix(text: str, option: str, suffixes: tuple[str, ...]) -> str:
    """`--out`'s prefix for a set of files with `suffixes` (`grid.csv` and `grid` both
    give `grid`, so the set is `grid.csv`, `grid.json`); `-` is refused (several
    files cannot share standard output)."""
    if text == STDOUT:
        raise ParameterError(
            f"{option} - : {option} writes {len(suffixes)} files ({', '.join('OUT' + s for s in suffixes)}), which "
            "cannot share standard output; give a prefix, or --json to print the result"
        )
    if not text.strip() or text.endswith(("/", os.sep)):
        raise ParameterError(f"{option} {text!r}: give a file prefix such as results/grid")
    for s in suffixes:
        if text.endswith(s) and len(text) > len(s):
            return text[: -len(s)]
    return text


def sidecar(path) -> Path:
    """A trajectory CSV's metadata sidecar, `FILE.csv.json` (docs/data.md)."""
    path = Path(path)
    return path.with_name(path.name + ".json")


def check_outputs(outputs, *, force: bool) -> None:
    """Raise `ParameterError` naming the option and file for the first output that
    cannot be written as asked (see the module's rules). Call it before any compile."""
    seen: dict[Path, str] = {}
    for out in outputs:
        path, where = out.path, f"{out.option} {out.path}"
        if str(path) == STDOUT:
            raise ParameterError(f"{where}: '-' (standard output) is only for an option that writes one text file")
        if out.image and path.suffix.lower() not in IMAGE_SUFFIXES:
            raise ParameterError(f"{where}: a plot is a PNG image; name it with {' or '.join(IMAGE_SUFFIXES)}")
        key = Path(os.path.abspath(path))
        if key in seen:
            raise ParameterError(f"{where}: the same file as {seen[key]}; give each output its own name")
        seen[key] = where
        if path.is_dir():
            raise ParameterError(f"{where}: is a folder; give a file name inside it")
        folder = key.parent
        if not folder.is_dir():
            raise ParameterError(f"{where}: folder {path.parent} does not exist; create it first")
        try:  # a real probe: permission bits say nothing to root or on a read-only mount
            tempfile.TemporaryFile(dir=folder).close()
        except OSError as err:
            raise ParameterError(
                f"{where}: folder {path.parent} is not writable ({err.strerror}); choose another folder"
            ) from None
        if path.exists() and not force:
            raise ParameterError(f"{where}: {path} exists; pass --force to overwrite it")
        if path.exists() and not os.access(path, os.W_OK):
            raise ParameterError(f"{where}: {path} is not writable")
