"""Which SUMO release is installed, and whether its parts are one release.

SUMO ships as five PyPI distributions: ``eclipse-sumo`` (the ``sumo`` and ``netconvert``
binaries), ``sumo-data``, ``libsumo`` (the in-process simulator), ``traci`` and ``sumolib``.
Two releases are two simulations: with the binary from 1.29.0 and libsumo from 1.28.0, the
command-line run and the in-process run of one scenario differ by up to 0.45 m in ``x``. So
every simulation checks, once per process, that the parts agree (:func:`sumo_release`), and
every result that depends on SUMO records the release it returns (docs/install.md).

Nothing here imports libsumo at module level: reading a committed result never needs SUMO.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata

from analysis.errors import SimulationError

__all__ = [
    "EXPECTED_SUMO_RELEASE",
    "SUMO_DISTRIBUTIONS",
    "SumoRelease",
    "check_same_release",
    "installed_sumo_release",
    "sumo_release",
]

#: The release ``pyproject.toml`` pins and the committed results (sample traffic, study fits,
#: closed-loop tables) were made with. A test fails when the installed release is another.
EXPECTED_SUMO_RELEASE = "1.28.0"

#: The distributions that make one SUMO release, in the order ``tdbm doctor`` prints them.
SUMO_DISTRIBUTIONS: tuple[str, ...] = ("eclipse-sumo", "sumo-data", "libsumo", "traci", "sumolib")


@dataclass(frozen=True)
class SumoRelease:
    """What each part of SUMO says its release is (``None``: not installed / not runnable)."""

    distributions: dict[str, str | None]
    #: What the ``sumo`` binary prints (``Eclipse SUMO sumo 1.28.0``), beyond its package.
    binary: str | None = None
    #: What ``libsumo.getVersion()`` reports once loaded.
    libsumo_runtime: str | None = None
    notes: list[str] = field(default_factory=list)

    def parts(self) -> dict[str, str | None]:
        """Every part's release, the runtime reports included."""
        return {
            **self.distributions,
            "sumo binary": self.binary,
            "libsumo runtime": self.libsumo_runtime,
        }

    def releases(self) -> set[str]:
        """The distinct releases among the parts that are there."""
        return {v for v in self.parts().values() if v is not None}

    @property
    def consistent(self) -> bool:
        """One release among every part that is installed."""
        return len(self.releases()) <= 1

    @property
    def release(self) -> str | None:
        """The one release, or ``None`` when parts disagree or nothing is installed."""
        found = self.releases()
        return next(iter(found)) if len(found) == 1 else None

    def describe(self) -> str:
        """``part release`` pairs on one line, for error messages."""
        return ", ".join(f"{k} {v or 'missing'}" for k, v in self.parts().items())


def _distribution_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _binary_release() -> str | None:
    from analysis.simulation.scenario import find_sumo_binary

    try:
        binary = find_sumo_binary("sumo")
        out = subprocess.run(
            [binary, "--version"], capture_output=True, text=True, timeout=30, check=False
        ).stdout
    except (SimulationError, OSError, subprocess.TimeoutExpired):
        return None
    # first line: "Eclipse SUMO sumo 1.28.0" (a build from git adds "+0123-abcdef")
    words = out.splitlines()[0].split() if out.strip() else []
    return words[-1].split("+")[0] if words else None


def _libsumo_runtime_release() -> str | None:
    try:
        import libsumo
    except ImportError:
        return None
    # getVersion() -> (API level, "SUMO 1.28.0")
    return str(libsumo.getVersion()[1]).split()[-1].split("+")[0]


def installed_sumo_release(*, runtime: bool = True) -> SumoRelease:
    """Read every part's release; ``runtime`` also runs the binary and loads libsumo."""
    dists = {name: _distribution_version(name) for name in SUMO_DISTRIBUTIONS}
    if not runtime:
        return SumoRelease(distributions=dists)
    return SumoRelease(
        distributions=dists, binary=_binary_release(), libsumo_runtime=_libsumo_runtime_release()
    )


def check_same_release(found: SumoRelease) -> str:
    """The release ``found`` names, or a :class:`SimulationError` saying which parts disagree."""
    if found.release is None:
        if not found.releases():
            raise SimulationError("SUMO is not installed; install the `sim` extra (make install)")
        raise SimulationError(
            f"SUMO's parts are not one release ({found.describe()}): two releases simulate "
            f"differently; reinstall from the lock (make install) or pin all of "
            f"{', '.join(SUMO_DISTRIBUTIONS)} to one release"
        )
    return found.release


@lru_cache(maxsize=1)
def sumo_release() -> str:
    """The installed SUMO release, checked once per process: every part must agree.

    Raises
    ------
    SimulationError
        If the parts are different releases (naming each), or SUMO is not installed.
    """
    return check_same_release(installed_sumo_release())
