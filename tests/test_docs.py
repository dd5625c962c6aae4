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

FENCE = re.compile(r"^[ \t]*(```|~~~).*?^[ \t]*\1", re.DOTALL | re.MULTILINE)  # fences in list items are indented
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


def documented_commands(text: str) -> list[str]:
    """Every ``terrain-gym ...`` command line of a document: in code blocks (continuations
    joined, comments dropped) and in code spans."""
    def found(line: str) -> list[str]:  # ENV=... prefixes and `python -m terrain_gym(.cli)` count too
        parts = (COMMAND.match(part.strip()) for part in line.split("&&"))
        return [f"terrain-gym {m.group(1)}" for m in parts if m]

    commands = []
    for lang, block in re.findall(r"^[ \t]*```(\w*)\n(.*?)^[ \t]*```", text, re.DOTALL | re.MULTILINE):
        if lang == "python":
            continue
        for line in block.replace("\\\n", " ").splitlines():
            commands += found(line)
    for span in re.findall(r"`((?:[^`\n]|\n(?![ \t]*\n))+)`", FENCE.sub("", text)):  # spans may wrap
        commands += found(re.sub(r"\s+", " ", re.sub(r"\n\s*(?:[-*] |> )?", " ", span)))
    return commands


COMMAND = re.compile(r"(?:\w+=\S+\s+)*(?:terrain-gym|python -m terrain_gym(?:\.cli)?)\s+(.*)")
"""A command line of the CLI, as documents write it: ``terrain-gym ...``, ``PYTHONPATH=. terrain-gym ...``,
``python -m terrain_gym.cli ...``; group 1 is its arguments."""


PLACEHOLDER = re.compile(r"[A-Z][A-Z0-9_]*|.*[|\[\]<>.]{2,}.*|.*\|.*")
"""A documented value that stands for the user's (DIR, N, full|quick|clean, ...): not checked."""


def parse_error(command: str) -> str | None:
    """What the CLI would refuse in a documented command: an unknown subcommand or option, or a
    value outside an option's choices; None when it takes them. Documents give partial commands
    and placeholders, so required options and value types are not checked."""
    import argparse
    import shlex

    from terrain_gym.cli import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    words = [w for w in shlex.split(command, comments=True)[1:] if w not in ("[", "]")]
    if not words or words[0].startswith("-"):
        unknown = [w.split("=")[0] for w in words if w.startswith("--") and w.split("=")[0] not in parser._option_string_actions]
        return f"unknown option {unknown[0]}" if unknown else None
    if words[0] not in commands:
        return f"unknown command {words[0]!r}"
    options = commands[words[0]]._option_string_actions
    for i, word in enumerate(words[1:], start=1):
        name = word.strip("[]").split("=")[0]
        if not name.startswith("-") or re.fullmatch(r"-\d.*", name):
            continue
        if name not in options:
            return f"{words[0]} has no option {name}"
        action = options[name]
        value = word.split("=", 1)[1] if "=" in word else (words[i + 1] if i + 1 < len(words) else None)
        if action.choices is not None and value is not None and action.nargs in (None, "?"):
            value = value.strip("[]")
            if not PLACEHOLDER.fullmatch(value) and value not in action.choices:
                return f"{words[0]} {name} {value!r} is not one of {sorted(map(str, action.choices))}"
    return None


@pytest.mark.parametrize("doc", DOCS)
def test_documented_commands_parse(doc):
    text = (ROOT / doc).read_text(encoding="utf-8")
    commands = documented_commands(text)
    bad = [f"{c!r}: {why}" for c in commands if (why := parse_error(c)) is not None]
    assert not bad, f"{doc}: commands the CLI refuses:\n" + "\n".join(bad)


def test_the_command_check_catches_what_it_should():
    assert parse_error("terrain-gym generate --out DIR --hours H --workers N") is None
    assert parse_error("terrain-gym genrate --out d") == "unknown command 'genrate'"
    assert parse_error("terrain-gym generate --microphone phone") == "generate has no option --microphone"
    assert "is not one of" in parse_error("terrain-gym train-classifier --data d --model m9")
    assert documented_commands("Run `terrain-gym drive --course\n  campus`.\n```bash\nterrain-gym demo \\\n  --seed 1  # c\n```\n") == [
        "terrain-gym demo    --seed 1  # c", "terrain-gym drive --course campus"]
    assert documented_commands("`PYTHONPATH=. terrain-gym bench` and `python -m terrain_gym.cli drive`\n") == [
        "terrain-gym bench", "terrain-gym drive"]


def test_the_documented_experiments_still_import_and_parse(tmp_path):
    # The model card cites docs/experiments/*.py; a refactor that renames what they import breaks
    # them silently, since nothing else runs them. `--help` imports each and builds its parser.
    import subprocess
    import sys

    scripts = sorted((ROOT / "docs" / "experiments").glob("*.py"))
    assert scripts
    runner = ("import runpy, sys\n"
              "for path in sys.argv[1:]:\n"
              "    sys.argv = [path, '--help']  # each has an argparse parser: --help exits before any work\n"
              "    try:\n"
              "        runpy.run_path(path, run_name='__main__')\n"
              "    except SystemExit as stop:\n"
              "        assert stop.code in (0, None), (path, stop.code)\n"
              "    else:\n"
              "        raise AssertionError(f'{path} ran its work instead of answering --help')\n")
    # From outside the checkout: there its terrain_gym/ folder would shadow a non-editable install.
    done = subprocess.run([sys.executable, "-c", runner, *map(str, scripts)], capture_output=True, text=True,
                          check=False, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
