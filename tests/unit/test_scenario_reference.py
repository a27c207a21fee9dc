"""docs/scenarios.md is generated from the schema and up to date; --show gives a file that
loads back to the built-in scenario."""

from pathlib import Path

import pytest
from typer.testing import CliRunner

from vgswarm.cli import app
from vgswarm.scenario_reference import reference_markdown
from vgswarm.sim.scenarios import (
    builtin_scenario,
    load_scenario_file,
    scenario_names,
    settable_keys,
)

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "scenarios.md"


def test_the_reference_page_is_up_to_date():
    assert PAGE.read_text(encoding="utf-8") == reference_markdown(), (
        "docs/scenarios.md is out of date: run `vgswarm scenarios --keys > docs/scenarios.md`"
    )


def test_every_set_key_is_in_the_reference():
    page = PAGE.read_text(encoding="utf-8")
    missing = [k for k in settable_keys() if f"| `{k}` |" not in page]
    assert not missing
    # the target's vehicle has its own defaults, not the captors'
    assert "| `target.vehicle.radius_m` | number (> 0) | 0.45 |" in page


def test_cli_prints_the_reference():
    res = CliRunner().invoke(app, ["scenarios", "--keys"])
    assert res.exit_code == 0 and res.stdout == reference_markdown()


@pytest.mark.parametrize("name", scenario_names())
def test_show_prints_a_file_that_loads_back(name, tmp_path):
    res = CliRunner().invoke(app, ["scenarios", "--show", name])
    assert res.exit_code == 0, res.output
    path = tmp_path / "mine.yaml"
    path.write_text(res.stdout, encoding="utf-8")
    spec = load_scenario_file(path)
    assert spec.name == "mine"  # named after the file, not the built-in
    assert spec.model_copy(update={"name": name}) == builtin_scenario(name)


def test_show_of_an_unknown_scenario_is_one_line():
    res = CliRunner().invoke(app, ["scenarios", "--show", "mars"])
    assert res.exit_code == 2 and "unknown scenario 'mars'" in res.output
    assert len(res.output.strip().splitlines()) == 1
