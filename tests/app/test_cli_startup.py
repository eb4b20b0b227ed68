"""Cheap commands start without the heavy libraries: which modules load, not how long it takes.

Typer imports every command module whenever ``tdbm`` starts, so one heavy import at the top of
any of them slows every command, ``tdbm --help`` included. These tests run the commands in a
fresh interpreter and read ``sys.modules`` afterwards. ``bench/startup.py`` measures the times.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from app.cli import cli

#: Libraries that cost a tenth of a second or more to import and that no cheap command needs.
HEAVY = ("pandas", "scipy", "sklearn", "matplotlib", "cv2", "av", "fastapi", "libsumo")

# Runs each argument list through the real CLI in one interpreter, reporting after each one
# the heavy modules that are loaded by then.
PROBE = """
import json, sys
from app.cli import cli

report = []
for args in json.loads(sys.argv[1]):
    try:
        cli(args, prog_name="tdbm")
        code = 0
    except SystemExit as exc:
        code = exc.code
    loaded = sorted({m.split(".")[0] for m in sys.modules} & set(json.loads(sys.argv[2])))
    report.append({"args": args, "code": code, "loaded": loaded})
print("PROBE " + json.dumps(report), file=sys.stderr)
"""


def _probe(invocations: list[list[str]], tmp_path, heavy=HEAVY) -> list[dict]:
    env = {
        "TDBM_DATABASE_URL": f"sqlite:///{tmp_path / 'startup.db'}",
        "PATH": "/usr/bin:/bin",
        "HOME": str(tmp_path),
    }
    done = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(invocations), json.dumps(list(heavy))],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    lines = [ln for ln in done.stderr.splitlines() if ln.startswith("PROBE ")]
    assert lines, done.stderr
    return json.loads(lines[-1].removeprefix("PROBE "))


def _command_names() -> list[list[str]]:
    """Every command and sub-command path of the CLI, as Typer builds it."""
    import typer.main

    root = typer.main.get_command(cli)
    paths: list[list[str]] = []

    def walk(group, prefix: list[str]) -> None:
        for name, command in group.commands.items():
            paths.append([*prefix, name])
            if hasattr(command, "commands"):
                walk(command, [*prefix, name])

    walk(root, [])
    return paths


def test_cli_help_serve_help_and_db_upgrade_load_no_heavy_library(tmp_path):
    invocations = [["--help"], ["serve", "--help"], ["db", "upgrade"]]
    report = _probe(invocations, tmp_path)
    assert [r["code"] for r in report] == [0, 0, 0], report
    for row in report:
        assert row["loaded"] == [], f"tdbm {' '.join(row['args'])} imported {row['loaded']}"
    assert (tmp_path / "startup.db").is_file()  # db upgrade really ran


def test_db_upgrade_at_head_loads_neither_sqlalchemy_nor_alembic(tmp_path):
    # the first run migrates the fresh file through Alembic; the second finds it at head
    report = _probe([["db", "upgrade"], ["db", "upgrade"]], tmp_path, heavy=("alembic",))
    assert [r["code"] for r in report] == [0, 0], report
    assert report[0]["loaded"] == ["alembic"]
    fresh = _probe([["db", "upgrade"]], tmp_path, heavy=("sqlalchemy", "alembic"))
    assert fresh == [{"args": ["db", "upgrade"], "code": 0, "loaded": []}]


def test_every_command_help_loads_no_heavy_library(tmp_path):
    paths = _command_names()
    assert ["features"] in paths and ["db", "upgrade"] in paths
    report = _probe([[*path, "--help"] for path in paths], tmp_path)
    for row in report:
        assert row["code"] == 0, row
        assert row["loaded"] == [], f"tdbm {' '.join(row['args'])} imported {row['loaded']}"


def test_features_command_needs_neither_scipy_nor_the_other_heavy_libraries(tmp_path):
    import numpy as np
    from trackfactory import lane_centre, make_tracks, vehicle

    from analysis.readers.ngsim import write_ngsim_txt

    frames = np.arange(40)
    t = frames / 10.0
    src = tmp_path / "tracks.txt"
    write_ngsim_txt(
        make_tracks(
            vehicle(1, frames, x=20.0 * t, y=np.full(40, lane_centre(1))),
            vehicle(2, frames, x=30.0 + 22.0 * t, y=np.full(40, lane_centre(2))),
        ),
        src,
    )
    out = tmp_path / "features.parquet"
    without_pandas = tuple(m for m in HEAVY if m != "pandas")
    report = _probe([["features", str(src), "--out", str(out)]], tmp_path, heavy=without_pandas)
    assert report[0]["code"] == 0, report
    assert report[0]["loaded"] == [], report
    assert out.is_file()


@pytest.mark.parametrize("module", ["analysis.kinematics", "analysis.features"])
def test_feature_modules_do_not_import_scipy(module, tmp_path):
    code = f"import sys, {module}; print(sorted(m for m in sys.modules if m.startswith('scipy')))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"
