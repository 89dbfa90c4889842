"""The documentation: the API reference lists every public name (the site itself is
built with `mkdocs build --strict` in CI, which fails on a broken link or reference)."""

import re
import shlex
from pathlib import Path

import mtaps_jax

DOCS = Path(__file__).resolve().parent.parent / "docs"
LAYERS = ("model", "sea", "analysis", "identification", "viz", "tuning", "paper", "commands", "cli")


def test_the_api_reference_lists_every_public_name():
    listed = set(re.findall(r"^::: mtaps_jax\.(\w+)$", (DOCS / "api" / "index.md").read_text(), flags=re.M))
    public = {n for n in dir(mtaps_jax) if not n.startswith("_") and n not in LAYERS}
    assert public - listed == set(), "add them to docs/api/index.md"
    assert listed - public == set(), "docs/api/index.md names what mtaps_jax does not export"


def test_every_layer_has_its_reference_page():
    pages = "".join(p.read_text() for p in (DOCS / "api").glob("*.md"))
    modules = {f"{layer}.{p.stem}" for layer in LAYERS[:7] for p in (DOCS.parent / "mtaps_jax" / layer).glob("[!_]*.py")}
    missing = {m for m in modules if f"::: mtaps_jax.{m}\n" not in pages}
    assert missing == set(), missing


def _cli_page_examples() -> list[list[str]]:
    """The command lines of docs/cli.md's first bash block, comments dropped."""
    block = re.search(r"```bash\n(.*?)```", (DOCS / "cli.md").read_text(), flags=re.S).group(1)
    lines = (line.split(" #")[0].strip() for line in re.sub(r"\\\n\s*", " ", block).splitlines())
    return [shlex.split(line) for line in lines if line and not line.startswith("#")]


def test_the_cli_page_s_examples_read_only_what_is_there():
    """Run in order in an empty folder, each example reads only a file an earlier one
    wrote or one the package ships (`--from`, `--sea-record`, `animate`'s records), and
    writes no file an earlier one wrote (kept without --force)."""
    from mtaps_jax._resources import ship_record

    written: set[str] = set()
    examples = _cli_page_examples()
    assert len(examples) >= 15
    for argv in examples:
        pairs = list(zip(argv, argv[1:]))
        reads = [v for f, v in pairs if f == "--from"]
        reads += [a for a in argv[2:] if argv[1] == "animate" and a.endswith(".csv")]
        for name in reads:
            assert name in written, f"{' '.join(argv)}: no earlier example writes {name}"
        for name in (v for f, v in pairs if f == "--sea-record"):
            assert name in written or Path(str(ship_record(name))).is_file(), f"{' '.join(argv)}: {name}"
        outs = [v for f, v in pairs if f in ("--csv", "--plot", "--out")]
        assert not set(outs) & written or "--force" in argv, f"{' '.join(argv)} overwrites {set(outs) & written}"
        written |= set(outs) | {v + ".json" for f, v in pairs if f == "--csv"}
