"""Help text is printed as written: units in square brackets survive."""

from __future__ import annotations

from typer.testing import CliRunner

from app.cli import cli


def _help(*command: str) -> str:
    result = CliRunner().invoke(cli, [*command, "--help"])
    assert result.exit_code == 0, result.output
    return " ".join(result.output.split())  # undo the wrapping


def test_help_keeps_units_in_square_brackets():
    # Rich markup would read "[s]" and "[m]" as style tags and drop them.
    text = _help("features")
    assert "Lane-change persistence k [s]." in text
    assert "Reach of v_left/v_right [m]." in text
    text = _help("simulate-traffic")
    assert "Demand [veh/h/lane]." in text
    assert "[default: DEFAULT_MIX of analysis/simulation/drivers.py" in text
