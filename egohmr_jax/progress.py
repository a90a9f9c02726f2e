"""Progress bars that stay readable in log files.

On a terminal tqdm redraws every 0.1 s. Written to a file or a pipe (a SLURM or CI log) each
redraw is a new record, and a training run leaves megabytes of them; there the bars redraw
every :data:`LOG_INTERVAL_S` seconds instead. Notebook bars are left as tqdm makes them.
"""

from __future__ import annotations

import sys

from tqdm.auto import tqdm

#: Seconds between redraws of a bar that does not write to a terminal.
LOG_INTERVAL_S = 30.0


def bar(iterable=None, **kwargs) -> tqdm:
    """``tqdm(iterable, **kwargs)``, redrawn every ``LOG_INTERVAL_S`` s outside a terminal."""
    stream = kwargs.get("file") or sys.stderr
    isatty = getattr(stream, "isatty", None)
    in_notebook = any(cls.__module__ == "tqdm.notebook" for cls in tqdm.__mro__)
    if not in_notebook and not (callable(isatty) and isatty()):
        kwargs.setdefault("mininterval", LOG_INTERVAL_S)
    return tqdm(iterable, **kwargs)
