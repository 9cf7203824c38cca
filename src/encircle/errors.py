"""Exception and warning hierarchy of encircle.

Every error subclasses a built-in so that generic handlers still work:
bad input is a :class:`ValueError`, a run that goes numerically wrong is an
:class:`ArithmeticError`, a variable a result did not record a :class:`KeyError`::

    EncircleError
    ├── InputError (ValueError)          bad input of any kind: the CLI exits 2
    │   ├── ScenarioError                a parameter is invalid
    │   │   ├── GraphError               the graph breaks Assumption 2 and friends
    │   │   └── UnstableSettingError     a sampled setting whose loop is unstable
    │   ├── ResultFileError              a saved result or sweep store cannot be read
    │   └── SchedulerError               a cluster cannot be reached or started
    ├── NotRecordedError (KeyError)      a result did not record that variable
    └── NumericalError (ArithmeticError) the run diverged; the CLI exits 3
"""

from __future__ import annotations

import re
import reprlib
from typing import Any

__all__ = [
    "MAX_SHOWN_DIGITS",
    "EncircleError",
    "EncircleWarning",
    "GraphError",
    "InputError",
    "NotRecordedError",
    "NumericalError",
    "ResultFileError",
    "ScenarioError",
    "SchedulerError",
    "UnstableSettingError",
    "shorten_numbers",
    "shown",
]

#: Most digits of one number an error shows; a longer run of digits is shown as its
#: first and last digits and its length (:func:`shorten_numbers`).
MAX_SHOWN_DIGITS = 40
#: A run of more digits than that. ``\d{41,}`` matches in linear time: it never
#: backtracks into a run it has started, so any text is shortened in one pass.
_DIGIT_RUN = re.compile(rf"\d{{{MAX_SHOWN_DIGITS + 1},}}")
#: Longest text of one value an error shows, characters.
_SHOWN_CHARS = 60


def shorten_numbers(text: str) -> str:
    """``text`` with every run of more than :data:`MAX_SHOWN_DIGITS` digits shortened.

    ``"1234567890...(5,000 digits)"`` in place of the run, so that a number echoed
    in an error stays short and every pattern run on the message afterwards
    (the command's list summary) sees runs of bounded length: one pass, linear
    in the length of ``text``.
    """
    return _DIGIT_RUN.sub(lambda m: f"{m[0][:10]}...({len(m[0]):,} digits)", text)


class _Shown(reprlib.Repr):
    """``repr`` cut to a short text, and safe for an integer of any size."""

    def __init__(self) -> None:
        super().__init__()
        self.maxlevel, self.maxlist, self.maxtuple, self.maxdict = 3, 8, 8, 6
        self.maxstring = self.maxother = _SHOWN_CHARS

    def repr_int(self, x: int, level: int) -> str:
        # str() of an int beyond Python's digit limit (4,300 digits, some 14,000 bits)
        # raises ValueError; its size is known without the text, to a digit.
        if x.bit_length() > 14_000:
            sign = "-" if x < 0 else ""
            return f"{sign}<an integer of about {int(x.bit_length() * 0.30103):,} digits>"
        return shorten_numbers(repr(x))


_SHOWN = _Shown()


def shown(value: Any) -> str:
    """``repr(value)`` as an error shows it: short, and never raising.

    Strings, lists and mappings are cut (:mod:`reprlib`), an integer of more
    than :data:`MAX_SHOWN_DIGITS` digits is named by its length (an integer of
    over 4,300 digits has no ``repr`` at all under Python's default limit).
    """
    try:
        return _SHOWN.repr(value)
    except Exception:  # a foreign object whose repr fails: name its type
        return f"<{type(value).__name__}>"


class EncircleError(Exception):
    """Base class of every error raised by encircle."""


class InputError(EncircleError, ValueError):
    """Bad input: a value, a file or an address given by the user.

    The message is one line of the form ``path: got VALUE, expected WHAT``;
    the command-line tool prints it and exits with code 2.

    Parameters
    ----------
    path : str
        What the input is: a dotted key path, an option or a file.
    message : str
        What is wrong and what was expected.
    """

    def __init__(self, path: str, message: str) -> None:
        self.path = path
        self.detail = message
        super().__init__(f"{path}: {message}" if path else message)


class ScenarioError(InputError):
    """A parameter is invalid.

    The message is one line of the form ``path: got VALUE, expected WHAT``.

    Parameters
    ----------
    path : str
        Dotted key path of the offending field, e.g. ``"vehicles.offset[0]"``.
    message : str
        What is wrong and what was expected.
    """


class GraphError(ScenarioError):
    """The information-exchange graph is invalid (Assumption 2 and friends)."""


class UnstableSettingError(ScenarioError):
    """A sampled-data setting whose closed loop is unstable.

    Attributes
    ----------
    spectral_radius : float
        Spectral radius of the tick-to-tick map at the requested period.
    max_stable_period : float or None
        Largest stable sample period for the same gains and graph, in s.
    """

    def __init__(
        self,
        path: str,
        message: str,
        spectral_radius: float,
        max_stable_period: float | None,
    ) -> None:
        self.spectral_radius = spectral_radius
        self.max_stable_period = max_stable_period
        super().__init__(path, message)


class ResultFileError(InputError):
    """A saved result, log or sweep store cannot be read (missing, damaged or foreign).

    ``path`` names the file.
    """


class SchedulerError(InputError):
    """A cluster scheduler cannot be reached or started; ``path`` names the address or option."""


class NotRecordedError(EncircleError, KeyError):
    """A variable that the result did not record (e.g. a signal of a metrics-only run)."""

    def __init__(self, message: str) -> None:
        self.message = message
        super().__init__(message)

    def __str__(self) -> str:
        # KeyError's own str() quotes its argument; this is a sentence.
        return self.message


class NumericalError(EncircleError, ArithmeticError):
    """A simulation produced non-finite or runaway values.

    Attributes
    ----------
    time : float
        Simulation time (s) of the first bad state.
    vehicle : int
        1-based number of the first vehicle whose state went bad.
    trial : int
        Index of the trial in which it happened.
    result : Any
        The :class:`~encircle.Result` computed up to the last good state.
    """

    def __init__(self, message: str, *, time: float, vehicle: int, trial: int, result: Any) -> None:
        self.time = time
        self.vehicle = vehicle
        self.trial = trial
        self.result = result
        super().__init__(message)


class EncircleWarning(UserWarning):
    """A setting that runs but that the analysis does not cover."""
