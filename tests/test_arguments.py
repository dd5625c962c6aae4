"""The command line's argparse subclass (terrain_gym.arguments.ArgumentParser) and the machine
records of classifier training."""

from __future__ import annotations

import pytest


def test_negative_numbers_in_groups_and_the_hint_only_where_a_value_is_missing(capsys):
    """Options added through an argument group or ``parents=`` take -1e1 too (the class's
    add_argument is not theirs); the hint that -1e1 reads as an option is given only where an
    option lacked its value, not after "--" or for an unknown command."""
    from terrain_gym.arguments import ArgumentParser
    from terrain_gym.cli import build_parser

    parser = ArgumentParser(prog="x")
    parser.add_argument_group("noise").add_argument("--snr", type=float)
    parser.add_mutually_exclusive_group().add_argument("--gain", type=float)
    assert vars(parser.parse_args(["--snr", "-1e1", "--gain", "-2e0"])) == {"snr": -10.0, "gain": -2.0}
    child = ArgumentParser(prog="y", parents=[parser], add_help=False)
    assert child.parse_args(["--snr", "-1e1"]).snr == -10.0
    cli = build_parser()
    for argv in (["audi", "--snr", "-1e1"], ["audio", "--terrain", "cobble", "--", "--snr", "-1e1"]):
        with pytest.raises(SystemExit):
            cli.parse_args(argv)
        assert "reads as an option" not in capsys.readouterr().err, argv
    with pytest.raises(SystemExit):
        cli.parse_args(["audio", "--terrain", "cobble", "--sn", "-1e1"])  # an abbreviation is not joined: the hint
    assert "expected one argument (-1e1 reads as an option here, not as a number: write it as -10)" in capsys.readouterr().err


def test_classifier_training_records_the_machine_without_pybullet():
    # bench.machine_info imports pybullet, whose import prints "pybullet build time" on the C
    # library's stdout: classifier training, which never simulates, leaves it out.
    from classifiers.train import _versions
    from terrain_gym.bench import cpu_model, machine_info

    versions = _versions()
    assert versions["cpu_model"] == cpu_model() and "pybullet_api" not in versions and "torch" in versions
    assert "pybullet_api" in machine_info() and "pybullet_api" not in machine_info(physics=False)
