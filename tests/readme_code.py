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
