"""The documentation a user reads is all in the repository, and the README stays a user's page.

- every relative link in README.md and the other Markdown documents resolves to a file (or
  directory) of this repository, and the README links nothing outside it;
- every document in docs/ is reachable from the README's docs index;
- nothing refers to the development machines' shared folder (users do not have it), except
  .ci/run, which is CI's own machinery;
- the README is at most 320 lines, and its test command is the one .ci/run runs.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
MAX_README_LINES = 320
#: the folder beside the repository that only the development machines have (spelt in two
#: pieces so that this file does not match itself)
SHARED_PATTERNS = ("../" + "shared", "/work/" + "shared")
#: tracked files allowed to name it: CI runs the vcan tests through it
SHARED_ALLOWED = {".ci/run"}
README_TEST_COMMAND = ".venv/bin/python -m pytest"

# [text](target "title") and [label]: target; images too. Code spans and fenced blocks are
# removed first, so `[x](y)` inside code is not a link.
_INLINE_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REFERENCE_DEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.MULTILINE)
_FENCE = re.compile(r"^(```|~~~).*?^\1\s*$", re.MULTILINE | re.DOTALL)
_CODE_SPAN = re.compile(r"`+[^`\n]*`+")
_SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")
_SKIPPED_DIRS = {
    ".git",
    ".venv",
    "node_modules",
    "__pycache__",
    ".mypy_cache",
    ".ruff_cache",
    ".pytest_cache",
    ".hypothesis",
    "runs",
    "hydrod-runs",
    "build",
    "dist",
    ".ci-mcap-floor",
    ".ci-logs",
}


def tracked_files() -> list[Path]:
    """The repository's files: git's list in a checkout, else every file outside the tools'
    and runs' folders (an unpacked source tree)."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return [
            p
            for p in ROOT.rglob("*")
            if p.is_file()
            and not _SKIPPED_DIRS.intersection(p.relative_to(ROOT).parts)
            and not any(part.endswith(".egg-info") for part in p.relative_to(ROOT).parts)
        ]
    return [ROOT / name for name in out.decode().split("\0") if name and (ROOT / name).is_file()]


def markdown_documents() -> list[Path]:
    return sorted(p for p in tracked_files() if p.suffix == ".md")


def links(text: str) -> list[str]:
    """Every link target in a Markdown text, outside code."""
    prose = _CODE_SPAN.sub("", _FENCE.sub("", text))
    return _INLINE_LINK.findall(prose) + _REFERENCE_DEF.findall(prose)


def is_external(target: str) -> bool:
    return bool(_SCHEME.match(target)) or target.startswith("//")


def resolve(document: Path, target: str) -> Path | None:
    """The repository path a relative link points at; None for a link to the same page."""
    path = unquote(target.split("#", 1)[0].split("?", 1)[0])
    if not path:
        return None
    base = ROOT if path.startswith("/") else document.parent
    return (base / path.lstrip("/")).resolve()


def broken_links(document: Path, text: str | None = None) -> list[str]:
    """The relative links of `document` (or of `text` as if it were there) that do not resolve
    to a path of the repository."""
    if text is None:
        text = document.read_text(encoding="utf-8")
    problems = []
    for target in links(text):
        if is_external(target):
            continue
        resolved = resolve(document, target)
        if resolved is None:
            continue
        if not resolved.is_relative_to(ROOT):
            problems.append(f"{target} (outside the repository)")
        elif not resolved.exists():
            problems.append(f"{target} (no such file)")
    return problems


# ------------------------------------------------------------------ the harness itself


def test_the_link_finder_sees_links_and_ignores_code() -> None:
    text = (
        'See [a](docs/a.md), ![fig](fig.png "Fig") and [b][ref].\n\n[ref]: ../x.md#top\n'
        "`[not](a-link.md)`\n\n```sh\n[neither](b.md)\n```\n[web](https://example.org)\n"
    )
    assert links(text) == ["docs/a.md", "fig.png", "https://example.org", "../x.md#top"]
    assert is_external("https://example.org") and is_external("mailto:x@y")
    assert not is_external("docs/a.md")
    doc = ROOT / "docs" / "page.md"
    assert resolve(doc, "../README.md#quickstart") == README
    assert resolve(doc, "#section") is None


def test_a_broken_or_escaping_link_is_reported() -> None:
    page = ROOT / "docs" / "a-page-that-need-not-exist.md"
    text = (
        "[gone](no-such-file.md) [out](../../elsewhere/x.md) [ok](../README.md#tests) "
        "[web](https://x.org)\n"
    )
    assert broken_links(page, text) == [
        "no-such-file.md (no such file)",
        "../../elsewhere/x.md (outside the repository)",
    ]


