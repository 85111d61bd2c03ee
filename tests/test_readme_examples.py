"""README and docs: the Python examples print what they say; links stay in the repository.

A ```python block whose ``print(...)`` lines are followed by ``# `` comment lines is run in a
fresh interpreter; the comment lines, without their ``# ``, are its expected output.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def _examples() -> list[tuple[str, str, str]]:
    found = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for number, match in enumerate(_BLOCK.finditer(path.read_text(encoding="utf-8"))):
            code = match.group(1)
            expected, after_print = [], False
            for line in code.splitlines():
                if after_print and line.startswith("# "):
                    expected.append(line[2:])
                    continue
                after_print = "print(" in line
            if expected:
                found.append((f"{path.name}#{number}", code, "\n".join(expected)))
    return found


def test_the_readme_has_examples_to_check():
    assert any(name.startswith("README.md") for name, _, _ in _examples())


@pytest.mark.parametrize(("name", "code", "expected"), _examples(),
                         ids=[name for name, _, _ in _examples()])
def test_an_example_prints_what_it_says(name, code, expected):
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120, cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert result.stdout.rstrip("\n") == expected


def test_the_readme_and_docs_point_only_inside_the_repository():
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = path.read_text(encoding="utf-8")
        assert "../shared" not in text, path
        for target in re.findall(r"\]\(([^)#]+)[^)]*\)", text):
            if re.match(r"[a-z]+://", target):
                continue
            resolved = (path.parent / target).resolve()
            assert resolved.exists(), f"{path.name}: link to {target} leads nowhere"
            assert ROOT in resolved.parents or resolved == ROOT, f"{path.name}: {target}"
