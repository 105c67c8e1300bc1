"""The documentation: the mkdocs site builds with --strict, its nav names existing pages, and the
README is a front page whose relative links resolve."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
# [text](target) and ![alt](target), with an optional "title"
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


class _Loader(yaml.SafeLoader):
    """SafeLoader that reads mkdocs.yml's `!!python/name:` tags as None instead of importing them."""


_Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)


def _nav_pages(entry: object) -> list[str]:
    if isinstance(entry, str):
        return [entry] if entry.endswith(".md") else []
    if isinstance(entry, dict):
        return [p for value in entry.values() for p in _nav_pages(value)]
    if isinstance(entry, list):
        return [p for item in entry for p in _nav_pages(item)]
    return []


def _relative_links(markdown: str) -> list[str]:
    targets = []
    for target in LINK.findall(markdown):
        if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL (http:, mailto:, ...) or an anchor on the same page
        targets.append(target.split("#", 1)[0])
    return targets


def test_mkdocs_build_strict(tmp_path: Path) -> None:
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")  # material's end-of-life banner, not a build warning
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
         "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    assert (tmp_path / "site" / "index.html").is_file()
    assert (tmp_path / "site" / "api" / "perception" / "radar" / "index.html").is_file()


def test_nav_pages_exist_and_every_page_is_in_nav() -> None:
    config = yaml.load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"), Loader=_Loader)
    pages = _nav_pages(config["nav"])
    assert pages, "mkdocs.yml has no nav pages"
    missing = [p for p in pages if not (DOCS / p).is_file()]
    assert not missing, f"nav names pages that do not exist under docs/: {missing}"
    assert len(pages) == len(set(pages)), "a page is named twice in the nav"
    orphans = sorted(str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md") if str(p.relative_to(DOCS)) not in pages)
    assert not orphans, f"pages under docs/ that the nav does not name: {orphans}"


def test_readme_and_changelog_relative_links_resolve() -> None:
    for name in ("README.md", "CHANGELOG.md"):
        text = (ROOT / name).read_text(encoding="utf-8")
        targets = _relative_links(text)
        assert targets or name != "README.md", "the README links to no docs page"
        broken = [t for t in targets if not (ROOT / t).exists()]
        assert not broken, f"{name} links to files that do not exist: {broken}"


def test_relative_links_helper() -> None:
    text = ('[a](docs/x.md) ![f](docs/f.png "title") [b](docs/y.md#part) [c](#here) '
            '[d](http://example.invalid/z) [e](mailto:someone)')
    assert _relative_links(text) == ["docs/x.md", "docs/f.png", "docs/y.md"]


def test_readme_is_a_front_page() -> None:
    readme = (ROOT / "README.md").read_bytes()
    assert len(readme) <= 25_000, f"README.md is {len(readme)} bytes; move sections into docs/"
    first_screen = "\n".join(readme.decode("utf-8").splitlines()[:40])
    assert "make demo" in first_screen and "make test" in first_screen
