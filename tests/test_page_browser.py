"""The control room in a real Chromium (Debian's, through Playwright) on a real ``plugwatch
serve --demo`` process: sign-in, the overview, a seizure turning tile and banner abnormal,
acknowledge and shelve from the alarm summary, the feeder trends, CSV export, scopes and CSRF.

The tests share one served plant and run in file order (the seizure feeds the alarm tests)."""

from __future__ import annotations

import csv
import io
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlparse

import httpx
import pytest
from playwright.sync_api import Browser, BrowserContext, Page, sync_playwright

from page_fixtures import LiveFeed, add_feeders, create_key, history, iso, launch, post, sign_in
from served import Served, served

ROOT = Path(__file__).resolve().parents[1]
SEIZED_RULE = "seizure_torque_high_high"
ALERT_S = 3.0
"""The seizure must show on the page within this of its commit [s] (issue 10)"""
VIEWPORT = {"width": 1600, "height": 1000}


@dataclass(frozen=True)
class Plant:
    site: Served
    operate_key: str
    read_key: str
    feeder_ids: list[int]
    seized: int
    """The feeder the seizure test seizes"""
    feed: LiveFeed


@pytest.fixture(scope="module")
def plant(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Plant]:
    folder = tmp_path_factory.mktemp("page")
    with served(f"sqlite:///{folder / 'page.db'}", folder) as site:
        ids = [1, *add_feeders(site, 19)]
        history(site, ids, seconds=1800, step_s=5.0)
        history(site, ids[:1], seconds=7200, step_s=1.0)  # more than a chart's width
        with LiveFeed(site, ids) as feed:
            yield Plant(site, create_key(site, "operate"), create_key(site, "read"), ids, ids[2],
                        feed)


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as playwright:
        launched = launch(playwright)
        yield launched
        launched.close()


@pytest.fixture
def context(browser: Browser) -> Iterator[BrowserContext]:
    made = browser.new_context(viewport=VIEWPORT, accept_downloads=True)  # type: ignore[arg-type]
    yield made
    made.close()


@pytest.fixture
def page(context: BrowserContext) -> Page:
    return context.new_page()


def test_a_bad_key_is_refused_and_a_good_one_signs_in(page: Page, plant: Plant) -> None:
    page.goto(f"{plant.site.base}/alarms")
    page.wait_for_url("**/signin?next=%2Falarms")
    page.fill("#api-key", "pw_notakey_" + "x" * 40)
    page.click("#signin-button")
    page.wait_for_selector("#signin-error:not([hidden])")
    assert "refused" in page.inner_text("#signin-error").lower()
    assert page.context.cookies() == []
    page.fill("#api-key", plant.operate_key)
    page.click("#signin-button")
    page.wait_for_url(f"{plant.site.base}/alarms")
    (cookie,) = page.context.cookies()
    assert cookie["name"] == "plugwatch_session" and cookie["httpOnly"]
    assert cookie["sameSite"] == "Strict"
    assert "(operate)" in page.inner_text("header.top")


def test_the_overview_shows_every_feeder_grey(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.read_key)
    page.wait_for_selector("#tiles[data-loaded=true]")
    tiles = page.locator(".tile")
    assert tiles.count() == len(plant.feeder_ids) == 20
    assert "demo feeder" in tiles.first.inner_text()
    assert page.locator(f".tile[data-feeder-id='{plant.seized}'][data-state=normal]").count() == 1
    assert page.locator(f".tile[data-feeder-id='{plant.seized}'] .prio").count() == 0
    assert "N·m" in tiles.nth(2).inner_text()


def test_a_seizure_turns_tile_and_banner_abnormal_at_once(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.operate_key)
    page.wait_for_selector("#tiles[data-loaded=true]")
    page.wait_for_selector("#banner-live:has-text('● live')")
    plant.feed.seize(plant.seized)  # returns once the readings and the alarm are committed
    committed = time.monotonic()
    tile = f".tile[data-feeder-id='{plant.seized}'][data-priority=critical]"
    page.wait_for_selector(tile, timeout=ALERT_S * 1000)
    page.wait_for_selector("#banner-counts [data-priority=critical]:not(.zero)",
                           timeout=max(1.0, ALERT_S - (time.monotonic() - committed)) * 1000)
    assert page.inner_text(f"{tile} .prio") == "1"  # the number and the shape, not colour alone
    assert page.get_attribute("#banner-newest", "data-feeder-id") == str(plant.seized)
    assert (page.get_attribute("#banner-newest", "data-rule") or "").startswith("seizure_")


