"""The web viewer in headless Chromium (Selenium + Debian chromium-driver), one browser session for the module:
the demo-sized generated map and a 2,000-place map of 14 robots. Element positions are read back from the browser
(no two places overlap, the graph fits the visible area, parallel edges are offset), and the controls are driven
as an operator would (robot selector, track, time range, search, the place panel's frame thumbnails, label
editing). Screenshots go to artifacts/ (gitignored)."""

from __future__ import annotations

import json
import shutil
import tempfile
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from api.http_transport import HttpServer
from api.query import MapQueries
from storage import open_map_store

from .conftest import TOKEN, Settings
from .mapgen import build_fleet_map

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "artifacts"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--window-size=1400,900"]

# every drawn place: its circle's centre and radius on the screen, and the canvas' box
GEOMETRY = """
const svg = document.getElementById('graph').getBoundingClientRect();
const out = [];
for (const g of document.querySelectorAll('#nodes .node')) {
  if (getComputedStyle(g).display === 'none') continue;
  const c = g.querySelector('circle.ring') || g.querySelector('circle.dot');
  const b = c.getBoundingClientRect();
  out.push([Number(g.dataset.id), b.x + b.width / 2, b.y + b.height / 2, b.width / 2]);
}
return {nodes: out, svg: [svg.x, svg.y, svg.width, svg.height]};
"""


def _binaries() -> tuple[str, str]:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not chromium or not driver:
        pytest.skip("headless Chromium not installed (Debian: apt-get install chromium chromium-driver)")
    return chromium, driver


@pytest.fixture(scope="module")
def server(ro_store):
    srv = HttpServer(MapQueries(ro_store, None, Settings()), Settings(port=0)).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    path = tmp_path_factory.mktemp("fleet") / "fleet.db"
    store = open_map_store(f"sqlite:///{path}")
    fm = build_fleet_map(store)
    srv = HttpServer(MapQueries(store, None, Settings()), Settings(port=0)).start()
    yield srv, fm
    srv.stop()
    store.close()


@pytest.fixture(scope="module")
def browser():
    chromium, driver_path = _binaries()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="semslam-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for flag in CHROMIUM_FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={profile}")
    drv = webdriver.Chrome(service=Service(driver_path), options=opts)
    drv.set_page_load_timeout(60)
    yield drv
    drv.quit()
    shutil.rmtree(profile, ignore_errors=True)


def _wait(drv, cond, timeout=30.0):
    """Wait until ``cond(drv)`` is truthy. The viewer re-renders panels as data arrives, so an element found a
    moment ago may be replaced: a stale (or not yet present) element means "not yet", not failure."""
    from selenium.common.exceptions import NoSuchElementException, StaleElementReferenceException
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(drv, timeout, ignored_exceptions=(NoSuchElementException, StaleElementReferenceException)
                         ).until(cond)


def _get(url: str):
    with urllib.request.urlopen(url, timeout=30) as r:
        return json.loads(r.read())


def _open(drv, url: str, n_places: int) -> None:
    drv.get(url)
    _wait(drv, lambda d: d.execute_script("return document.querySelectorAll('#nodes .node').length") == n_places,
          timeout=90)


def _check_layout(drv) -> dict:
    """No two drawn places overlap (centres at least the sum of the radii apart) and all lie inside the canvas,
    spread over most of it (fitted to the visible area)."""
    geo = drv.execute_script(GEOMETRY)
    nodes = np.array(geo["nodes"], float)
    x0, y0, w, h = geo["svg"]
    xy, r = nodes[:, 1:3], nodes[:, 3]
    assert (r > 0.4).all(), "a place is drawn too small to see"
    if len(xy) > 1:
        pairs = cKDTree(xy).query_pairs(2 * r.max() + 1, output_type="ndarray")
        gaps = np.hypot(*(xy[pairs[:, 0]] - xy[pairs[:, 1]]).T) - r[pairs[:, 0]] - r[pairs[:, 1]]
        assert len(gaps) == 0 or gaps.min() >= -0.5, f"overlapping places: {nodes[pairs[np.argmin(gaps)], 0]}"
    assert (xy[:, 0] - r >= x0 - 0.5).all() and (xy[:, 0] + r <= x0 + w + 0.5).all()
    assert (xy[:, 1] - r >= y0 - 0.5).all() and (xy[:, 1] + r <= y0 + h + 0.5).all()
    if len(xy) > 1:
        span = np.ptp(xy, axis=0)
        assert span[0] > 0.5 * w or span[1] > 0.5 * h, f"the graph fills only {span} of {w}x{h}"
    return geo


