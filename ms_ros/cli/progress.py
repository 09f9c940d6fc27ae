"""A progress bar on stderr for long batch runs: drawn only on a terminal, silent otherwise."""
import sys
import time


def _clock(seconds):
    """H:MM:SS or M:SS for a duration."""
    seconds = int(round(max(seconds, 0)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f'{h}:{m:02d}:{s:02d}' if h else f'{m}:{s:02d}'


class Progress:
    """`with Progress(total, 'label') as bar: ... bar.update()`; draws nothing unless enabled.

    enabled=None means "when the stream is a terminal"; callers pass False in --json mode.
    """

    def __init__(self, total, label='', enabled=None, stream=None, width=30):
        self.stream = sys.stderr if stream is None else stream
        if enabled is None:
            enabled = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.enabled = enabled
        self.total = max(int(total), 0)
        self.label = label
        self.width = width
        self.done = 0
        self.start = time.monotonic()
        self._drawn = False

    def __enter__(self):
        self._draw()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def update(self, n=1, note=''):
        """Count n more items done; note (e.g. the current file) is shown after the bar."""
        self.done = min(self.done + n, self.total) if self.total else self.done + n
        self._draw(note)

    def line(self):
        """The bar as text: label [####....] done/total rate/s ETA m:ss."""
        elapsed = time.monotonic() - self.start
        frac = self.done / self.total if self.total else 1.0
        filled = int(round(frac * self.width))
        rate = self.done / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else float('nan')
        eta = _clock(left) if left == left else '?'
        bar = '#' * filled + '.' * (self.width - filled)
        label = f'{self.label} ' if self.label else ''
        return f'{label}[{bar}] {self.done}/{self.total} {rate:.1f}/s left {eta}'

    def _draw(self, note=''):
        if not self.enabled:
            return
        text = self.line() + (f' {note}' if note else '')
        self.stream.write('\r' + text[:200] + '\x1b[K')
        self.stream.flush()
        self._drawn = True

    def clear(self):
        """Erase the bar so that a normal line can be written to the stream."""
        if self.enabled and self._drawn:
            self.stream.write('\r\x1b[K')
            self.stream.flush()

    def write(self, text):
        """Print a line (e.g. an error) to the stream without tearing the bar."""
        self.clear()
        self.stream.write(text.rstrip('\n') + '\n')
        self.stream.flush()
        self._draw()

    def close(self):
        """Erase the bar (the caller prints the summary)."""
        self.clear()
        self._drawn = False
