"""The one exception hierarchy of the project.

Expected failures (no plan, no grasp, a fault during execution) are returned as values.
Exceptions are for misuse and bad input: a malformed problem, an invalid configuration,
a call made in the wrong state. Every message names the offending key, line or value.
"""

from __future__ import annotations

__all__ = [
    "TubeError",
    "ConfigError",
    "ProblemFormatError",
    "SceneError",
    "ProtocolError",
    "StateError",
]


class TubeError(Exception):
    """Base of every exception raised on purpose by this project."""


class ConfigError(TubeError):
    """A configuration file or parameter is missing or has an invalid value.

    Attributes:
        key: dotted path of the offending key, e.g. ``racks.rack_5x10.pitch_x_m``.
    """

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"config {key}: {problem}")
        self.key = key
        self.problem = problem


class ProblemFormatError(TubeError):
    """A problem file (``spec/problem-format.md``) is malformed.

    The message is one line naming the rack, the row and the problem.
    """


class SceneError(TubeError):
    """A scene file is malformed or physically impossible (rack in the table, out of reach...)."""


class ProtocolError(TubeError):
    """A wire message (EGM, CAN) could not be decoded or would be unsafe to send."""


class StateError(TubeError):
    """A call was made while the component is in a state that does not allow it."""
