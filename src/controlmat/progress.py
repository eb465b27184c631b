"""The progress bar of captures and generations, and warnings printed above it."""

from __future__ import annotations

import sys
import warnings


class ProgressBar:
    """A one-line progress bar over model calls (scales x steps x patch batches) with an ETA,
    redrawn at most twice a second; nothing when ``quiet``."""

    def __init__(self, total: int, desc: str, quiet: bool = False):
        from tqdm import tqdm

        self.bar = None if quiet else tqdm(total=total, desc=desc, unit="batch", leave=False, mininterval=0.5,
                                           dynamic_ncols=True)

    def __call__(self, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """warnings.showwarning for the command line: one ``warning: ...`` line on stderr, printed
    above any progress bar (tqdm.write) rather than into it."""
    text = f"warning: {message}"
    tqdm = sys.modules.get("tqdm")
    if tqdm is not None:
        tqdm.tqdm.write(text, file=sys.stderr)
    else:
        print(text, file=sys.stderr)


def install_warnings() -> None:
    """Show every warning once per place, as show_warning prints it."""
    warnings.simplefilter("default")
    warnings.showwarning = show_warning
