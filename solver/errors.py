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


class SolverConfigError(SolverError, ValueError):
    """A study config's solver tables are unusable: which table and what is wrong.

    key:     the TOML table, dotted ("conditions.soft", "mdp_b", "mazes.M1", "solver")
    message: starts with the key inside that table ("softmax_tau: does not apply to mdp_s ...")

    so a caller can print `file: [key] message`. str(error) is `[key] message`, except for the
    readers' errors that predate the key/message form, which keep their one-line text.
    """

    def __init__(self, key: str, message: str, *, text: str | None = None) -> None:
        self.key, self.message = key, message
        super().__init__(text if text is not None else f"[{key}] {message}")
