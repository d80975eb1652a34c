"""Tracked files speak of the product: no development diary (work periods, issue numbers, notes kept outside the
repository) and no absolute paths of a development machine, in any text file git tracks.

Python files are read token by token: comments and strings are prose and are checked; names are code (a CDP
``session`` argument is a protocol term, not a diary word), and so are the string of a pytest fixture's
``scope="session"`` and ONNX Runtime's configuration keys (``"session.intra_op.…"``). Every other text file is
checked line by line."""

from __future__ import annotations

import io
import re
import shutil
import subprocess
import tokenize
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: (what it is, pattern) for the diary: work periods, issue numbers, pointers to notes outside the repository.
DIARY = [
    ("work-period word", re.compile(r"\b(sessions?|sprints?|work[- ]periods?|stand-?ups?)\b", re.I)),
    ("work-period phrase", re.compile(r"\b(today|yesterday|this morning|tonight) (we|i)\b", re.I)),
    ("issue number", re.compile(r"\b(issues?|tickets?|PRs?|pull requests?)\s*#?\d+\b", re.I)),
    # 1-2 digits: this project's issue numbers; CSS colours (#222, #fafafa) have 3, 6 or 8 hex digits
    ("issue number", re.compile(r"(?<![\w&#])#\d{1,2}\b(?![\w-])")),
    ("notes folder", re.compile(r"(?<![\w-])\.notes\b")),
]
#: Absolute paths of a development machine (a test's own tmp_path is never written into a tracked file).
MACHINE_PATHS = [
    ("machine path", re.compile(r"(?<![\w.])/(work|root|scratch)/")),
    ("machine path", re.compile(r"(?<![\w.])/(home|Users)/[A-Za-z_][\w.-]*")),
    ("machine path", re.compile(r"/tmp/pytest-of-|/tmp/pytest")),
]
PATTERNS = DIARY + MACHINE_PATHS
#: The examples' forbidden words, assembled so that this file's text holds none of them.
SESSION, ISSUE, HASH, WORK = "ses" + "sion", "iss" + "ue", "#" * 1, "wo" + "rk"
#: This file: its examples are the patterns' own test cases.
SELF = Path(__file__).resolve().relative_to(REPO).as_posix()


# a string that is one of ONNX Runtime's configuration keys, e.g. "session.intra_op.allow_spinning"
ORT_CONFIG_KEY = re.compile(r"""(["'])session(\.\w+)+\1""")


def find(text: str) -> list[tuple[str, str]]:
    """(kind, matched text) of every forbidden word or path in one piece of prose."""
    return [(kind, m.group(0)) for kind, rx in PATTERNS for m in rx.finditer(text)]


def python_prose(source: str) -> list[tuple[int, str]]:
    """(line, text) of every comment and string of a Python source, except a fixture's ``scope="..."``."""
    out, previous = [], []
    try:
        for tok in tokenize.generate_tokens(io.StringIO(source).readline):
            if tok.type == tokenize.COMMENT:
                out.append((tok.start[0], tok.string))
            elif (
                tok.type == tokenize.STRING
                and [t.string for t in previous[-2:]] != ["scope", "="]
                and not ORT_CONFIG_KEY.fullmatch(tok.string)
            ):
                out.append((tok.start[0], tok.string))
            elif tok.type == getattr(tokenize, "FSTRING_MIDDLE", -1):
                out.append((tok.start[0], tok.string))
            if tok.type not in (tokenize.NL, tokenize.NEWLINE, tokenize.COMMENT):
                previous.append(tok)
    except (tokenize.TokenError, SyntaxError):  # not parseable as Python: every line is prose
        return list(enumerate(source.splitlines(), 1))
    return out


def offences(path: str, text: str) -> list[str]:
    """``path:line: kind 'match'`` for every forbidden word or path in a tracked file's text."""
    pieces = python_prose(text) if path.endswith(".py") else list(enumerate(text.splitlines(), 1))
    return [f"{path}:{line}: {kind} {hit!r}" for line, piece in pieces for kind, hit in find(piece)]


def tracked_text_files() -> dict[str, str]:
    """Path → text of every regular, non-binary file git tracks (symbolic links and binaries left out)."""
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout: the tracked files are unknown")
    names = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    files = {}
    for name in names.decode().split("\0"):
        path = REPO / name
        if not name or path.is_symlink() or not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue
        try:
            files[name] = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
    return files


def test_no_tracked_text_file_holds_a_diary_word_or_a_machine_path():
    files = tracked_text_files()
    assert "README.md" in files and "geoloc/errors.py" in files  # the listing is the repository's
    found = [o for name, text in sorted(files.items()) if name != SELF for o in offences(name, text)]
    assert not found, "tracked files speak of the product, not of its development:\n" + "\n".join(found)


@pytest.mark.parametrize(
    "text",
    [
        f"Measured in the last {SESSION} on the shared machine.",
        f"Fixed in {ISSUE} 21.",
        "see #21 for the plan",
        "(#6)",
        f"Issue {HASH}12: data at scale",
        "pointers in .notes/decisions.md",
        "today we moved the tables",
        f"cached under /{WORK}/shared/data",
        "weights in /home/alice/ckpt",
        "/root/.cache/x",
        "/tmp/pytest-of-root/t0",
    ],
)
def test_the_patterns_catch_diary_words_and_machine_paths(text):
    assert find(text)


@pytest.mark.parametrize(
    "text",
    [
        "body { color: #222; background: #fafafa; }",
        "an 8-bit layout with a sessionId field",
        f"relative paths such as data/{WORK}/x and ../shared/data",
        "issues a warning when the disk is full",
        "the ninth item of the table",
        "EPSG:3857 tiles at zoom 12",
    ],
)
def test_product_words_pass(text):
    assert not find(text)


def test_python_code_names_and_fixture_scopes_are_not_prose():
    source = (
        'import pytest\n\n@pytest.fixture(scope="session")\ndef demo():\n    return 1\n\n'
        'def call(method, session=None):\n    message = {"sessionId": session}\n    return message\n'
        'opts.add_session_config_entry("session.intra_op.allow_spinning", "0")\n'
    )
    assert offences("tests/example.py", source) == []
    leaked = source + f'\n# measured in the last {SESSION}\nNOTE = "see {ISSUE} 21"\nKEY = "{SESSION}.spent today"\n'
    assert offences("tests/example.py", leaked) == [
        f"tests/example.py:12: work-period word '{SESSION}'",
        f"tests/example.py:13: issue number '{ISSUE} 21'",
        f"tests/example.py:14: work-period word '{SESSION}'",  # prose, not a configuration key
    ]


def test_the_pre_commit_hooks_use_the_ruff_that_constraints_pin():
    pins = re.findall(r"^ruff==(\S+)$", (REPO / "constraints.txt").read_text(), re.M)
    hooks = re.findall(r"ruff==([^\"'\s\]]+)", (REPO / ".pre-commit-config.yaml").read_text())
    assert len(pins) == 1 and hooks and set(hooks) == set(pins)


def test_the_license_file_is_the_one_pyproject_declares():
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert project["license"]["text"] == "MIT"
    assert (REPO / "LICENSE").read_text().startswith("MIT License")
