"""What the browser tests do to a dashboard page and read from it (imported by tests/browser):
wait for a run to be drawn, run to the end, read a chart's traces and the 3-D scene's tree, use
the File menu and a slider as a user does; run axe-core on it."""

from __future__ import annotations

from typing import Any

from conftest_web import ROOT
from needs import missing

AXE = ROOT / "tests" / "a11y" / "node_modules" / "axe-core" / "axe.min.js"


def gen(page: Any) -> int:
    return int(page.evaluate("window.csf.gen"))


def wait_drawn(page: Any, rows: int | str = 0) -> None:
    """Until the charts (not just the page's data) show the current run up to ``rows`` steps."""
    page.wait_for_function(
        f"window.csf.drawn.gen === window.csf.gen && window.csf.drawn.rows >= {rows}", timeout=20_000
    )


def wait_new_run(page: Any, before: int, rows: int = 0) -> None:
    page.wait_for_function(f"window.csf.gen > {before}", timeout=15_000)
    wait_drawn(page, rows)


def run_to_end(page: Any) -> None:
    page.click("#to-end")
    wait_drawn(page, "window.csf.run.steps")


def traces(page: Any, div: str = "chart-a") -> dict[str, list[float | None]]:
    """The line traces a chart draws (not the sparse marker, band or ghost traces, nor the baseline
    detectors' lanes: :func:`baseline_traces`)."""
    data: dict[str, list[float | None]] = page.evaluate(
        f"""Object.fromEntries(document.getElementById('{div}').data
            .filter(t => t.legendgroup !== 'baselines' && !/^markers$| p10$| 10–90 %$|^ghost /.test(t.name))
            .map(t => [t.name, Array.from(t.y)]))"""
    )
    return data


def baseline_traces(page: Any, div: str = "chart-a") -> dict[str, dict[str, Any]]:
    """The baseline detectors' lanes a chart draws (legend group "baselines"): name → x, y, line, visible."""
    data: dict[str, dict[str, Any]] = page.evaluate(
        f"""Object.fromEntries(document.getElementById('{div}').data.filter(t => t.legendgroup === 'baselines')
            .map(t => [t.name, {{x: Array.from(t.x), y: Array.from(t.y), line: t.line, visible: t.visible}}]))"""
    )
    return data


def menu(page: Any, item: str) -> None:
    """Click an item of the File menu."""
    page.click("#file-menu summary")
    page.click(item)


def click_slider(page: Any, name: str, fraction: float) -> None:
    """Move a slider the way a user does: click on its track at ``fraction`` of its width."""
    slider = page.locator(f'.param[data-param="{name}"] input[type=range]')
    slider.scroll_into_view_if_needed()
    box = slider.bounding_box()
    assert box is not None, f"slider {name} not visible"
    page.mouse.click(box["x"] + fraction * box["width"], box["y"] + box["height"] / 2)


def scene_tree(page: Any) -> dict[str, Any]:
    """viser's scene tree as the page holds it (its own test hook), with props and poses."""
    f = next(fr for fr in page.frames if "/viser/" in fr.url)
    tree: dict[str, Any] = f.evaluate("""() => {
        const st = window.__viserSceneTree ? window.__viserSceneTree.getState() : {};
        const pose = window.__viserMutable ? window.__viserMutable.nodePoseData : {};
        const out = {};
        for (const [name, n] of Object.entries(st)) {
            if (!n || !n.message) continue;
            const p = n.message.props || {};
            out[name] = {type: n.message.type, visible: n.visibility !== false,
                         points: p.points ? Array.from(p.points) : null,
                         position: pose[name] ? pose[name].position : null};
        }
        return out;
    }""")
    return tree


def need_axe() -> None:
    """Skip (or, under CSFILTER_STRICT, fail) where axe-core is not installed."""
    if not AXE.exists():
        missing(f"axe-core is not installed ({AXE}); run: npm ci --prefix tests/a11y")


def axe(page: Any) -> dict[str, Any]:
    """axe-core's verdict on the page as it is: how many rules passed, and each violation (its id,
    impact, help and first three nodes). The 3-D scene is viser's own page in an iframe (not this
    project's markup): excluded."""
    page.add_script_tag(content=AXE.read_text())
    result: dict[str, Any] = page.evaluate("""async () => {
        const r = await axe.run({exclude: [['#scene']]}, {resultTypes: ['violations']});
        return {passes: r.passes.length, violations: r.violations.map(v => ({id: v.id, impact: v.impact, help: v.help,
                nodes: v.nodes.slice(0, 3).map(n => n.target.join(' '))}))};
    }""")
    return result
