"""The one exception hierarchy of attnplan and every exit code of the command line.

Each exception class carries its exit code; the codes that are not exceptions (a plan that
``check`` finds invalid, an interrupted run) are named here too, so that README's table and
the CLI read from one list (:data:`EXIT_CODES`).
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_INVALID_PLAN = 1  # check: the plan has violations (they are listed); not an exception
EXIT_ENGINE = 1  # experiment sweep: the engine failed (EngineError)
EXIT_INPUT = 2  # bad input, including usage errors from argparse
EXIT_NO_PLAN = 3  # infeasible, or no plan found within the limits
EXIT_INTERNAL = 4  # a solver's (or a realised run's) plan fails the checker, or an unexpected error: a bug
EXIT_EXECUTION = 5  # a mission could not be run to the end
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM (128 + SIGINT, the shell's convention)

EXIT_CODES: dict[int, str] = {
    EXIT_OK: "success (check: the plan is valid)",
    EXIT_INVALID_PLAN: "check: the plan is invalid; the violations are listed (experiment sweep: the engine failed, e.g. a worker died)",
    EXIT_INPUT: "bad input: a one-line message names the file, the robot and the field; nothing is written",
    EXIT_NO_PLAN: "infeasible (critical segments but 0 operators), or no plan found within the limits",
    EXIT_INTERNAL: "internal error: a solver produced a plan the checker rejects, or another bug (please report it)",
    EXIT_EXECUTION: "execution: robots did not connect, or the mission did not complete",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C or SIGTERM); nothing half-written is left behind",
}


class AttnplanError(Exception):
    """Base class of every error attnplan raises on purpose; each subclass names its exit
    code (raised as itself it would be a bug: exit 4)."""

    exit_code = EXIT_INTERNAL


class InputError(AttnplanError):
    """A problem or plan file is missing, unreadable or malformed, or an output cannot be
    written (exit code 2)."""

    exit_code = EXIT_INPUT


class InfeasibleError(AttnplanError):
    """The problem has no valid plan at all, e.g. critical segments but no operator (exit 3)."""

    exit_code = EXIT_NO_PLAN


class NoPlanFoundError(AttnplanError):
    """A solver stopped (budget, time limit) without finding a plan (exit code 3)."""

    exit_code = EXIT_NO_PLAN


class PlanCheckError(AttnplanError):
    """A solver produced a plan that the independent checker rejects: a bug (exit code 4)."""

    exit_code = EXIT_INTERNAL


class ExecutionError(AttnplanError):
    """A mission could not be run: robots did not connect, a connection was refused (exit 5)."""

    exit_code = EXIT_EXECUTION


class EngineError(AttnplanError):
    """A sweep's engine itself failed (a worker process died, the scheduler went away): exit 1."""

    exit_code = EXIT_ENGINE
