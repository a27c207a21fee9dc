"""The README's quick start and CI must agree."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _ci_test_command() -> str:
    lines = (ROOT / ".ci" / "run").read_text().splitlines()
    return lines[-1].strip()


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    command = _ci_test_command()
    assert "pytest" in command
    assert f"\n{command}\n" in readme


def test_readme_quick_start_has_run_command():
    readme = (ROOT / "README.md").read_text()
    assert "python -m pip install . && vgswarm run --scenario open --seed 0" in readme
