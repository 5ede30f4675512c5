"""The errors a filter raises on a malformed argument, in a module of their own (it imports
nothing), so that a command can catch them before it imports the filters."""

from __future__ import annotations

__all__ = ["FilterInputError", "NonFiniteInputError"]


class FilterInputError(ValueError):
    """A malformed argument of a filter: the message names it; the filter state is unchanged."""


class NonFiniteInputError(FilterInputError):
    """A strict filter's ``u``, or a present group of its ``y``, holds NaN or inf.

    A subclass of :class:`FilterInputError`, so that a caller with its own policy for such
    samples (drop the bad groups, hold the last input) can catch just this case.
    """
