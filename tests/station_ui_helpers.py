"""Helpers for the station UI tests: an app on the fake rig, and waiting without timed asserts."""

from __future__ import annotations


from station.app import make_app
from station.engine import Engine
from tests.test_engine_fakes import FakeModel, FakeRig

SIZE = (160, 48)


def fake_engine(tmp_path, *, model=True, step_delay=0.0, seed=1, **rig_kwargs) -> Engine:
    """An engine on the deterministic fake rig, logging under ``tmp_path / 'logs'``."""
    rig = FakeRig(step_delay=step_delay, **rig_kwargs)
    return Engine.create(tmp_path / "logs", rig, cloth="gray_towel", operator="test",
                         model=FakeModel() if model else None, seed=seed)


def station(engine, **kwargs):
    """The station app on this engine; the status poll is fast so tests don't wait long."""
    kwargs.setdefault("status_interval_s", 0.2)
    kwargs.setdefault("plot_hz", 4.0)
    return make_app({}, engine=engine, log_folder=str(engine.log.path), **kwargs)


async def until(pilot, condition, what: str = "condition", limit: int = 2000) -> None:
    """Let the app run until ``condition()`` holds (a step budget, not a timed assertion)."""
    for _ in range(limit):
        if condition():
            return
        await pilot.pause(0.01)
    raise AssertionError(f"never happened: {what}")


async def keyboard_ready(pilot, app) -> None:
    """Wait until the keyboard is in the Collect tab (where the station starts)."""
    pane = app.collect_pane
    await until(pilot, lambda: app.focused is not None and pane in app.focused.ancestors,
                "collect pane focused")


async def show_tab(pilot, app, key: str) -> None:
    """Press F1/F2/F3 and wait until the keyboard is in that tab's pane (as an operator would)."""
    pane = {"f1": app.collect_pane, "f2": app.trials_pane, "f3": app.results_pane}[key]
    await pilot.press(key)
    await until(pilot, lambda: app.focused is not None and
                (app.focused is pane or pane in app.focused.ancestors), f"{key} pane focused")


async def screen_shown(pilot, app, name: str):
    """Wait until the screen of this class name is on top; return it."""
    await until(pilot, lambda: type(app.screen).__name__ == name, f"{name} shown")
    await pilot.pause()
    return app.screen


async def robot_idle(pilot, app) -> None:
    await until(pilot, lambda: not app.robot_busy, "robot worker finished")
    await pilot.pause()


def records(engine, kind: str) -> list[dict]:
    return [r for r in engine.log.records if r["type"] == kind]


async def start_experiment(pilot, app, trials_per_method: int = 2, k2: bool = False,
                           methods=None) -> None:
    """Open the setup dialog on the Trials tab and start (all methods unless ``methods``)."""
    await show_tab(pilot, app, "f2")
    await pilot.press("ctrl+n")
    dialog = await screen_shown(pilot, app, "ExperimentSetupScreen")
    dialog.query_one("#setup-trials").value = str(trials_per_method)
    if k2:
        dialog.query_one("#k2").value = True
    if methods is not None:
        chooser = dialog.query_one("#setup-methods")
        chooser.deselect_all()
        for m in methods:
            chooser.select(m)
    await pilot.press("ctrl+s")
    await until(pilot, lambda: app.engine.experiments.current is not None, "experiment started")
    # the dialog gives the keyboard back to the Trials tab before the next key
    await until(pilot, lambda: len(app.screen_stack) == 1 and app.focused is app.trials_pane,
                "trials pane focused again")


async def run_trial(pilot, app) -> None:
    """Confirm the cloth (Enter) and wait until the trial's attempts are done."""
    await pilot.press("enter")
    await until(pilot, lambda: app.robot_busy or app.engine.experiments.current_trial is not None, "trial began")
    await robot_idle(pilot, app)


def screen_text(app) -> str:
    """The text of ``app.export_screenshot()`` (the SVG's text runs, unescaped, joined)."""
    import html
    import re

    svg = app.export_screenshot()
    runs = re.findall(r"<text[^>]*>(.*?)</text>", svg, flags=re.S)
    return html.unescape("".join(runs)).replace("\xa0", " ")


def all_rendered_text(app) -> str:
    """Every piece of text the UI holds: each widget's render, every table cell, the screenshot."""
    from textual.widgets import DataTable

    parts = [screen_text(app)]
    for screen in app.screen_stack:
        for widget in screen.walk_children(with_self=True):
            if isinstance(widget, DataTable):
                for row_key in widget.rows:
                    parts.extend(str(c) for c in widget.get_row(row_key))
                parts.extend(str(col.label) for col in widget.columns.values())
                continue
            try:
                parts.append(str(widget.render()))
            except Exception:
                pass
            for attr in ("content", "renderable", "label"):
                value = getattr(widget, attr, None)
                if value is not None and not callable(value):
                    parts.append(str(value))
    return "\n".join(parts)
