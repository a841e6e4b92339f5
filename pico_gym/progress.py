"""Progress bars that suit both a terminal and a log file.

In a terminal a bar redraws a few times a second. Written to a file (CI logs, ``nohup``,
``> run.log``) every redraw is another frame in the file: one ``collect`` of 100 demos used to
write about 200. [`progress_bar`][pico_gym.progress.progress_bar] keeps tqdm's terminal behaviour and, when the stream is not
a terminal, redraws at most once a minute (plus the final state), so a log holds a handful of
lines per bar. Update postfixes with ``set_postfix(..., refresh=False)``: the next ``update``
shows them, at the bar's own pace.
"""

from __future__ import annotations

import sys
from typing import Any

from tqdm.auto import tqdm

__all__ = ["LOG_INTERVAL_S", "progress_bar"]

#: seconds between redraws when the bar writes to a file rather than a terminal
LOG_INTERVAL_S = 60.0


def progress_bar(total: int | None = None, file=None, **kwargs: Any) -> tqdm:
    """A tqdm bar; to a non-terminal stream it redraws at most every [`LOG_INTERVAL_S`][pico_gym.progress.LOG_INTERVAL_S] seconds."""
    stream = sys.stderr if file is None else file
    if not (hasattr(stream, "isatty") and stream.isatty()):
        kwargs = {
            **kwargs,
            "mininterval": LOG_INTERVAL_S,
            "maxinterval": 2 * LOG_INTERVAL_S,
            "dynamic_ncols": False,
            "ncols": 100,
        }
    return tqdm(total=total, file=stream, **kwargs)