def active_row(page: Page, plant: Plant) -> str:
    return f"#active tr[data-feeder-id='{plant.seized}'][data-rule={SEIZED_RULE}]"


def test_acknowledge_with_a_comment_shows_in_the_journal(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.operate_key, "/alarms")
    row = active_row(page, plant)
    page.wait_for_selector(f"{row}[data-state=unacknowledged]")
    page.click(f"{row} button[data-act=ack]")
    page.fill("dialog textarea[name=comment]", "checked the screw: plug densifying")
    page.click("dialog button[value=ok]")
    page.wait_for_selector(f"{row}[data-state=acknowledged]")
    page.wait_for_selector("#journal tr[data-event=comment]:has-text('plug densifying')")
    assert page.locator(f"#journal tr[data-rule={SEIZED_RULE}][data-event=acknowledged]").count()


def test_shelve_moves_the_alarm_to_the_shelved_list(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.operate_key, "/alarms")
    row = active_row(page, plant)
    page.wait_for_selector(row)
    page.click(f"{row} button[data-act=shelve]")
    page.select_option("dialog select[name=duration]", "14400")
    page.fill("dialog textarea[name=reason]", "maintenance crew on it")
    page.click("dialog button[value=ok]")
    page.wait_for_selector(row, state="detached")
    shelved = f"#shelved tr[data-feeder-id='{plant.seized}'][data-rule={SEIZED_RULE}]"
    page.wait_for_selector(shelved)
    assert "maintenance crew on it" in page.inner_text(shelved)
    assert page.locator(f"{shelved} button[data-act=unshelve]").count() == 1


def test_the_journal_filters_and_exports_csv(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.read_key, "/alarms")
    page.wait_for_selector("body[data-journal-loaded]")
    page.select_option("#f-feeder", str(plant.seized))
    page.select_option("#journal-filters select[name=priority]", "critical")
    before = page.get_attribute("body", "data-journal-loaded")
    page.click("#journal-filters button[type=submit]")
    page.wait_for_function("(before) => document.body.dataset.journalLoaded !== before",
                           arg=before)
    assert page.locator("#journal tbody tr").count() == page.locator(
        f"#journal tr[data-rule={SEIZED_RULE}]").count()
    shown = page.locator("#journal tbody tr").count()
    with page.expect_download() as caught:
        page.click("#journal-csv")
    rows = list(csv.DictReader(io.StringIO(Path(caught.value.path()).read_text("utf-8"))))
    assert len(rows) == shown
    assert {(r["feeder_id"], r["priority"]) for r in rows} == {(str(plant.seized), "critical")}
    assert {"activated", "acknowledged", "comment", "shelved"} <= {r["event"] for r in rows}


def test_a_committed_reading_reaches_the_feeder_page_live(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.read_key, f"/feeders/{plant.feeder_ids[5]}")
    page.wait_for_selector("#banner-live:has-text('● live')")
    page.evaluate("""() => { window.__seen = [];
        new MutationObserver(() => {
            const el = document.querySelector("[data-fact=screw_torque_nm] .v");
            if (el) window.__seen.push(el.textContent);
        }).observe(document.getElementById("facts"), {childList: true, subtree: true}); }""")
    post(plant.site, [{"feeder_id": plant.feeder_ids[5], "time": iso(time.time()),
                       "channel": "screw_torque_nm", "value": 123.4}])
    page.wait_for_function("() => window.__seen.some((t) => t.startsWith('123.4'))")


def accent_pixels(page: Page, selector: str) -> int:
    """Pixels of the measured series' colour (#2c5d8a) drawn on the chart's canvas."""
    count: int = page.evaluate("""(selector) => {
        const canvas = document.querySelector(selector + " canvas");
        const data = canvas.getContext("2d").getImageData(0, 0, canvas.width, canvas.height).data;
        let n = 0;
        for (let i = 0; i < data.length; i += 4) {
          if (Math.abs(data[i] - 44) < 25 && Math.abs(data[i + 1] - 93) < 25 &&
              Math.abs(data[i + 2] - 138) < 25 && data[i + 3] > 200) n++;
        }
        return n;
    }""", selector)
    return count


def test_the_trend_draws_the_data(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.read_key, "/feeders/1")
    page.wait_for_selector("body[data-trend-loaded]")
    assert int(page.get_attribute("body", "data-trend-points") or 0) > 100
    assert accent_pixels(page, "#chart-torque") > 300
    assert accent_pixels(page, "#chart-reactor") > 300


