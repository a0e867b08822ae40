"""Help: every option of every command says what it is (and its default); each command's --help
shows its own examples and nobody else's."""

import argparse
import contextlib
import io
import re

import pytest

from fxh_cli import data, evaluate, predict, train

COMMANDS = ("prepare", "validate", "inspect", "export", "preview", "synth")
MODEL_PARSERS = {"fxh-train": train.build_parser, "fxh-predict": predict.build_parser,
                 "fxh-eval": evaluate.build_parser}


def every_parser() -> dict[str, argparse.ArgumentParser]:
    top = data.build_parser()
    subparsers = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    assert set(subparsers.choices) >= set(COMMANDS)
    parsers = {"fxh-data": top, **{f"fxh-data {c}": p for c, p in subparsers.choices.items()}}
    parsers.update({name: build() for name, build in MODEL_PARSERS.items()})
    return parsers


def help_text(parser: argparse.ArgumentParser) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_:
        parser.parse_args(["--help"])
    assert exit_.value.code == 0
    return out.getvalue()


def test_no_option_or_argument_lacks_help():
    missing = [f"{name} {action.option_strings[0] if action.option_strings else action.dest}"
               for name, parser in every_parser().items() for action in parser._actions
               if not isinstance(action, argparse._SubParsersAction) and not (action.help or "").strip()]
    assert missing == []


def test_every_default_is_shown_and_none_twice():
    for name, parser in every_parser().items():
        formatter = parser._get_formatter()
        for action in parser._actions:
            text = formatter._get_help_string(action) if action.help else ""
            has_default = action.default not in (None, False, argparse.SUPPRESS)
            if has_default and action.option_strings:
                assert re.search(r"\bdefault\b", text), (name, action.option_strings)
            assert text.count("default:") <= 1 and "(default: None)" not in text, (name, action.option_strings, text)
    synth = help_text(every_parser()["fxh-data synth"])
    assert "(default: 14)" in synth and "(default: 1-80)" in synth  # as typed, not the parsed tuples
    train = " ".join(help_text(every_parser()["fxh-train"]).split())
    for default in ("(default: 0.0001)", "(default: 256)", "(default: facebook/hubert-base-ls960)", "(default: paper)"):
        assert default in train, default


def test_each_command_shows_its_own_examples_only():
    parsers = every_parser()
    for command in COMMANDS:
        text = help_text(parsers[f"fxh-data {command}"])
        assert "examples:" in text, command
        examples = [line.strip() for line in text.split("examples:", 1)[1].splitlines() if line.strip()]
        assert examples and all(line.startswith(f"fxh-data {command} ") for line in examples), (command, examples)
        others = [c for c in COMMANDS if c != command and f"fxh-data {c} " in text]
        assert others == [], (command, others)
    for name in MODEL_PARSERS:
        text = help_text(parsers[name])
        examples = [line.strip() for line in text.split("examples:", 1)[1].splitlines() if line.strip()]
        assert examples and all(line.startswith(f"{name} ") for line in examples), (name, examples)


def test_top_level_help_is_plain_text_and_lists_every_command():
    text = help_text(data.build_parser())
    assert "``" not in text and ":class:" not in text and ":func:" not in text
    for command in COMMANDS:
        assert f"\n    {command} " in text and f"fxh-data {command} " in text, command


def test_synth_help_and_readme_agree_on_full_scale():
    """BIWI sequences average ~6.5 s (docs/facts.md: CodeTalker's test-A, 24 sequences, 3879 frames at
    25 fps, is 6.47 s each); the README and synth's help say the same command."""
    import pathlib

    full_scale = "fxh-data synth big/ --subjects 14 --sentences 1-80 --seconds 6.5"
    assert full_scale in help_text(every_parser()["fxh-data synth"])
    readme = (pathlib.Path(__file__).parents[1] / "README.md").read_text()
    assert full_scale in readme
    assert re.findall(r"--subjects 14 --sentences 1-80 --seconds ([0-9.]+)", readme) == ["6.5"]
