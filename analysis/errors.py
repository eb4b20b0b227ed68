"""Every error the platform raises on purpose, in one tree (the web app's statuses in brackets)::

    TdbmError
    ├── InputError (ValueError)                 [422] the caller's data or arguments are wrong
    │   ├── TrackDataError                      a trajectory file or table is malformed
    │   ├── MappingError                        responses, features or parameters give no model
    │   ├── ScoreError                          neighbour scores cannot come from what was given
    │   ├── SceneError                          a planner scene the planner cannot evaluate
    │   ├── PayloadError                        a planner request the service cannot evaluate
    │   │   └── WorkLimitError            [413] ... because it asks for too much work
    │   ├── ManifestError                       a clip manifest is missing or breaks its schema
    │   ├── SelectionError                      no clip window satisfies a selection
    │   ├── InvalidResponseError                a survey answer is well-formed but wrong here
    │   └── ControlCharacterError               a text field holds NUL or another control char
    ├── AuthenticationError               [401] credentials that name nobody
    │   └── UnknownTokenError                   a participant token that is not current
    ├── NotPermittedError                 [403] a known caller acting on what is not theirs
    │   ├── NotAssignedError                    a clip outside the participant's assignment
    │   └── WrongParticipantError               a participant token used on another's id
    ├── NotFoundError (LookupError)       [404] the named thing is not stored
    │   └── FitNotFoundError                    a mapping fit (or its figure, or any fit)
    ├── ConflictError                     [409] the request contradicts what is stored
    │   ├── ResponseConflictError               a different answer to a clip is stored
    │   ├── ResumeNeedsSessionError             a known platform id without its attempt id
    │   └── AlreadyStartedError                 a platform id that has started already
    ├── UnavailableError                  [503] the work cannot be done now
    │   ├── NoClipsError                        no active clip to assign
    │   └── HeavyBusyError                      every heavy-work process is busy (Retry-After)
    ├── DependencyError (RuntimeError)    [500] a tool or service the work needs failed
    │   ├── SimulationError                     SUMO or one of its tools is missing or failed
    │   └── RaterSimulationError                the survey server refused simulated raters
    └── SetupError (RuntimeError)         [500] the installation cannot run: fix the setup
        ├── ConfigurationError                  settings that cannot run a study
        └── DatabaseNotMigratedError            the schema is missing or not at the latest

The classes know nothing of HTTP: ``app.main.ERROR_STATUS`` maps them to statuses (the most
specific class in an error's MRO wins), and anything else a request raises is a logged 500 with
a generic body. So a ``ValueError`` from a bug is a 500, never "your input is wrong".
:class:`InputError` and :class:`NotFoundError` are also ``ValueError`` and ``LookupError``
because callers (and the standard library's conventions) catch those. Each class is defined
here only; the modules that raise it import it from here (and re-export it, so
``from analysis.tracks import TrackDataError`` keeps working).

An error pickles with its attributes (:meth:`TdbmError.__reduce__`), since the web app's heavy
work runs in other processes and their errors come back to the request that asked.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "AlreadyStartedError",
    "AuthenticationError",
    "ConfigurationError",
    "ConflictError",
    "ControlCharacterError",
    "DatabaseNotMigratedError",
    "DependencyError",
    "FitNotFoundError",
    "HeavyBusyError",
    "InputError",
    "InvalidResponseError",
    "ManifestError",
    "MappingError",
    "NoClipsError",
    "NotAssignedError",
    "NotFoundError",
    "NotPermittedError",
    "PayloadError",
    "RaterSimulationError",
    "ResponseConflictError",
    "ResumeNeedsSessionError",
    "SceneError",
    "ScoreError",
    "SelectionError",
    "SetupError",
    "SimulationError",
    "TdbmError",
    "TrackDataError",
    "UnavailableError",
    "UnknownTokenError",
    "WorkLimitError",
    "WrongParticipantError",
]


def _rebuild(cls: type[TdbmError], args: tuple[Any, ...], state: dict[str, Any]) -> TdbmError:
    exc = cls.__new__(cls)
    exc.args = args
    exc.__dict__.update(state)
    return exc


class TdbmError(Exception):
    """Base of every error the platform raises on purpose; the message says what and where."""

    #: Names the offending field of a request (dotted), or "" when it is the request as a whole.
    field: str = ""
    #: Where the field is: "body", "query", "path" or "form" (the ``loc`` of a 422 item).
    location: str = "body"
    #: The ``type`` of the error item in a 422 body (app.api.errors.error_item).
    error_type: str = "value_error"

    @property
    def detail(self) -> str:
        """The message, as an API error body carries it."""
        return str(self)

    def __reduce__(self) -> tuple[Any, ...]:
        # The default pickles only ``args`` and calls ``cls(*args)``, which fails for classes
        # with keyword-only fields (TrackDataError) and drops attributes (``field``).
        return (_rebuild, (type(self), self.args, dict(self.__dict__)))


# --- categories (what went wrong, not where) ---------------------------------------------------


class InputError(TdbmError, ValueError):
    """The caller's data or arguments are wrong; fixing them is the caller's job."""


class AuthenticationError(TdbmError):
    """The credentials given name nobody (unknown, revoked or malformed)."""


class NotPermittedError(TdbmError):
    """A known caller asks to act on something that is not theirs."""


class NotFoundError(TdbmError, LookupError):
    """The thing a request names is not stored."""


class ConflictError(TdbmError):
    """The request contradicts what is already stored."""


class UnavailableError(TdbmError):
    """The work cannot be done now (nothing to serve yet, or every worker busy)."""


class DependencyError(TdbmError, RuntimeError):
    """A tool or service the work needs is missing or failed (not the caller's fault)."""


class SetupError(TdbmError, RuntimeError):
    """The installation or its settings cannot run: an operator must fix the setup."""


# --- input ---------------------------------------------------------------------------------------


class TrackDataError(InputError):
    """Raised when a trajectory file or table is malformed.

    The message always names the source, and where known the line and the column, and says what
    was expected, so the CLI can print it as one line.
    """

    def __init__(
        self,
        message: str,
        *,
        source: str,
        line: int | None = None,
        column: str | None = None,
    ) -> None:
        self.source = source
        self.line = line
        self.column = column
        self.reason = message
        where = source
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column {column!r}"
        super().__init__(f"{where}: {message}")


class MappingError(InputError):
    """Raised when responses, clip features or parameters cannot give a well-defined mapping:
    a missing column, a rating out of range, too few responses or clips for the number of
    parameters, a constant feature or target, an unknown feature name."""

    error_type = "mapping_error"


class ScoreError(InputError):
    """Raised when neighbour scores cannot be computed from what was given (the message says
    which): unknown feature keys, histories that are not tracks, a model that gives no score."""


class SceneError(InputError):
    """Raised when the planner cannot evaluate a scene as given (an unknown policy, the TDBM
    cost asked for with a neighbour that has no scores)."""


class PayloadError(InputError):
    """Raised when a planner request passes its schema but the service cannot evaluate it (an
    unknown model name, a stored fit that cannot be used); the message names the field."""


class WorkLimitError(PayloadError):
    """Raised when a planner request asks for more candidate × neighbour × step evaluations than
    the budget (app.schemas.planner.LIMITS)."""


class ManifestError(InputError):
    """Raised when a clip manifest is missing, not JSON, or breaks its schema (the message names
    the file, the clip and the field)."""


class SelectionError(InputError):
    """Raised when no window satisfies a clip selection (e.g. a requested vehicle is never whole
    inside the section for W seconds)."""


class InvalidResponseError(InputError):
    """Raised when a well-formed survey field is wrong for this clip (e.g. ``watched_s`` too
    short); ``field`` names it."""

    def __init__(self, field: str, detail: str) -> None:
        super().__init__(detail)
        self.field = field


class ControlCharacterError(InputError):
    """Raised when a text field of a request holds NUL or another control character (app.text);
    ``location`` and ``field`` name it."""

    error_type = "string_control_character"

    def __init__(self, location: str, field: str, detail: str) -> None:
        super().__init__(detail)
        self.location, self.field = location, field


# --- who may do what -----------------------------------------------------------------------------


class UnknownTokenError(AuthenticationError):
    """Raised when a bearer token is not the current token of the participant it names."""


class NotAssignedError(NotPermittedError):
    """Raised when a response names a clip that is not assigned to the participant."""


class WrongParticipantError(NotPermittedError):
    """Raised when a participant's token is used on another participant's id."""


# --- stored state --------------------------------------------------------------------------------


class FitNotFoundError(NotFoundError):
    """Raised when a fit id (or a figure of it) is not stored, or no fit is stored yet."""


class ResponseConflictError(ConflictError):
    """Raised when a participant resubmits a clip with a different body."""


class ResumeNeedsSessionError(ConflictError):
    """Raised when a platform id that already took part arrives without its attempt's id.

    A ``PROLIFIC_PID`` (or MTurk ``workerId``) is not a secret, so alone it must neither resume
    that participant's session nor start a second one under the same id.
    """


class AlreadyStartedError(ConflictError):
    """Raised when a participant would be created under a platform id (normalised) that has
    started already in this study: one person, one participant."""


# --- capacity ------------------------------------------------------------------------------------


class NoClipsError(UnavailableError):
    """Raised when a participant starts but no active clip exists."""


class HeavyBusyError(UnavailableError):
    """Raised when every heavy-work slot is taken and the queue is full (or the wait too long)."""


# --- what the platform depends on ----------------------------------------------------------------


class SimulationError(DependencyError):
    """Raised when SUMO or one of its tools is missing or fails; the message says which and why."""


class RaterSimulationError(DependencyError):
    """Raised when the survey server refuses simulated raters (bad token, no clips, an HTTP
    error), or when the simulation is asked for an unknown model or a bad count."""


class ConfigurationError(SetupError):
    """Raised by ``app.main.create_app`` when the settings cannot run a study (e.g. no admin
    token, or one too short to be secret)."""


class DatabaseNotMigratedError(SetupError):
    """Raised when the database schema is missing or not at the latest Alembic revision."""
