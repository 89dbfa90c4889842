"""mkdocs hooks: the repository's files that the documentation links to or shows
(the notebooks, the benchmark results, the reproduction's report, the paper's
numbers) join the site under `repo/`, at their paths in the repository, and a page's
links are rewritten from repository paths to site paths, so that the same Markdown
reads right in the repository and on the site."""

from __future__ import annotations

import posixpath
import re
import tempfile
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent.parent
EXTRA = ("identification/*.ipynb", "tuning/*.ipynb", "benchmarks/RESULTS.md", "benchmarks/work_precision.png",
         "mtaps_jax/resources/report/README.md", "mtaps_jax/resources/report/*.png", "mtaps_jax/resources/report/*.gif",
         "mtaps_jax/resources/paper/paper_numbers.csv")
"""Files outside docs/ that the site carries, as repository globs."""
_STAGE: tempfile.TemporaryDirectory | None = None
_LINK = re.compile(r"(\]\()([^)\s#]+)([#)\s])")


def _site_path(repo_path: str) -> str:
    return repo_path.removeprefix("docs/") if repo_path.startswith("docs/") else "repo/" + repo_path


@event_priority(100)  # before mkdocs-jupyter's, which makes the notebooks pages
def on_files(files, config):
    # Each file is linked into a folder of the build's own at its site path, so that
    # it is an ordinary source file there (what mkdocs-jupyter reads a notebook from).
    global _STAGE
    _STAGE = tempfile.TemporaryDirectory(prefix="mtaps-docs-")
    for pattern in EXTRA:
        for path in sorted(ROOT.glob(pattern)):
            site = _site_path(path.relative_to(ROOT).as_posix())
            link = Path(_STAGE.name) / site
            link.parent.mkdir(parents=True, exist_ok=True)
            link.symlink_to(path)
            files.append(File(site, _STAGE.name, config["site_dir"], config["use_directory_urls"]))
    return files


def on_post_build(config):
    if _STAGE is not None:
        _STAGE.cleanup()


def on_page_markdown(markdown, page, config, files):
    src = page.file.src_uri
    repo_page = src.removeprefix("repo/") if src.startswith("repo/") else "docs/" + src

    def rewrite(m):
        target = m.group(2)
        if "://" in target or target.startswith(("/", "mailto:")):
            return m.group(0)
        repo_target = posixpath.normpath(posixpath.join(posixpath.dirname(repo_page), target))
        site_target = posixpath.relpath(_site_path(repo_target), posixpath.dirname(src) or ".")
        return m.group(1) + site_target + m.group(3)

    return _LINK.sub(rewrite, markdown)
