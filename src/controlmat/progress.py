"""The progress bar of captures and generations, and warnings printed above it."""

from __future__ import annotations

import sys
import warnings


class ProgressBar:
    """A one-line progress bar over model calls (scales x steps x patch batches) with an ETA,
    redrawn at most twice a second; nothing when ``quiet``. The pipeline names where it is
    (:meth:`describe`: the scale and the step, or the decoding) in front of the bar."""

    def __init__(self, total: int, desc: str, quiet: bool = False):
        from tqdm import tqdm

        self.desc = desc
        self.bar = None if quiet else tqdm(total=total, desc=desc, unit="batch", leave=False, mininterval=0.5,
                                           dynamic_ncols=True)

    def __call__(self, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def describe(self, where: str) -> None:
        """Show ``where`` after the bar's name, on the next redraw (none of its own)."""
        if self.bar is not None:
            self.bar.set_description_str(f"{self.desc} {where}", refresh=False)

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


def stepping(denoise, progress, label: str, steps: int):
    """``denoise`` (one call per sampler step) that tells ``progress`` the step it is at, as
    ``label step i/steps``, where the progress can be told (:meth:`ProgressBar.describe`)."""
    describe = getattr(progress, "describe", None)
    if describe is None:
        return denoise
    count = 0

    def run(*args, **kwargs):
        nonlocal count
        count += 1
        describe(f"{label} step {min(count, steps)}/{steps}")
        return denoise(*args, **kwargs)

    return run
