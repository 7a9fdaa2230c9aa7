"""Runs and executors: completing a folder of frames (``folder``: ``complete --input-folder``),
output-folder locks (``locks``) and the executors that spread frames over processes or Ray
(``executors``). The lock names are re-exported here, where they lived before the subpackages."""

from vpp4dc.runs.locks import LOCK_NAME, OutputLock, check_output_outside_inputs

__all__ = ["LOCK_NAME", "OutputLock", "check_output_outside_inputs"]
