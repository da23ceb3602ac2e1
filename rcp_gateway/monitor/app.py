"""The monitor in the terminal: a textual app over a feed (rcp_gateway/monitor/feed.py).

Needs the optional extra `monitor` (textual); nothing else imports this module, and the
command says in one line how to get it (or to use --plain) when it is missing. The app only
reads: every refresh it takes `feed.view()` (a MonitorView) and writes it into its widgets.
"""
from __future__ import annotations

from collections import deque

from rich.table import Table
from rich.text import Text
from textual.app import App, ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import DataTable, Footer, Header, Sparkline, Static

from rcp_gateway.monitor.feed import Feed
from rcp_gateway.monitor.state import MonitorView
from rcp_gateway.monitor.text import DEG, frame_rows, gateway_lines, vehicle_lines, wheel_rows

TREND_POINTS = 120          # refreshes of yaw-rate history in the sparklines


def _pairs(title: str, lines: list[tuple[str, str]], alarm=lambda k, v: False) -> Table:
    t = Table(title=title, show_header=False, expand=True, box=None, title_justify="left")
    t.add_column(style="bold")
    t.add_column()
    for k, v in lines:
        t.add_row(k, Text(v, style="bold red" if alarm(k, v) else ("dim" if "absent" in v or "stale" in v or "invalid" in v else "")))
    return t


def _gateway_alarm(key: str, value: str) -> bool:
    return (key == "faults" and value != "none") or (key == "ESC" and value.startswith("INTERVENING"))


class MonitorApp(App):
    """rcp-gateway monitor: the bus as the gateway and the HCU see it."""

    TITLE = "rcp-gateway monitor"
    CSS = """
    #top { height: 16; }
    #vehicle, #gateway, #wheels { width: 1fr; height: 16; padding: 0 1; }
    #trend-title { height: 1; }
    Sparkline { height: 3; margin: 0 1; }
    #tables { height: 1fr; }
    DataTable { width: 1fr; }
    """
    BINDINGS = [("q", "quit", "Quit"), ("p", "pause", "Pause")]

    def __init__(self, feed: Feed, source: str = "", refresh_hz: float = 5.0):
        super().__init__()
        self.feed = feed
        self.source = source
        self.refresh_s = 1.0 / refresh_hz
        self.paused = False
        self.exit_after: float | None = None     # s of wall time (`monitor --duration`)
        self.last_view: MonitorView | None = None
        self._yaw = deque(maxlen=TREND_POINTS)
        self._ref = deque(maxlen=TREND_POINTS)
        self._frame_keys: set[str] = set()
        self._signal_keys: set[str] = set()

    def compose(self) -> ComposeResult:
        yield Header()
        with Horizontal(id="top"):
            yield Static(id="vehicle")
            yield Static(id="gateway")
            yield Static(id="wheels")
        yield Static("yaw rate: no IMU frame yet", id="trend-title")
        yield Sparkline([], id="yaw")
        yield Sparkline([], id="ref")
        with Horizontal(id="tables"):
            yield DataTable(id="frames", zebra_stripes=True)
            yield DataTable(id="signals", zebra_stripes=True)
        yield Footer()

    def on_mount(self) -> None:
        self.sub_title = self.source
        frames = self.query_one("#frames", DataTable)
        for col in ("id", "frame", "count", "rate Hz", "DBC Hz", "age", "state", "rejected"):
            frames.add_column(col, key=col)
        signals = self.query_one("#signals", DataTable)
        for col in ("signal", "value (SI)", "state"):
            signals.add_column(col, key=col)
        if self.feed.done.is_set() or self.feed._thread is None:
            self.feed.start()
        self.set_interval(self.refresh_s, self.refresh_view)
        if self.exit_after is not None:
            self.set_timer(self.exit_after, self.exit)
        self.refresh_view()

    def action_pause(self) -> None:
        self.paused = not self.paused
        self.sub_title = self.source + (" (paused)" if self.paused else "")

    def refresh_view(self) -> None:
        if self.paused:
            return
        view = self.feed.view()
        self.last_view = view
        self.query_one("#vehicle", Static).update(_pairs("vehicle", vehicle_lines(view)), layout=False)
        gw = gateway_lines(view)
        if self.feed.error:
            gw.append(("feed", self.feed.error))
        elif self.feed.done.is_set():
            gw.append(("feed", "ended"))
        self.query_one("#gateway", Static).update(_pairs("gateway (0x3A0, 0x3B0, 0x3B1)", gw, _gateway_alarm), layout=False)
        wheels = Table(title="wheels", expand=True, box=None, title_justify="left")
        for col in ("", "target bar", "measured bar", "motor tgt N m", "motor N m"):
            wheels.add_column(col, justify="right")
        for row in wheel_rows(view):
            wheels.add_row(*row)
        self.query_one("#wheels", Static).update(wheels, layout=False)
        if view.yaw_rate.value is not None:
            # a sparkline scales to its own range: the yaw rate, and its error against the
            # reference (0 when the wire carries no reference), each with its range in the title
            self._yaw.append(view.yaw_rate.value * DEG)
            if view.yaw_rate_ref.value is not None:
                self._ref.append((view.yaw_rate.value - view.yaw_rate_ref.value) * DEG)
            self.query_one("#yaw", Sparkline).data = list(self._yaw)
            self.query_one("#ref", Sparkline).data = list(self._ref)
            self.query_one("#trend-title", Static).update(
                f"yaw rate {min(self._yaw):+.1f}..{max(self._yaw):+.1f} deg/s (upper); yaw rate - reference "
                + (f"{min(self._ref):+.1f}..{max(self._ref):+.1f} deg/s (lower)" if self._ref else
                   "(no reference on the wire)") + f"; last {len(self._yaw)} refreshes", layout=False)
        self._fill(self.query_one("#frames", DataTable), self._frame_keys,
                   [(r[0] + r[1], r) for r in frame_rows(view)],
                   ("id", "frame", "count", "rate Hz", "DBC Hz", "age", "state", "rejected"))
        self._fill(self.query_one("#signals", DataTable), self._signal_keys,
                   [(f"{f}.{s}", (f"{f}.{s}", f"{v:.4g}" if isinstance(v, float) else str(v), st))
                    for f, s, v, st in view.signals],
                   ("signal", "value (SI)", "state"))

    @staticmethod
    def _fill(table: DataTable, keys: set[str], rows, columns) -> None:
        """Rows updated in place (a cleared table would lose the scroll position)."""
        for key, row in rows:
            if key not in keys:
                keys.add(key)
                table.add_row(*row, key=key)
            else:
                old = table.get_row(key)
                for col, value, was in zip(columns, row, old):
                    if value != was:      # (each update redraws the table)
                        table.update_cell(key, col, value)