def _set_range(drv, a: int, b: int) -> None:
    drv.execute_script("""
      for (const [id, v] of [['t0', arguments[0]], ['t1', arguments[1]]]) {
        const e = document.getElementById(id); e.value = String(v); e.dispatchEvent(new Event('input'));
      }""", a, b)


def _visible_ids(drv) -> set[int]:
    return {int(x) for x in drv.execute_script(
        "return [...document.querySelectorAll('#nodes .node')].filter(g => getComputedStyle(g).display !== 'none')"
        ".map(g => g.dataset.id)")}


def _runs(seq):
    out = []
    for p in seq:
        if not out or out[-1] != p:
            out.append(p)
    return out


def test_demo_map(server, browser, gen):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    _open(browser, server.url + "/", len(gen.places))
    _check_layout(browser)
    edges = browser.find_elements(By.CSS_SELECTOR, "#edges path.edge")
    assert len(edges) == sum(len(v) for v in gen.edges.values())
    colours = {k: browser.execute_script(
        f"return getComputedStyle(document.querySelector('path.edge.{k}')).stroke") for k in gen.edges}
    assert len(set(colours.values())) == 3
    # the legend names every colour and shape drawn: the robot's colour, each edge kind, labelled places
    legend = browser.find_element(By.ID, "legend").text
    for needle in ("robot r1", "traversal", "revisit", "operator", "labelled place", "size: visits"):
        assert needle in legend
    swatch = browser.execute_script(
        "return getComputedStyle(document.querySelector('#legend .robot i')).backgroundColor")
    fill = browser.execute_script("return getComputedStyle(document.querySelector('#nodes circle.dot')).fill")
    assert swatch == fill
    assert f"{len(gen.places)} places" in browser.find_element(By.ID, "stats").text

    # hover: the place's thumbnail
    node = browser.find_element(By.CSS_SELECTOR, f'#nodes .node[data-id="{gen.places[2]}"] circle')
    ActionChains(browser).move_to_element(node).perform()
    _wait(browser, lambda d: d.find_element(By.ID, "tooltip").is_displayed())
    assert f"place {gen.places[2]}" in browser.find_element(By.ID, "tooltip-text").text

    # the place panel: details and the place's frames as thumbnails
    target = gen.places[0]
    browser.find_element(By.CSS_SELECTOR, f'#nodes .node[data-id="{target}"] circle').click()
    _wait(browser, lambda d: d.find_element(By.ID, "detail-title").text.startswith(f"Place {target}"))
    assert "kitchen" in browser.find_element(By.ID, "detail-title").text
    assert "start of the tour" in browser.find_element(By.ID, "detail-table").text
    n_frames = gen.frame_places.count(target)
    _wait(browser, lambda d: d.execute_script(
        "const i=[...document.querySelectorAll('#detail-frames img')];"
        "return i.length === arguments[0] && i.every(x => x.complete && x.naturalWidth === 160);", min(n_frames, 24)))
    assert browser.find_element(By.ID, "frames-count").text == f"{min(n_frames, 24)} of {n_frames} frame(s)"
    shown = [int(x.get_attribute("data-frame")) for x in browser.find_elements(By.CSS_SELECTOR, "#detail-frames img")]
    assert shown == [f for f, p in zip(gen.frames, gen.frame_places, strict=True) if p == target][:24]
    assert not browser.find_element(By.ID, "edit-save").is_enabled()  # no token typed

    # search by label and by note
    search = browser.find_element(By.ID, "search")
    for text in ("KITCHEN", "start of the"):
        search.clear()
        search.send_keys(text)
        _wait(browser, lambda d: d.find_element(By.ID, "search-count").text == "1 match")
        assert [int(g.get_attribute("data-id")) for g in browser.find_elements(By.CSS_SELECTOR, "#nodes .node.match")] \
            == [target]
    search.clear()
    search.send_keys("no such place")
    _wait(browser, lambda d: d.find_element(By.ID, "search-count").text == "0 matches")
    search.clear()
    search.send_keys(" ")
    search.clear()

    # the time range: places seen between t0 and t1 (checked against the graph API)
    nodes = _get(server.url + "/api/v1/graph")["nodes"]
    lo, hi = min(n["first_seen"] for n in nodes), max(n["last_seen"] for n in nodes)
    _set_range(browser, 400, 700)
    t0, t1 = lo + (hi - lo) * 0.4, lo + (hi - lo) * 0.7
    want = {n["id"] for n in nodes if n["last_seen"] >= t0 and n["first_seen"] <= t1}
    assert 0 < len(want) < len(nodes)
    assert _visible_ids(browser) == want
    assert f"{len(want)} of {len(nodes)} places" in browser.find_element(By.ID, "stats").text
    _set_range(browser, 0, 1000)
    assert len(_visible_ids(browser)) == len(nodes)

    # robot selector (not free text) and the robot's track over time
    options = [o.get_attribute("value") for o in Select(browser.find_element(By.ID, "robot")).options]
    assert options == ["", "r1"]
    assert not browser.find_element(By.ID, "track").is_enabled()
    Select(browser.find_element(By.ID, "robot")).select_by_value("r1")
    _wait(browser, lambda d: d.find_element(By.ID, "track").is_enabled())
    browser.find_element(By.ID, "track").click()
    _wait(browser, lambda d: d.find_elements(By.CSS_SELECTOR, "#track-layer polyline.track"))
    line = browser.find_element(By.CSS_SELECTOR, "#track-layer polyline.track")
    assert int(line.get_attribute("data-steps")) == len(_runs(gen.frame_places))
    assert "track of r1" in browser.find_element(By.ID, "legend").text
    ARTIFACTS.mkdir(exist_ok=True)
    browser.save_screenshot(str(ARTIFACTS / "viewer.png"))
    assert (ARTIFACTS / "viewer.png").stat().st_size > 10_000


