"""The Markdown documents stay true to the repository: their links resolve and the files they
name exist. (A heading renamed for a new version had left the README's table of contents
pointing nowhere.)"""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", "assets/models/MODEL_CARD.md", "assets/policies/POLICY_CARD.md",
        "docs/benchmark_history.md"]
REPO_DIRS = ("assets/", "docs/", "benchmarks/", "classifiers/", "agents/", "terrain_gym/", "tests/", ".ci/")

FENCE = re.compile(r"^(```|~~~).*?^\1", re.DOTALL | re.MULTILINE)
LINK = re.compile(r"\]\(([^)\s]+)\)")
CODE_SPAN = re.compile(r"`([^`\n]+)`")
DIRS = "|".join(re.escape(d) for d in REPO_DIRS)
REPO_PATH = re.compile(rf"(?<![\w/.])((?:{DIRS})[^\s,;:)'\"]*[^\s,;:)'\".])")


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = unicodedata.normalize("NFC", heading.strip()).lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(markdown: str) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", markdown).splitlines():
        match = re.match(r"#{1,6}\s+(.*)", line)
        if match:
            slug = github_slug(match.group(1))
            count = seen.get(slug, 0)
            seen[slug] = count + 1
            out.add(slug if count == 0 else f"{slug}-{count}")
    return out


def test_github_slug_follows_githubs_rules():
    assert github_slug("The environment: `TerrainGym/SpeedAdapt-v1`") == "the-environment-terraingymspeedadapt-v1"
    assert github_slug("Where it stands (terrain-gym 0.22.0)") == "where-it-stands-terrain-gym-0220"
    assert anchors("# A\n```\n# not a heading\n```\n## A\n") == {"a", "a-1"}


@pytest.mark.parametrize("doc", DOCS)
def test_links_resolve(doc):
    path = ROOT / doc
    text = path.read_text(encoding="utf-8")
    prose = FENCE.sub("", text)
    own = anchors(text)
    broken = []
    for target in LINK.findall(prose):
        if re.match(r"[a-z]+:", target):  # http(s), mailto: not checked (no network in tests)
            continue
        file_part, _, anchor = target.partition("#")
        linked = (path.parent / file_part).resolve() if file_part else path
        if not linked.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and anchor not in (own if linked == path else anchors(linked.read_text(encoding="utf-8"))):
            broken.append(f"{target} (no such heading)")
    assert not broken, f"{doc}: broken links: {broken}"


@pytest.mark.parametrize("doc", DOCS)
def test_repository_files_named_in_code_spans_exist(doc):
    text = (ROOT / doc).read_text(encoding="utf-8")
    missing = sorted({p for span in CODE_SPAN.findall(FENCE.sub("", text)) for p in REPO_PATH.findall(span)
                      if not (ROOT / p).exists() and not any(c in p for c in "*{<")})
    assert not missing, f"{doc} names files that are not in the repository: {missing}"
