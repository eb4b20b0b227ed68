"""One SUMO release everywhere: the check, what results record, and `tdbm doctor`.

Two SUMO releases are two simulations (the binary of 1.29.0 and libsumo of 1.28.0 differ by up to
0.45 m in x on one scenario), so a mixed install is refused and every SUMO result names its
release.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from analysis.errors import InputError, SimulationError
from analysis.navigation.closed_loop.runner import check_same_release, releases_of
from analysis.simulation.release import (
    EXPECTED_SUMO_RELEASE,
    SUMO_DISTRIBUTIONS,
    SumoRelease,
)
from analysis.simulation.release import check_same_release as check_parts
from app.commands import doctor


def _release(dists: dict[str, str | None], **runtime: str | None) -> SumoRelease:
    return SumoRelease(distributions=dists, **runtime)


ONE = {name: "1.28.0" for name in SUMO_DISTRIBUTIONS}


def test_one_release_is_accepted() -> None:
    assert check_parts(_release(ONE, binary="1.28.0", libsumo_runtime="1.28.0")) == "1.28.0"


def test_a_binary_of_another_release_is_refused_naming_both() -> None:
    # what a fresh install gave when the index served eclipse-sumo 1.29.0 and libsumo 1.28.0
    mixed = {**ONE, "eclipse-sumo": "1.29.0", "sumo-data": "1.29.0"}
    with pytest.raises(SimulationError) as err:
        check_parts(_release(mixed, binary="1.29.0", libsumo_runtime="1.28.0"))
    assert "eclipse-sumo 1.29.0" in str(err.value)
    assert "libsumo 1.28.0" in str(err.value)


def test_nothing_installed_says_how_to_install() -> None:
    with pytest.raises(SimulationError, match="install the `sim` extra"):
        check_parts(_release(dict.fromkeys(SUMO_DISTRIBUTIONS)))


def test_episodes_of_another_release_are_not_resumed(tmp_path: Path) -> None:
    have = pd.DataFrame({"situation": ["a"], "sumo_release": ["1.27.0"]})
    with pytest.raises(InputError, match=r"SUMO 1\.27\.0 and this is SUMO 1\.28\.0"):
        check_same_release(have, tmp_path / "episodes.csv", "1.28.0")
    check_same_release(have.assign(sumo_release="1.28.0"), tmp_path / "e.csv", "1.28.0")


def test_episodes_from_before_the_column_are_unrecorded(tmp_path: Path) -> None:
    old = pd.DataFrame({"situation": ["a", "b"]})
    assert releases_of(old) == "unrecorded"
    with pytest.raises(InputError, match="SUMO unrecorded"):
        check_same_release(old, tmp_path / "episodes.csv", "1.28.0")


def test_lock_mismatches_name_the_package_and_both_versions(tmp_path: Path) -> None:
    lock = tmp_path / "lock.txt"
    lock.write_text(
        "# made by make lock\n"
        "numpy==0.0.1\n"
        "    # via tdbm\n"
        "no-such-package-tdbm==1.0\n"
        f"pytest=={pytest.__version__}\n"
    )
    problems = doctor.lock_mismatches(lock)
    assert len(problems) == 2
    assert problems[0].startswith("numpy: locked 0.0.1, installed ")
    assert problems[1] == "no-such-package-tdbm: locked 1.0, installed missing"


def test_doctor_exits_1_and_names_the_parts_of_a_mixed_install(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from analysis.simulation import release
    from app.cli import cli

    mixed = _release({**ONE, "eclipse-sumo": "1.29.0"}, binary="1.29.0")
    monkeypatch.setattr(release, "installed_sumo_release", lambda: mixed)
    result = CliRunner().invoke(cli, ["doctor"])
    assert result.exit_code == 1
    assert "eclipse-sumo 1.29.0" in result.output
    assert "2 releases" in result.output


@pytest.mark.sumo
def test_doctor_passes_on_the_locked_install() -> None:
    pytest.importorskip("libsumo")
    from app.cli import cli

    result = CliRunner().invoke(cli, ["doctor"])
    assert result.exit_code == 0, result.output
    assert f"ok: SUMO {EXPECTED_SUMO_RELEASE}" in result.output