def test_fleet_map_of_2000_places(fleet, browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    srv, fm = fleet
    _open(browser, srv.url + "/", len(fm.places))
    _check_layout(browser)
    legend = browser.find_elements(By.CSS_SELECTOR, "#legend .robot")
    assert [e.get_attribute("data-robot") for e in legend] == fm.robots
    assert len({e.find_element(By.TAG_NAME, "i").value_of_css_property("background-color") for e in legend}) == 14
    # parallel edges of different kinds between two places are drawn apart (bowed by opposite offsets)
    for a, b in fm.parallel[:20]:
        paths = browser.execute_script(
            "return [...document.querySelectorAll('#edges path.edge')].filter(p => "
            "[p.dataset.source, p.dataset.target].sort().join() === [arguments[0], arguments[1]].map(String).sort()"
            ".join()).map(p => [p.classList[1], Number(p.dataset.offset), p.getAttribute('d')])", a, b)
        kinds = sorted(k for k, _, _ in paths)
        assert kinds == ["revisit", "traversal"], paths
        assert len({o for _, o, _ in paths}) == 2 and all(" Q" in d for _, _, d in paths)
    browser.save_screenshot(str(ARTIFACTS / "viewer-2000.png"))

    robot = "bot03"
    Select(browser.find_element(By.ID, "robot")).select_by_value(robot)
    places_of_robot = _get(srv.url + f"/api/v1/places?robot={robot}&limit=1")["total"]
    _wait(browser, lambda d: len(d.find_elements(By.CSS_SELECTOR, "#nodes .node")) == places_of_robot)
    _check_layout(browser)
    browser.find_element(By.ID, "track").click()
    _wait(browser, lambda d: d.find_elements(By.CSS_SELECTOR, "#track-layer polyline.track"))
    line = browser.find_element(By.CSS_SELECTOR, "#track-layer polyline.track")
    assert int(line.get_attribute("data-steps")) == len(fm.tracks[robot])
    browser.save_screenshot(str(ARTIFACTS / "viewer-2000-track.png"))


def test_viewer_label_edit_with_token(rw_store, browser, gen):
    from selenium.webdriver.common.by import By

    queries = MapQueries(rw_store, None, Settings())
    srv = HttpServer(queries, Settings(port=0)).start()
    try:
        target = gen.places[3]
        browser.get(f"{srv.url}/?place={target}")
        _wait(browser, lambda d: d.find_element(By.ID, "detail-title").text.startswith(f"Place {target}"))
        browser.find_element(By.ID, "token").send_keys("wrong-token")
        label = browser.find_element(By.ID, "edit-label")
        label.clear()
        label.send_keys("loading dock")
        browser.find_element(By.ID, "edit-save").click()
        _wait(browser, lambda d: "invalid bearer token" in d.find_element(By.ID, "edit-status").text)
        assert rw_store.get_place(target).label is None
        tok = browser.find_element(By.ID, "token")
        tok.clear()
        tok.send_keys(TOKEN)
        browser.find_element(By.ID, "edit-save").click()
        _wait(browser, lambda d: "loading dock" in d.find_element(By.ID, "detail-title").text)
        assert rw_store.get_place(target).label == "loading dock"
        text = browser.find_element(By.CSS_SELECTOR, f'#nodes .node[data-id="{target}"] text').text
        assert text == "loading dock"
    finally:
        srv.stop()
