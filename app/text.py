"""What text the app accepts from a request, and how platform ids are normalised.

**Control characters.** Every text field a request brings (query parameters, the path, JSON
bodies, forms, events) is refused with a 422 naming the field when it holds a C0 or C1 control
character other than tab, line feed and carriage return, or a lone UTF-16 surrogate (which a
JSON ``\\ud800`` escape can produce). PostgreSQL cannot store NUL in a text column at all, and
SQLite would store it silently, so the same input would give two answers; refusing it at the
edge gives one, on both.

**Platform ids** (:func:`normalise_platform_id`): a ``PROLIFIC_PID`` or MTurk ``workerId`` is
compared and stored after

1. Unicode NFKC (full-width ``ＡＢＣ`` is ``ABC``),
2. removing zero-width and other format characters (Unicode category Cf: U+200B, U+200C,
   U+200D, U+2060, U+FEFF, ...), which copy-and-paste brings along invisibly,
3. stripping surrounding white space,
4. case: a Prolific id is 24 hexadecimal digits (a MongoDB ObjectId, shown in lower case), so
   an id of that shape is lower-cased; an MTurk ``workerId`` is upper-case letters and digits
   and is upper-cased. Any other id keeps its case (another panel's ids may be case-sensitive).
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Iterable
from typing import Annotated

from pydantic import AfterValidator

from analysis.errors import ControlCharacterError, InputError

__all__ = [
    "SafeText",
    "check_fields",
    "control_character",
    "normalise_platform_id",
    "refuse_control",
]

#: C0 controls but tab, LF and CR; DEL and the C1 controls; lone surrogates.
_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\ud800-\udfff]")

_PROLIFIC_ID = re.compile(r"[0-9a-fA-F]{24}")


def control_character(value: str) -> str | None:
    """``"U+0000 at position 1"`` for the first refused character of ``value``, or None."""
    found = _CONTROL.search(value)
    if found is None:
        return None
    return f"U+{ord(found.group()):04X} at position {found.start()}"


def refuse_control(value: str) -> str:
    """Pydantic validator: ``value`` unchanged, or an :class:`InputError` (a ValueError, which
    pydantic reports as a 422 item at the field's ``loc``) naming the character."""
    where = control_character(value)
    if where is not None:
        raise InputError(f"text must not contain control characters; found {where}")
    return value


#: A text field of a request body (a 422 naming the field when it holds a control character).
SafeText = Annotated[str, AfterValidator(refuse_control)]


def check_fields(location: str, fields: Iterable[tuple[str, str]]) -> None:
    """Raise :class:`ControlCharacterError` for the first (name, value) holding one (the name
    itself is checked too); ``location`` is ``"query"``, ``"form"`` or ``"path"``."""
    for name, value in fields:
        for text in (name, value):
            where = control_character(text)
            if where is not None:
                shown = name if text is value else repr(name)
                raise ControlCharacterError(
                    location,
                    shown,
                    f"{location} field {shown} must not contain control characters; found {where}",
                )


def normalise_platform_id(value: str | None, *, platform: str = "prolific") -> str | None:
    """The id as stored and compared (module docstring); None for None or an empty id.

    ``platform`` is ``"prolific"`` for ``PROLIFIC_PID`` and ``"mturk"`` for ``workerId``.
    """
    if value is None:
        return None
    text = unicodedata.normalize("NFKC", value)
    text = "".join(c for c in text if unicodedata.category(c) != "Cf").strip()
    if platform == "mturk":
        text = text.upper()
    elif _PROLIFIC_ID.fullmatch(text):
        text = text.lower()
    return text or None
