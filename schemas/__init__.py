"""JSON Schemas of fxh's files (installed as ``fxh_schemas``)."""

from __future__ import annotations

import json
import os

HERE = os.path.dirname(__file__)


def load(name: str) -> dict:
    """The schema ``<name>.schema.json`` as a dict."""
    with open(os.path.join(HERE, f"{name}.schema.json"), encoding="utf-8") as f:
        return json.load(f)
