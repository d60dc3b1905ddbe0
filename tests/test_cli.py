"""Shared command-line pieces: value parsers, one-line errors with exit status 2."""

import argparse

import pytest

from robotherd import cli


@pytest.mark.parametrize("parser, text, value", [
    (cli.positive_int, "3", 3), (cli.non_negative_int, "0", 0), (cli.positive_float, "0.5", 0.5),
    (cli.probability, "1", 1.0), (cli.fraction_list, "0.4,0.6", [0.4, 0.6]), (cli.grid_shape, "2x3", (2, 3)),
])
def test_parsers_accept(parser, text, value):
    assert parser(text) == value


@pytest.mark.parametrize("parser, text", [
    (cli.positive_int, "0"), (cli.positive_int, "x"), (cli.non_negative_int, "-1"), (cli.positive_float, "inf"),
    (cli.positive_float, "nan"), (cli.probability, "1.5"), (cli.fraction_list, "a,b"), (cli.grid_shape, "2by2"),
])
def test_parsers_reject_naming_the_value(parser, text):
    with pytest.raises(argparse.ArgumentTypeError, match=repr(text)):
        parser(text)


def test_run_turns_value_errors_into_one_line_and_exit_2(capsys):
    def main(argv):
        raise ValueError("beta is 2; it must be < 0.5\nsecond line")

    assert cli.run(main, "prog", []) == 2
    assert capsys.readouterr().err == "prog: error: beta is 2; it must be < 0.5\n"


def test_parser_errors_exit_2_with_one_line(capsys):
    parser = cli.ArgumentParser(prog="prog")
    parser.add_argument("--n", type=cli.positive_int)
    with pytest.raises(SystemExit) as stop:
        parser.parse_args(["--n", "0"])
    assert stop.value.code == 2
    assert capsys.readouterr().err == "prog: error: argument --n: '0' must be an integer >= 1\n"