def span_s(url: str) -> float:
    query = parse_qs(urlparse(url).query)
    start, end = (datetime.fromisoformat(query[k][0].replace("Z", "+00:00"))
                  for k in ("start", "end"))
    return (end - start).total_seconds()


def trend_request(page: Page, act: Any, shorter_than_s: float,
                  longer_than_s: float = 0.0) -> tuple[int, float]:
    """The ``points`` the page asked for and the ``bucket_s`` it got, for the trend call
    ``act()`` makes (the one whose window lies between the bounds: not a live refresh)."""
    with page.expect_response(lambda r: "/trend?" in r.url
                              and longer_than_s < span_s(r.url) < shorter_than_s) as caught:
        act()
    response = caught.value
    points = int(parse_qs(urlparse(response.url).query)["points"][0])
    return points, float(response.json()["bucket_s"])


def test_zooming_in_asks_for_finer_data(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.read_key, "/feeders/1")
    page.wait_for_selector("body[data-trend-loaded]")
    width = page.evaluate("document.querySelector('#chart-torque .u-over').clientWidth")
    points, wide_bucket_s = trend_request(
        page, lambda: page.click("#ranges button[data-s='86400']"), 86_500, 86_300)
    assert points == page.evaluate("document.querySelector('#chart-torque').clientWidth")
    box = page.locator("#chart-torque .u-over").bounding_box()
    assert box is not None and width > 0
    y = box["y"] + box["height"] / 2

    def drag() -> None:  # the last 1 % of the day: about 15 minutes
        page.mouse.move(box["x"] + box["width"] * 0.99, y)
        page.mouse.down()
        page.mouse.move(box["x"] + box["width"] * 0.995, y, steps=3)
        page.mouse.move(box["x"] + box["width"] - 1, y, steps=3)
        page.mouse.up()

    zoomed_points, fine_bucket_s = trend_request(page, drag, 3600)
    assert zoomed_points == points
    assert fine_bucket_s < wide_bucket_s
    assert wide_bucket_s > 0


def test_an_admin_recalibrates_over_a_window_chosen_on_the_trend(page: Page,
                                                                 plant: Plant) -> None:
    sign_in(page, plant.site, plant.site.admin_key, "/feeders/1")
    page.wait_for_selector("body[data-trend-loaded]")
    page.wait_for_selector("#calibration[data-k]")
    page.click("#pick-window")
    box = page.locator("#chart-torque .u-over").bounding_box()
    assert box is not None
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + box["width"] * 0.6, y)  # newer than the auto-calibration's
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.9, y, steps=4)
    page.mouse.up()
    with page.expect_response(lambda r: r.url.endswith("/v1/feeders/1/calibration")
                              and r.request.method == "POST") as caught:
        page.click("#recalibrate-button")
    assert caught.value.status == 201, caught.value.text()
    sent = caught.value.request.post_data_json
    assert sent is not None
    chosen = (datetime.fromisoformat(sent["end"].replace("Z", "+00:00"))
              - datetime.fromisoformat(sent["start"].replace("Z", "+00:00"))).total_seconds()
    assert 0.25 * 3600 < chosen < 0.35 * 3600  # 30 % of the 1 h trend
    page.wait_for_selector("#cal-window:has-text('Recalibrated')")
    page.wait_for_function("(k) => document.getElementById('calibration').dataset.k === k",
                           arg=str(caught.value.json()["k"]))


def test_an_operator_sees_no_recalibrate(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.operate_key, "/feeders/1")
    page.wait_for_selector("#calibration[data-k]")
    assert page.locator("#recalibrate").is_hidden()


