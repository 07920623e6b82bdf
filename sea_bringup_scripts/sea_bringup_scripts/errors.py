"""The error of a bad input given to ``sea`` (no rclpy, no numpy)."""

from __future__ import annotations


class InputError(ValueError):
    """A file or option given to ``sea`` that it cannot use.

    Raised where the input enters (a config file read, a bag opened, a run's topics loaded,
    a simulation checked); the message is the one line ``sea`` prints on stderr before it
    exits with status 2: it names the file (or option) and what is wrong with it. A
    ``ValueError``, so that a library caller can catch it as one.
    """


def one_line(exc: BaseException) -> str:
    """The message of a library's exception on one line (YAML and MCAP errors span several)."""
    return " ".join(str(exc).split()) or type(exc).__name__
