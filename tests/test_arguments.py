"""Checks of user arguments (`jaxwork.arguments`): one-line parser errors, number types, output paths."""

import argparse

import pytest

from jaxwork.arguments import OneLineParser, checked_int, int_at_least, non_negative_int, output_path, positive
from jaxwork.errors import JaxworkError


def test_parser_errors_are_one_line_naming_the_command(capsys):
    parser = OneLineParser(prog="tool")
    commands = parser.add_commands(dest="command", required=True)
    sub = commands.add_parser("run")
    sub.add_argument("--count", type=non_negative_int)
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(["run", "--count", "-3"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tool: error:") and "(see tool run --help)" in err


@pytest.mark.parametrize(("parse", "text", "value"), [
    (positive(float), "0.5", 0.5), (positive(int, zero_allowed=True), "0", 0), (int_at_least(2), "2", 2)])
def test_number_types_accept_what_they_name(parse, text, value):
    assert parse(text) == value


@pytest.mark.parametrize(("parse", "text"), [
    (positive(float), "0"), (positive(float), "x"), (int_at_least(2), "1"), (int_at_least(2), "2.5"),
    (non_negative_int, "-1")])
def test_number_types_reject_the_rest(parse, text):
    with pytest.raises(argparse.ArgumentTypeError):
        parse(text)


def test_checked_int_rejects_bools_floats_and_small_values():
    assert checked_int(3, "n", 1) == 3
    for bad in (True, 2.0, 0):
        with pytest.raises(JaxworkError, match="n must be an integer >= 1"):
            checked_int(bad, "n", 1)


def test_output_paths_are_checked_before_any_work(tmp_path):
    assert output_path(tmp_path / "a.CSV", (".csv", ".json")) == tmp_path / "a.CSV"
    with pytest.raises(JaxworkError, match=r"must end in \.csv or \.json\."):
        output_path(tmp_path / "a.txt", (".csv", ".json"))
    with pytest.raises(JaxworkError, match="does not exist"):
        output_path(tmp_path / "missing" / "a.png", what="figure")
    with pytest.raises(JaxworkError, match="it is a folder"):
        output_path(tmp_path)
    with pytest.raises(JaxworkError, match="must be a file path"):
        output_path(None)
    assert list(tmp_path.iterdir()) == []
