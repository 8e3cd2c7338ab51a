"""The one progress convention of both tools.

Library functions report in one of two ways, both optional and silent by default:

* counted work takes ``progress: Callable[[int, int], None] | None``, called with (done, total);
* work in named steps takes ``say: Callable[[str], None] | None``, called with one line of text.

The command-line tools make those callables here: ``counter(desc)`` draws a tqdm bar on stderr
(a context manager: the bar appears with the first call and is closed on the way out) and
``teller(prefix)`` prints ``prefix: line`` to stderr. Both do nothing when ``quiet``. The frame
loops of ``track run`` and ``track synth`` are tqdm bars themselves.
"""
from __future__ import annotations

import contextlib
import sys
from typing import Callable, Iterator


def teller(prefix: str | None = None, *, quiet: bool = False) -> Callable[[str], None]:
    """A ``say`` callable: each line to stderr (after ``prefix: `` when given), flushed; nothing
    when ``quiet``."""
    def say(line: str) -> None:
        if not quiet:
            print(f"{prefix}: {line}" if prefix else line, file=sys.stderr, flush=True)
    return say


@contextlib.contextmanager
def counter(desc: str, *, unit: str = "it", quiet: bool = False) -> Iterator[Callable[[int, int], None]]:
    """A ``progress(done, total)`` callable that drives a tqdm bar named ``desc`` on stderr; the
    bar starts at the first call (after the caller's checks) and is closed when the block ends."""
    from tqdm import tqdm

    bars = []

    def progress(done: int, total: int) -> None:
        if not bars:
            bars.append(tqdm(desc=desc, unit=unit, total=total, disable=quiet))
        bars[0].n = done
        bars[0].refresh()

    try:
        yield progress
    finally:
        for b in bars:
            b.close()
