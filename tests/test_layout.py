"""The package layout's rules, held on the import graph read from the source (scripts/import_graph.py):
no circles among module-level imports, and the input side never imports the export side."""

import functools
import importlib.util
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "import_graph.py"
INPUT_SIDE = ("fxh_data.corpora", "fxh_data.io", "fxh_data.prepare")
EXPORT_SIDE = "fxh_data.exports"


@functools.cache
def _import_graph():
    spec = importlib.util.spec_from_file_location("import_graph", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["import_graph"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def test_no_circles_among_module_level_imports():
    graph = _import_graph()
    assert graph.circles(graph.graph_of(graph.edges(), function_level=False)) == []


def test_predict_and_stream_import_no_circle():
    """The offline and the streaming predictor share their files' helpers (fxh_model.inference.files);
    neither imports the other back, even inside a function."""
    graph = _import_graph()
    everything = graph.graph_of(graph.edges(), function_level=True)
    assert not any({"fxh_model.inference.predict", "fxh_model.inference.stream"} <= set(members)
                   for members in graph.circles(everything))


def test_the_input_side_never_imports_the_export_side():
    """corpora, io and prepare (reading a corpus, writing a dataset) import nothing of fxh_data.exports,
    at module level or in a function."""
    found = {(e.source, e.target) for e in _import_graph().edges()
             if any(_within(e.source, side) for side in INPUT_SIDE) and _within(e.target, EXPORT_SIDE)}
    assert not found, sorted(found)


def test_the_graph_sees_every_kind_of_import(tmp_path):
    """The reader resolves absolute, relative, submodule and function-level imports, and skips
    `if TYPE_CHECKING:` blocks."""
    graph = _import_graph()
    (tmp_path / "fxh_data" / "io").mkdir(parents=True)
    (tmp_path / "model").mkdir()
    (tmp_path / "cli").mkdir()
    for name in ("fxh_data/__init__.py", "fxh_data/io/__init__.py", "fxh_data/io/atomic.py", "model/__init__.py",
                 "cli/__init__.py"):
        (tmp_path / name).write_text("")
    (tmp_path / "fxh_data" / "io" / "vl.py").write_text(
        "from typing import TYPE_CHECKING\nfrom . import atomic\nimport fxh_data.io.atomic as a\n"
        "if TYPE_CHECKING:\n    import fxh_model\n"
        "def f():\n    from fxh_cli import nothing\n")
    edges = {(e.source, e.target, e.line, e.function_level) for e in graph.edges(tmp_path)}
    assert edges == {("fxh_data.io.vl", "fxh_data.io.atomic", 2, False),
                     ("fxh_data.io.vl", "fxh_data.io.atomic", 3, False), ("fxh_data.io.vl", "fxh_cli", 7, True)}
    modules = graph.graph_of(graph.edges(tmp_path), function_level=True, root=tmp_path)
    assert graph.depth(modules) == (2, ["fxh_data.io.vl", "fxh_cli"])
