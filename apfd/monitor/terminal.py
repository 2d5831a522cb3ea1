"""The terminal view: a rich table redrawn in place (works over SSH), or one plain line a
second when the output is not a terminal (a log file, a test)."""

from __future__ import annotations

from typing import TextIO

from apfd.monitor.picture import Picture


def _f(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def plain_line(pic: Picture, min_separation_m: float | None) -> str:
    head = f"vehicles {len(pic.vehicles)}"
    if pic.closest is not None:
        c = pic.closest
        head += f"  closest {c.a}-{c.b} {c.horizontal_m:.1f} m" + ("  ALARM" if c.alarm else "")
    ages = " ".join(f"{v.id}:{v.age_s:.1f}s{'(stale)' if v.stale else ''}" for v in pic.vehicles)
    return f"{head}  min seen {_f(min_separation_m)} m  ages {ages}"


def renderable(pic: Picture, min_separation_m: float | None, source: str):
    """A rich renderable of the picture (imported lazily: rich is the ``monitor`` extra)."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    if not pic.vehicles:
        status = Text(" waiting for beacons ", style="black on grey70")
    elif pic.alarm:
        c = pic.closest
        status = Text(f" ALARM {c.a}-{c.b} {c.horizontal_m:.1f} m < {pic.separation_m:g} m ", style="bold white on red")
    elif pic.closest is not None:
        status = Text(f" closest {pic.closest.a}-{pic.closest.b} {pic.closest.horizontal_m:.1f} m ",
                      style="black on green3")
    else:
        status = Text(" one vehicle ", style="black on green3")
    title = Text.assemble(("apfd monitor ", "bold"), status,
                          f"  {source}  closest seen {_f(min_separation_m)} m")
    vt = Table(title="vehicles", title_justify="left", expand=False)
    for col in ("id", "state flags", "age s", "north m", "east m", "alt m", "speed m/s", "gps err m"):
        vt.add_column(col, justify="left" if col == "state flags" else "right")
    for v in pic.vehicles:
        vt.add_row(str(v.id), " ".join(v.flags), _f(v.age_s), _f(v.north_m), _f(v.east_m), _f(v.alt_m),
                   _f(v.speed_m_s), _f(v.gps_error_m), style="grey50" if v.stale else None)
    pt = Table(title="pairs (closest first)", title_justify="left")
    for col in ("pair", "horizontal m", "3-D m", "closing m/s"):
        pt.add_column(col, justify="right")
    for k, p in enumerate(pic.pairs):
        style = "bold white on red" if p.alarm else ("bold black on yellow" if k == 0 else None)
        pt.add_row(f"{p.a} - {p.b}", _f(p.horizontal_m), _f(p.distance_3d_m), _f(p.closing_m_s), style=style)
    return Group(title, vt, pt)


class TerminalView:
    RICH_PERIOD_S = 0.4  # redraws of the live table
    PLAIN_PERIOD_S = 1.0  # lines of the plain view

    def __init__(self, stream: TextIO, rich_view: bool, source: str) -> None:
        self.stream = stream
        self.source = source
        self.period_s = self.RICH_PERIOD_S if rich_view else self.PLAIN_PERIOD_S
        self._last_s = -float("inf")
        self._live = None
        if rich_view:
            from rich.console import Console
            from rich.live import Live

            self._live = Live(console=Console(file=stream), auto_refresh=False, screen=False)
            self._live.start()

    def show(self, now_s: float, pic: Picture, min_separation_m: float | None) -> None:
        if now_s - self._last_s < self.period_s:
            return
        self._last_s = now_s
        if self._live is not None:
            self._live.update(renderable(pic, min_separation_m, self.source), refresh=True)
        else:
            print(plain_line(pic, min_separation_m), file=self.stream, flush=True)

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
