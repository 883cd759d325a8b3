"""The documentation stands alone: every link resolves inside the repository and nothing cites a file outside it."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md"), *(ROOT / "datasets").glob("*.md")])
OUTSIDE = re.compile(r"DESIGN\.md|/work/|\.\./shared|shared/(reference|seed)")  # the workspace this grew in


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_links_resolve_in_the_repository(page):
    text = page.read_text()
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://", target) or target.startswith("#"):
            continue
        assert (page.parent / target.split("#")[0]).exists(), f"{page.name} links to {target}, which does not exist"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_nothing_outside_the_repository_is_cited(page):
    assert not OUTSIDE.findall(page.read_text()), f"{page.name} cites a file outside the repository"


def test_the_method_page_is_linked_from_the_readme_and_the_pages_that_rely_on_it():
    for page in ("README.md", "docs/architecture.md", "docs/record.md", "docs/fly-track.md"):
        assert "method.md" in (ROOT / page).read_text(), page


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_test_a_page_names_exists(page):
    # The reliability table names the test that keeps each row true: a renamed or deleted test must not leave it.
    for path, name in re.findall(r"(tests/[\w/]+\.py)::(\w+)", page.read_text()):
        assert (ROOT / path).is_file() and re.search(rf"def {name}\b", (ROOT / path).read_text()), \
            f"{page.name} names {path}::{name}, which does not exist"