def test_csv_export_downloads_what_the_trend_shows(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.read_key, "/feeders/1")
    page.wait_for_selector("body[data-trend-loaded]")
    with page.expect_download() as caught:
        page.click("#csv button")
    rows = list(csv.DictReader(io.StringIO(Path(caught.value.path()).read_text("utf-8"))))
    assert rows, "the export is empty"
    channels = {r["channel"] for r in rows}
    assert {"screw_torque_nm", "reactor_pressure_pa"} <= channels
    bucket_s = float(page.get_attribute("body", "data-trend-bucket-s") or "nan")
    when, value = ("start", "mean") if bucket_s > 0 else ("time", "value")  # as the trend shows
    assert all(r[when].endswith("Z") and float(r[value]) > 0 for r in rows)
    torque = [float(r[value]) for r in rows if r["channel"] == "screw_torque_nm"]
    assert 80 < sorted(torque)[len(torque) // 2] < 120  # the healthy plant's torque [N·m]


def test_a_read_key_sees_no_shelve_button_and_the_api_refuses(page: Page, plant: Plant) -> None:
    plant.feed.seize(plant.feeder_ids[3])
    sign_in(page, plant.site, plant.read_key, "/alarms")
    page.wait_for_selector(f"#active tr[data-feeder-id='{plant.feeder_ids[3]}']")
    assert page.locator("button[data-act]").count() == 0
    status = page.evaluate("""async ([feeder, rule]) => {
        const s = await (await fetch("/v1/session")).json();
        const r = await fetch(`/v1/alarms/${feeder}/${rule}/shelve`, {method: "POST",
          headers: {"Content-Type": "application/json", "X-CSRF-Token": s.csrf_token},
          body: JSON.stringify({reason: "try", duration_s: 60})});
        return r.status;
    }""", [plant.feeder_ids[3], SEIZED_RULE])
    assert status == 403


def test_a_state_change_without_the_csrf_token_is_refused(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.operate_key, "/alarms")
    answer = page.evaluate("""async ([feeder, rule]) => {
        const call = (headers) => fetch(`/v1/alarms/${feeder}/${rule}/comments`, {method: "POST",
          headers: {"Content-Type": "application/json", ...headers},
          body: JSON.stringify({text: "csrf probe"})});
        const refused = await call({});
        const s = await (await fetch("/v1/session")).json();
        const accepted = await call({"X-CSRF-Token": s.csrf_token});
        return [refused.status, await refused.text(), accepted.status];
    }""", [plant.feeder_ids[3], SEIZED_RULE])
    assert answer[0] == 403 and "x-csrf-token" in answer[1].lower()
    assert answer[2] == 201


def test_screenshots_of_a_seizure(browser: Browser, plant: Plant,
                                  tmp_path: Path) -> None:
    """The README's screenshots; written to docs/screenshots with PLUGWATCH_SCREENSHOTS=1."""
    folder = (ROOT / "docs" / "screenshots" if os.environ.get("PLUGWATCH_SCREENSHOTS") == "1"
              else tmp_path)
    folder.mkdir(parents=True, exist_ok=True)
    context = browser.new_context(viewport=VIEWPORT)  # type: ignore[arg-type]
    shot = context.new_page()
    plant.feed.seize(plant.feeder_ids[7], seconds=10.0)
    sign_in(shot, plant.site, plant.operate_key)
    shot.wait_for_selector(f".tile[data-feeder-id='{plant.feeder_ids[7]}'][data-state=abnormal]")
    shot.screenshot(path=str(folder / "overview.png"), animations="disabled")
    shot.goto(f"{plant.site.base}/alarms")
    shot.wait_for_selector("body[data-journal-loaded]")
    shot.screenshot(path=str(folder / "alarm-summary.png"), animations="disabled", full_page=True)
    shot.goto(f"{plant.site.base}/feeders/{plant.feeder_ids[7]}")
    shot.wait_for_selector("body[data-trend-loaded]")
    shot.click("#ranges button[data-s='600']")
    shot.wait_for_timeout(1000)
    box = shot.locator("#chart-torque .u-over").bounding_box()
    assert box is not None
    shot.mouse.move(box["x"] + box["width"] * 0.7, box["y"] + 20)  # zoom on the last 3 min
    shot.mouse.down()
    shot.mouse.move(box["x"] + box["width"] - 1, box["y"] + 20, steps=4)
    shot.mouse.up()
    shot.wait_for_timeout(1500)
    shot.mouse.move(box["x"] + box["width"] * 0.9, box["y"] + box["height"] * 0.5)
    shot.screenshot(path=str(folder / "feeder.png"), animations="disabled", full_page=True)
    context.close()
    names = ("overview.png", "alarm-summary.png", "feeder.png")
    sizes = [(folder / name).stat().st_size for name in names]
    assert min(sizes) > 20_000


def test_signing_out_ends_the_session(page: Page, plant: Plant) -> None:
    sign_in(page, plant.site, plant.read_key)
    page.click("#signout")
    page.wait_for_url("**/signin")
    assert httpx.get(f"{plant.site.base}/v1/session", timeout=5,
                     cookies={c["name"]: c["value"] for c in page.context.cookies()}
                     ).status_code == 401
