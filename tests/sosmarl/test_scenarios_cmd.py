"""``sosmarl scenarios``: the registry printed as an aligned table."""

from __future__ import annotations

import argparse

import pytest

from env_server.scenarios import SCENARIOS, get_scenario
from sosmarl.commands import scenarios_cmd


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="sosmarl")
    sub = parser.add_subparsers(dest="command", required=True)
    assert scenarios_cmd.add_parser(sub) == "scenarios"
    return parser.parse_args(argv)


def test_prints_every_scenario_as_an_aligned_table(capsys: pytest.CaptureFixture[str]) -> None:
    args = _parse(["scenarios"])
    assert scenarios_cmd.run(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["name", "mode", "size", "boxes", "agents", "goals", "T", "map", "paper", "table"]
    assert [line.split()[0] for line in lines[1:]] == [s.name for s in SCENARIOS]
    # Aligned: every column starts at the header's offset (numbers end at the header's end).
    header = lines[0]
    for column in ("mode", "size", "map", "paper table"):
        start = header.index(column)
        assert all(line[start - 2 : start] == "  " and line[start] != " " for line in lines[1:])
    end = header.index("T") + 1
    assert all(line[end - 1].isdigit() and line[end] == " " for line in lines[1:])


def test_row_content() -> None:
    table = scenarios_cmd.format_table([get_scenario("close-500b1000a-300"), get_scenario("arena-4b8a-35")])
    rows = [line.split() for line in table.splitlines()[1:]]
    assert rows[0] == ["close-500b1000a-300", "close", "300x300", "500", "1000", "64", "7000", "maze", "III"]
    assert rows[1] == ["arena-4b8a-35", "close", "35x35", "4", "8", "4", "300", "ascii", "VI"]


def test_user_scenario_without_paper_table_shows_a_dash() -> None:
    table = scenarios_cmd.format_table([get_scenario("close-2b4a-30").with_overrides(name="mine", paper_table="")])
    assert table.splitlines()[1].split()[-1] == "-"


def test_rejects_extra_arguments() -> None:
    with pytest.raises(SystemExit):
        _parse(["scenarios", "--bogus"])