# ------------------------------------------------------------------ the documents


def test_the_documents_are_found() -> None:
    docs = markdown_documents()
    assert README in docs
    assert ROOT / "docs" / "mrac-derivation.md" in docs


@pytest.mark.parametrize("document", markdown_documents(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_inside_the_repository(document: Path) -> None:
    assert broken_links(document) == []


def test_the_readme_links_nothing_outside_the_repository() -> None:
    external = [t for t in links(README.read_text(encoding="utf-8")) if is_external(t)]
    assert external == []


def test_every_document_in_docs_is_in_the_readme_index() -> None:
    linked = {
        resolve(README, t) for t in links(README.read_text(encoding="utf-8")) if not is_external(t)
    }
    unlinked = [
        p.relative_to(ROOT).as_posix()
        for p in sorted((ROOT / "docs").glob("*.md"))
        if p.resolve() not in linked
    ]
    assert unlinked == []


def test_no_file_refers_to_the_development_machines_shared_folder() -> None:
    offenders = []
    for path in tracked_files():
        rel = path.relative_to(ROOT).as_posix()
        if rel in SHARED_ALLOWED:
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue  # binary data cannot carry a reference a reader follows
        for n, line in enumerate(text.splitlines(), 1):
            if any(p in line for p in SHARED_PATTERNS):
                offenders.append(f"{rel}:{n}")
    assert offenders == []


def test_the_readme_is_a_page_not_a_book() -> None:
    lines = README.read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_README_LINES, f"README.md has {lines} lines"


def test_ci_runs_the_readme_test_command() -> None:
    """The command the README gives users is the one CI runs, on the install it describes."""
    readme = README.read_text(encoding="utf-8")
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert README_TEST_COMMAND in readme
    assert README_TEST_COMMAND in ci_lines
    assert ".venv/bin/pip install -e '.[test]'" in readme
    assert any(
        line.startswith(".venv/bin/pip install") and "'.[test]'" in line for line in ci_lines
    )


# ------------------------------------------------------------------ the configuration reference

CONFIGURATION_DOC = ROOT / "docs" / "configuration.md"
#: sections documented elsewhere: the virtual board's config (sim_target/BOARD.md)
CONFIG_ELSEWHERE = {"sim", "link.board"}


def config_key_paths() -> list[str]:
    """Every key path of the daemon's config schema (link variants and reference kinds
    merged), outside the sections documented elsewhere."""
    from hydrod.config import HydrodConfig

    schema = HydrodConfig.model_json_schema()
    defs = schema["$defs"]

    def objects(node: dict[str, object]) -> list[dict[str, object]]:
        if "$ref" in node:
            return objects(defs[str(node["$ref"]).rsplit("/", 1)[-1]])
        found = [node] if "properties" in node else []
        for key in ("anyOf", "oneOf", "allOf"):
            for sub in node.get(key, []):  # type: ignore[attr-defined]
                found += objects(sub)
        return found

    paths: list[str] = []

    def walk(prefix: str, node: dict[str, object]) -> None:
        for obj in objects(node):
            for name, sub in obj["properties"].items():  # type: ignore[attr-defined]
                path = f"{prefix}.{name}" if prefix else name
                if path not in paths:
                    paths.append(path)
                if path not in CONFIG_ELSEWHERE:
                    walk(path, sub)

    walk("", schema)
    return paths


def code_words(text: str) -> set[str]:
    """The identifiers inside code spans (`controller.adaptation.gain_a` gives three)."""
    words: set[str] = set()
    for span in _CODE_SPAN.findall(_FENCE.sub("", text)):
        words.update(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", span))
    return words


def test_every_config_key_is_in_the_configuration_reference() -> None:
    paths = config_key_paths()
    assert {"period_s", "controller.adaptation.gain_a", "link.port", "reference.at_s"} <= set(paths)
    documented = code_words(CONFIGURATION_DOC.read_text(encoding="utf-8"))
    missing = [p for p in paths if p.rsplit(".", 1)[-1] not in documented]
    assert missing == []


def test_the_readme_lists_every_shipped_config() -> None:
    """Each file in configs/ (board configs, units and the Foxglove layout too) is named in the
    README's table of shipped configs, relative to configs/."""
    readme = README.read_text(encoding="utf-8")
    configs = ROOT / "configs"
    shipped = [
        p.relative_to(configs).as_posix() for p in tracked_files() if p.is_relative_to(configs)
    ]
    assert "rig.yaml" in shipped and "boards/udp.yaml" in shipped
    assert [name for name in shipped if f"`{name}`" not in readme] == []
