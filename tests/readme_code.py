"""The README's code examples, so that tests can run them exactly as written."""

from __future__ import annotations

import os
import re

README = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "README.md")


def readme_python(heading: str) -> str:
    """The first ```python block of the README section ``### <heading>`` (up to the next heading)."""
    with open(README, encoding="utf-8") as f:
        text = f.read()
    marker = f"\n### {heading}\n"
    if marker not in text:
        raise LookupError(f"README.md has no section '### {heading}'")
    section = re.split(r"\n#{2,3} ", text.split(marker, 1)[1], maxsplit=1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.DOTALL)
    if not blocks:
        raise LookupError(f"README.md section '### {heading}' has no python block")
    return blocks[0]


SKIP = "<!-- readme-console: skip"  # put before a ```console block that no test can run, with the reason


def readme_console() -> list[tuple[int, list[str]]]:
    """Every ```console block of the README in order, as (line number, its commands): each
    ``$ `` line with the lines it continues with a trailing backslash, the prompt removed. A block
    preceded by a line starting with ``SKIP`` is left out."""
    with open(README, encoding="utf-8") as f:
        lines = f.read().split("\n")
    blocks, i = [], 0
    while i < len(lines):
        if lines[i].strip() != "```console":
            i += 1
            continue
        skipped = i > 0 and lines[i - 1].startswith(SKIP)
        start, commands, i = i + 1, [], i + 1
        while i < len(lines) and lines[i].strip() != "```":
            if lines[i].startswith("$ "):
                command = lines[i][2:]
                while command.endswith("\\") and i + 1 < len(lines):
                    i += 1
                    command = command[:-1] + lines[i].strip()
                commands.append(command)
            i += 1
        if not skipped:
            blocks.append((start, commands))
        i += 1
    return blocks
