"""The bake's progress on stderr: a per-object, per-slab bar and the closing summary table."""

from __future__ import annotations

from typing import TextIO

__all__ = ["NOTE_EACH_SHARED", "ProgressBar", "summary"]

NOTE_EACH_SHARED = 64
"""Scenes of at most this many objects get a line per shared object (note and table row)."""


class ProgressBar:
    """Per-object / per-slab text bar on a stream: \\r updates on a TTY, plain lines otherwise."""

    WIDTH = 24

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.label = ""

    def start(self, label: str) -> None:
        self.label = label

    def __call__(self, slab_name: str, done: int, total: int) -> None:
        fill = round(self.WIDTH * done / max(total, 1))
        bar = "#" * fill + "." * (self.WIDTH - fill)
        line = f"bake {self.label} slab {slab_name:>2} [{bar}] {done}/{total}"
        if self.tty:
            self.stream.write("\r" + line + ("\n" if done >= total else ""))
            self.stream.flush()
        elif done >= total:
            self.stream.write(line + "\n")

    def note(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()


def summary(rows: list[tuple[str, int, int, float, str | None]]) -> str:
    """Table of (object, rays, raw bytes, bake seconds, baked-with); totals count each bake once."""
    head = f"{'object':<20} {'rays':>12} {'raw bytes':>14} {'bake s':>8}"
    lines = [head, "-" * len(head)]
    many = len(rows) > NOTE_EACH_SHARED
    for name, rays, nbytes, secs, shared in rows:
        if shared is not None and many:
            continue
        when = f"{secs:>8.2f}" if shared is None else f"  shares {shared}"
        lines.append(f"{name:<20} {rays:>12,} {nbytes:>14,} {when}")
    unique = [r for r in rows if r[4] is None]
    if many and len(unique) < len(rows):
        lines.append(f"(and {len(rows) - len(unique):,} objects sharing these bakes)")
    lines.append("-" * len(head))
    lines.append(
        f"{'total (baked once)':<20} {sum(r[1] for r in unique):>12,} "
        f"{sum(r[2] for r in unique):>14,} {sum(r[3] for r in unique):>8.2f}"
    )
    return "\n".join(lines)
