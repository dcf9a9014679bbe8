"""Errors the solver raises: each says what is wrong and, for layouts, where (paper cell names)."""


class SolverError(Exception):
    """Base class of every error the solver raises on purpose."""


class LayoutError(SolverError, ValueError):
    """A layout string is malformed: unknown character, ragged rows, unreachable goal..."""


class NotConvergedError(SolverError, RuntimeError):
    """Value iteration or policy evaluation hit its sweep limit before the residual fell below
    eta."""


class IllDefinedProblemError(SolverError, RuntimeError):
    """An SSP whose solution is not proper (the paper's state-predictability counterexample)."""
