"""The web viewer in headless Chromium (Selenium + Debian chromium-driver) against a server holding the generated
map: the rendered node count, the details panel after a click, label editing with the token. Screenshots go to
artifacts/ (gitignored)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest

from api.http_transport import HttpServer
from api.query import MapQueries

from .conftest import TOKEN, Settings

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "artifacts"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--window-size=1280,800"]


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
    drv.set_page_load_timeout(30)
    yield drv
    drv.quit()
    shutil.rmtree(profile, ignore_errors=True)


def _wait(drv, cond, timeout=15.0):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(drv, timeout).until(cond)


def test_viewer_renders_graph_and_details(server, browser, gen):
    from selenium.webdriver.common.by import By

    browser.get(server.url + "/")
    _wait(browser, lambda d: len(d.find_elements(By.CSS_SELECTOR, "#nodes .node")) > 0)
    nodes = browser.find_elements(By.CSS_SELECTOR, "#nodes .node")
    assert len(nodes) == len(gen.places)
    edges = browser.find_elements(By.CSS_SELECTOR, "#edges line.edge")
    assert len(edges) == sum(len(v) for v in gen.edges.values())
    kinds = {e.get_attribute("class").split()[1] for e in edges}
    assert kinds == {"traversal", "revisit", "operator"}
    # colours by kind come from the stylesheet
    colours = {k: browser.execute_script(
        f"return getComputedStyle(document.querySelector('line.edge.{k}')).stroke") for k in kinds}
    assert len(set(colours.values())) == 3
    assert f"{len(gen.places)} places" in browser.find_element(By.ID, "stats").text

    target = gen.places[0]
    node = browser.find_element(By.CSS_SELECTOR, f'#nodes .node[data-id="{target}"]')
    node.find_element(By.TAG_NAME, "circle").click()
    _wait(browser, lambda d: d.find_element(By.ID, "detail-title").text.startswith(f"Place {target}"))
    assert "kitchen" in browser.find_element(By.ID, "detail-title").text
    table = browser.find_element(By.ID, "detail-table").text
    assert "start of the tour" in table and "visits" in table
    neighbours = browser.find_element(By.ID, "detail-neighbours").text
    assert "revisit" in neighbours and "traversal" in neighbours
    # the thumbnail and the reconstruction images loaded (naturalWidth > 0)
    _wait(browser, lambda d: d.execute_script(
        "const a=document.getElementById('detail-thumb'), b=document.getElementById('detail-recon');"
        "return a.complete && a.naturalWidth > 0 && b.complete && b.naturalWidth > 0;"))
    assert "selected" in node.get_attribute("class")
    # no token typed: editing is disabled
    assert not browser.find_element(By.ID, "edit-save").is_enabled()
    ARTIFACTS.mkdir(exist_ok=True)
    browser.save_screenshot(str(ARTIFACTS / "viewer.png"))
    assert (ARTIFACTS / "viewer.png").stat().st_size > 10_000


def test_viewer_hover_shows_thumbnail(server, browser, gen):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    browser.get(server.url + "/")
    _wait(browser, lambda d: len(d.find_elements(By.CSS_SELECTOR, "#nodes .node")) == len(gen.places))
    node = browser.find_element(By.CSS_SELECTOR, f'#nodes .node[data-id="{gen.places[2]}"] circle')
    ActionChains(browser).move_to_element(node).perform()
    _wait(browser, lambda d: d.find_element(By.ID, "tooltip").is_displayed())
    _wait(browser, lambda d: d.execute_script(
        "const i=document.getElementById('tooltip-img'); return i.complete && i.naturalWidth === 160;"))
    assert f"place {gen.places[2]}" in browser.find_element(By.ID, "tooltip-text").text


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
        ARTIFACTS.mkdir(exist_ok=True)
        browser.save_screenshot(str(ARTIFACTS / "viewer-edit.png"))
    finally:
        srv.stop()
