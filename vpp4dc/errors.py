"""Exception types raised by vpp4dc.

Every error names the argument (or file, or plugin) at fault and what is wrong with it.
They subclass the built-in exception a caller would expect (``ValueError`` for bad
values, ``FileNotFoundError`` for missing files), so ``except ValueError`` still works.
"""

from __future__ import annotations


class VPP4DCError(Exception):
    """Base class of every error raised by vpp4dc itself."""


class InputError(VPP4DCError, ValueError):
    """An argument has the wrong shape, dtype, units or values."""


class DataFileError(VPP4DCError, OSError):
    """A file could not be read or written, or holds something other than what was declared."""


class OutputError(DataFileError):
    """An output could not be written (folder not writable, disk full, locked by another run).

    Raised by the atomic writers of [`vpp4dc.io`][vpp4dc.io] and by [`vpp4dc.runs.locks`][vpp4dc.runs.locks]; a long run
    stops on it instead of recording every following frame as failed.
    """


class PluginError(VPP4DCError, RuntimeError):
    """A plugin failed to load, registered a duplicate name, or broke the matcher contract."""


class UnknownNameError(VPP4DCError, KeyError):
    """A matcher or pattern name that no installed plugin registers."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly instead
        return str(self.args[0]) if self.args else ""


class MissingFileError(DataFileError, FileNotFoundError):
    """A file or folder the caller named does not exist."""


class UnknownOptionError(InputError, TypeError):
    """An option (keyword argument) that a matcher, pattern or baseline factory does not take.

    The message lists the valid options; it is a ``TypeError`` too, as Python's own
    "unexpected keyword argument" is.
    """
