"""Validation of VDA 5050 2.0.0 messages against the schemas in tests/data/vda5050/.

The schemas were written from the tables of the spec (sections 6 and 7), see the files'
descriptions. Use in tests::

    from vda5050_schema import check_message, SCHEMAS
    check_message("state", message)   # AssertionError listing every violation
"""

from __future__ import annotations

import json
import re
from datetime import datetime
from pathlib import Path

from jsonschema import Draft202012Validator, FormatChecker

SCHEMA_DIR = Path(__file__).parents[1] / "data" / "vda5050"
KINDS = ("order", "instantActions", "state", "connection", "visualization", "factsheet")

SCHEMAS: dict[str, dict] = {
    kind: json.loads((SCHEMA_DIR / f"{kind}.schema.json").read_text(encoding="utf-8"))
    for kind in KINDS
}

_DATE_TIME = re.compile(
    r"^(\d{4})-(\d{2})-(\d{2})[Tt](\d{2}):(\d{2}):(\d{2})(\.\d+)?([Zz]|[+-]\d{2}:\d{2})$"
)


def _format_checker() -> FormatChecker:
    checker = FormatChecker()
    if "date-time" not in checker.checkers:
        # jsonschema only checks "date-time" when rfc3339-validator is installed; without it the
        # format would be silently ignored, so check RFC 3339 date-times here instead.
        @checker.checks("date-time", raises=ValueError)
        def _is_date_time(instance: object) -> bool:
            if not isinstance(instance, str):
                return True
            m = _DATE_TIME.match(instance)
            if m is None:
                return False
            year, month, day, hour, minute, second = (int(g) for g in m.groups()[:6])
            datetime(year, month, day, hour, minute, min(second, 59))  # ValueError if invalid
            return second <= 60
    return checker


FORMAT_CHECKER = _format_checker()
VALIDATORS: dict[str, Draft202012Validator] = {}
for _kind, _schema in SCHEMAS.items():
    Draft202012Validator.check_schema(_schema)
    VALIDATORS[_kind] = Draft202012Validator(_schema, format_checker=FORMAT_CHECKER)


def errors(kind: str, message: dict) -> list[str]:
    """All violations of `message` against the schema of `kind`, as readable lines."""
    if kind not in VALIDATORS:
        raise KeyError(f"unknown VDA 5050 message kind {kind!r}; known: {', '.join(KINDS)}")
    found = sorted(VALIDATORS[kind].iter_errors(message), key=lambda e: list(map(str, e.path)))
    return [f"at /{'/'.join(map(str, e.path))}: {e.message}" for e in found]


def check_message(kind: str, message: dict) -> None:
    """Raise AssertionError naming every violation if `message` is not a valid `kind` message."""
    problems = errors(kind, message)
    if problems:
        listing = "\n  ".join(problems)
        raise AssertionError(
            f"invalid VDA 5050 {kind} message ({len(problems)} violation(s)):\n  {listing}"
        )
