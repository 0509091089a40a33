"""A closed standard output (``fresnelfit fit ... | head -c 20``) ends the output quietly.

Python's advice for a pipe closed by the reader (the ``signal`` module's notes on SIGPIPE): send
what is left to ``os.devnull`` rather than fail.  :func:`quiet_when_closed` wraps
``sys.stdout`` and ``sys.stderr`` for a command: the first write or flush that meets
``BrokenPipeError`` points the stream's descriptor at ``os.devnull``, every later write is
dropped, and the command runs on to its own exit status (its files are written by then, as
every command prints after writing).  The buffered rest is flushed when the command ends, so the
interpreter's exit finds nothing to fail on either.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


class _Quiet:
    """A text stream that turns a broken pipe into the end of its output."""

    def __init__(self, stream):
        self._stream = stream
        self.broken = False

    def _drop(self) -> None:
        self.broken = True
        with contextlib.suppress(AttributeError, OSError, ValueError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(devnull, self._stream.fileno())
            finally:
                os.close(devnull)

    def write(self, text: str) -> int:
        if not self.broken:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._drop()
        return len(text)

    def flush(self) -> None:
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._drop()
                with contextlib.suppress(BrokenPipeError, OSError, ValueError):
                    self._stream.flush()  # the buffered rest, now into os.devnull

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


@contextlib.contextmanager
def quiet_when_closed() -> Iterator[None]:
    """Within the block, a closed standard output or error ends that stream's output quietly."""
    saved = sys.stdout, sys.stderr
    out, err = _Quiet(sys.stdout), _Quiet(sys.stderr)
    sys.stdout, sys.stderr = out, err
    try:
        yield
    finally:
        out.flush()
        err.flush()
        sys.stdout, sys.stderr = saved
