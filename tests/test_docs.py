"""The documentation: the API reference lists every public name (the site itself is
built with `mkdocs build --strict` in CI, which fails on a broken link or reference)."""

import re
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
