"""The one exception hierarchy of attnplan; the CLI maps each class to an exit code."""

from __future__ import annotations


class AttnplanError(Exception):
    """Base class of every error attnplan raises on purpose."""

    exit_code = 1


class InputError(AttnplanError):
    """A problem or plan file is missing, unreadable or malformed (exit code 2)."""

    exit_code = 2


class InfeasibleError(AttnplanError):
    """The problem has no valid plan at all, e.g. critical segments but no operator (exit 3)."""

    exit_code = 3


class NoPlanFoundError(AttnplanError):
    """A solver stopped (budget, time limit) without finding a plan (exit code 3)."""

    exit_code = 3


class PlanCheckError(AttnplanError):
    """A solver produced a plan that the independent checker rejects: a bug (exit code 4)."""

    exit_code = 4


class ExecutionError(AttnplanError):
    """A mission could not be run: robots did not connect, a connection was refused (exit 5)."""

    exit_code = 5
