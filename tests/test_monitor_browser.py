"""The monitor page in a real headless Chromium, watching a real team over Zenoh; screenshots for docs/."""

from __future__ import annotations

import asyncio
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from bite.bus import BusConfig, free_port
from bite.monitor import serve_monitor, tap_events
from bite.spec import load_team
from bite.team.runner import run_team, team_config

from conftest import FORMATION, ROOT

pytestmark = pytest.mark.slow
CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")
if not (CHROMIUM and CHROMEDRIVER):
    pytest.skip(
        "needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver)",
        allow_module_level=True,
    )
webdriver = pytest.importorskip("selenium.webdriver", reason="needs selenium (pip install -e '.[test]')")
from selenium.common.exceptions import StaleElementReferenceException  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

# the screenshots go to a scratch folder; BITE_SCREENSHOTS=docs/monitor refreshes the docs' ones
SHOTS = Path(os.environ.get("BITE_SCREENSHOTS") or tempfile.mkdtemp(prefix="bite-shots-"))
if not SHOTS.is_absolute():
    SHOTS = ROOT / SHOTS
GUARD = 90.0  # hang guard for the whole run, not a performance bound
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1440,2200",
]


@pytest.fixture
def browser() -> Iterator[Any]:
    """Headless Chromium through Debian's chromedriver, with a new empty profile."""
    with tempfile.TemporaryDirectory(prefix="bite-chromium-") as profile:
        opts = webdriver.ChromeOptions()
        opts.binary_location = CHROMIUM
        for flag in [*FLAGS, f"--user-data-dir={profile}"]:
            opts.add_argument(flag)
        driver = webdriver.Chrome(options=opts, service=Service(CHROMEDRIVER))
        try:
            yield driver
        finally:
            driver.quit()


def until(driver: Any, check: Callable[[Any], Any], within: float = 30.0) -> Any:
    """Wait (bounded) until ``check(driver)`` is truthy; return its value."""
    wait = WebDriverWait(driver, within, poll_frequency=0.05, ignored_exceptions=(StaleElementReferenceException,))
    return wait.until(check)


ROWS = """return Array.from(document.querySelectorAll('#robots tbody tr')).map((tr) => [tr.dataset.robot,
  Object.fromEntries(Array.from(tr.querySelectorAll('td[class]')).map((td) => [td.className.split(' ')[0],
  td.textContent]))]);"""


ON_GRAPH = """const q = (sel, attr) => Array.from(document.querySelectorAll(sel)).map((e) => e.getAttribute(attr));
return {badges: q('#graph .badge', 'data-robot'), current: q('#graph .behavior.current', 'data-behavior'),
        active: q('#graph .behavior.active', 'data-behavior')};"""


def rows(driver: Any) -> dict[str, dict[str, str]]:
    """The robots table as {robot: {column class: text}}, read in one script (the page redraws it)."""
    return dict(driver.execute_script(ROWS))


def moving_stacks(driver: Any) -> dict[str, str] | None:
    """Every robot's stack once all three walk (triangle or column) and a is 1.5 m down the course."""
    table = rows(driver)
    stacks = {r: c.get("stack", "") for r, c in table.items()}
    x = table.get("a", {}).get("pose", "").split(",")[0]
    if len(stacks) == 3 and all("walk" in s for s in stacks.values()) and x and float(x) > 1500:
        return stacks
    return None


async def test_the_page_shows_robots_stacks_and_agreed_decisions(browser: Any) -> None:
    """A live team: the page lists a, b, c with their stacks on the graph, then seven agreed decisions."""
    team = load_team(FORMATION, "vote")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    url: asyncio.Future[str] = asyncio.get_running_loop().create_future()
    SHOTS.mkdir(parents=True, exist_ok=True)
    async with asyncio.timeout(GUARD), asyncio.TaskGroup() as tg:
        events = tap_events(team.spec.mission, BusConfig(connect=(endpoint,)))
        monitor = tg.create_task(serve_monitor(team, events, "127.0.0.1", 0, url.set_result))
        await asyncio.to_thread(browser.get, await url)
        await asyncio.to_thread(until, browser, lambda d: d.find_elements(By.CSS_SELECTOR, "#graph svg"))
        run = tg.create_task(
            run_team(team, team_config(team, speed=4.0, driver={"kind": "kinematic"}), listen=(endpoint,))
        )

        stacks = await asyncio.to_thread(until, browser, moving_stacks)
        on_graph = await asyncio.to_thread(browser.execute_script, ON_GRAPH)
        await asyncio.to_thread(browser.save_screenshot, str(SHOTS / "monitor-running.png"))
        assert set(on_graph["badges"]) == {"a", "b", "c"}  # one badge per robot on its current behavior
        assert set(on_graph["current"]) <= {"lead_t", "follow_left", "follow_right", "lead_c", "follow_1", "follow_2"}
        assert on_graph["current"] and {"triangle", "column"} & set(on_graph["active"])
        assert all(s.startswith(("triangle", "column")) for s in stacks.values()), stacks

        report = await run
        assert report.ok, [r.error for r in report.reports]

        def finished(d: Any) -> list[Any] | None:
            cards = d.find_elements(By.CSS_SELECTOR, ".decision.finished")
            return cards if len(cards) == 7 and rows(d)["a"].get("status") == "done" else None

        cards = await asyncio.to_thread(until, browser, finished)
        texts = await asyncio.to_thread(lambda: [c.text for c in cards])
        vote = await asyncio.to_thread(
            browser.find_element, By.CSS_SELECTOR, ".decision[data-instance='get_ready~decide~1']"
        )
        await asyncio.to_thread(lambda: vote.find_element(By.CSS_SELECTOR, "summary").click())
        await asyncio.to_thread(
            until, browser, lambda _: vote.find_element(By.CSS_SELECTOR, "table.messages").is_displayed()
        )
        vote_text = await asyncio.to_thread(lambda: vote.text)
        await asyncio.to_thread(browser.execute_script, "arguments[0].scrollIntoView()", vote)
        await asyncio.to_thread(vote.screenshot, str(SHOTS / "monitor-decision.png"))
        await asyncio.to_thread(browser.execute_script, "window.scrollTo(0, 0)")
        await asyncio.to_thread(browser.save_screenshot, str(SHOTS / "monitor-finished.png"))
        world = await asyncio.to_thread(browser.find_element, By.ID, "world-panel")
        await asyncio.to_thread(world.screenshot, str(SHOTS / "monitor-world.png"))
        timeline = await asyncio.to_thread(lambda: browser.find_element(By.ID, "timeline").text)
        monitor.cancel()
    assert all("agreed" in t and "disagreed" not in t for t in texts), texts
    assert "S1" in vote_text and "team {a, b, c}" in vote_text
    assert "s1.call" in vote_text and "s1.ballot" in vote_text  # the messages exchanged, with their senders
    assert "triangle > walk_t" in timeline and "decision" in timeline and "joined" in timeline
    for shot in ("monitor-running.png", "monitor-finished.png", "monitor-world.png", "monitor-decision.png"):
        assert (SHOTS / shot).stat().st_size > 10_000
