"""Which format an input file is in: an explicit ``nmea:``, ``csv:`` or ``rtklib:`` prefix,
else detected from the first lines of its content."""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from agrinav.errors import FormatError, InputError
from agrinav.importers.rtklib import looks_like_rtklib


class SourceFormat(Enum):
    NMEA = "nmea"
    CSV = "csv"
    RTKLIB = "rtklib"


@dataclass(frozen=True)
class Source:
    """An input file and its format."""

    path: Path
    format: SourceFormat

    def __str__(self) -> str:
        return f"{self.format.value}:{self.path}"


_NMEA_LINE = re.compile(r"\$[A-Z][A-Z0-9]{4,5},")
_HEAD_LINES = 200


def _head(path: Path) -> list[str]:
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a directory, expected a file")
    try:
        with path.open("r", encoding="ascii", errors="replace") as fh:
            return [line for _, line in zip(range(_HEAD_LINES), fh, strict=False)]
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None


def detect_format(path: Path) -> SourceFormat:
    """Format of ``path`` from its first lines.

    NMEA: a line holding ``$` + talker + type + ``,``; RTKLIB: a ``%`` header naming the
    time system and latitude; CSV: a first data line with commas.

    Raises:
        InputError: missing or unreadable file.
        FormatError: none of the formats fits.
    """
    head = _head(path)
    if looks_like_rtklib(head):
        return SourceFormat.RTKLIB
    if any(_NMEA_LINE.search(line) for line in head):
        return SourceFormat.NMEA
    body = [ln.strip() for ln in head if ln.strip() and not ln.lstrip().startswith("#")]
    if body and "," in body[0]:
        return SourceFormat.CSV
    if not body:
        raise FormatError(f"{path}: empty file, cannot tell its format")
    raise FormatError(f"{path}: cannot tell the format (not NMEA, RTKLIB .pos or CSV); "
                      "prefix the name with nmea:, rtklib: or csv:")


def parse_source(spec: str | Path) -> Source:
    """``nmea:FILE``, ``csv:FILE``, ``rtklib:FILE`` or a plain ``FILE`` (detected).

    Raises:
        InputError: missing or unreadable file.
        FormatError: the format cannot be detected.
    """
    s = str(spec)
    kind, sep, rest = s.partition(":")
    if sep and kind.lower() in {f.value for f in SourceFormat} and rest:
        p = Path(rest)
        _head(p)  # existence and readability, checked now
        return Source(p, SourceFormat(kind.lower()))
    p = Path(s)
    return Source(p, detect_format(p))
