"""The place words in the web viewer (headless Chromium, as tests/api/test_api_browser.py): the place panel's words
section against the API, the search box (a word highlights its places, Enter selects the best-scoring one) and
an operator pinning / hiding words with the token."""

from __future__ import annotations

import json
import urllib.request

import pytest

from api.http_transport import HttpServer
from api.query import MapQueries

from .conftest import TOKEN, Settings
from .test_api_browser import _wait, browser  # noqa: F401 - the module's browser session

pytestmark = pytest.mark.browser


def _get(url: str):
    with urllib.request.urlopen(url, timeout=30) as r:
        return json.loads(r.read())


def test_words_in_the_viewer(rw_store, browser, gen):  # noqa: F811 - the imported fixture
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    srv = HttpServer(MapQueries(rw_store, None, Settings()), Settings(port=0)).start()
    try:
        target = gen.places[2]
        browser.get(f"{srv.url}/?place={target}")
        _wait(browser, lambda d: d.find_element(By.ID, "detail-title").text.startswith(f"Place {target}"))
        detail = _get(f"{srv.url}/api/v1/places/{target}")
        want = [w["word"] for w in detail["word_scores"]]
        assert want
        _wait(browser, lambda d: [li.get_attribute("data-word")
                                  for li in d.find_elements(By.CSS_SELECTOR, "#detail-words li")] == want)
        assert browser.find_element(By.ID, "words-description").text == detail["description"]
        assert browser.find_element(By.ID, "words-count").text == f"from {detail['word_frames']} frame(s)"
        buttons = browser.find_elements(By.CSS_SELECTOR, "#detail-words button")
        assert buttons and not any(b.is_enabled() for b in buttons)  # no token: no edits
        assert not browser.find_element(By.ID, "word-pin-save").is_enabled()

        # search: a word highlights the places that have it; Enter selects the best-scoring one (the API's first)
        word = detail["words"][0]
        ranked = _get(f"{srv.url}/api/v1/places?word={urllib.request.quote(word)}&limit=1")["places"]
        have = {n["id"] for n in _get(f"{srv.url}/api/v1/graph")["nodes"] if word in " · ".join(n["words"])}
        search = browser.find_element(By.ID, "search")
        search.send_keys(word)
        _wait(browser, lambda d: {int(g.get_attribute("data-id"))
                                  for g in d.find_elements(By.CSS_SELECTOR, "#nodes .node.match")} == have)
        browser.find_element(By.ID, "place")  # (the panel stays)
        first = gen.places[0]
        browser.execute_script("document.querySelector(`#nodes .node[data-id=\"${arguments[0]}\"] circle`)"
                               ".dispatchEvent(new MouseEvent('click', {bubbles: true}))", first)
        _wait(browser, lambda d: d.find_element(By.ID, "detail-title").text.startswith(f"Place {first}"))
        search.send_keys(Keys.ENTER)
        best = ranked[0]["id"]
        _wait(browser, lambda d: d.find_element(By.ID, "detail-title").text.startswith(f"Place {best}"))
        search.clear()

        # an operator: pin a word the frames did not give, hide the best automatic one
        browser.get(f"{srv.url}/?place={target}")
        _wait(browser, lambda d: d.find_element(By.ID, "detail-title").text.startswith(f"Place {target}"))
        browser.find_element(By.ID, "token").send_keys(TOKEN)
        _wait(browser, lambda d: d.find_element(By.ID, "word-pin-save").is_enabled())
        pin = browser.find_element(By.ID, "word-pin")
        pin.send_keys("Purple Walls")
        browser.find_element(By.ID, "word-pin-save").click()
        _wait(browser, lambda d: d.find_element(By.CSS_SELECTOR, "#detail-words li").get_attribute("data-word")
              == "purple walls")
        top = detail["words"][0]
        browser.find_element(By.CSS_SELECTOR, f'#detail-words li[data-word="{top}"] button:nth-of-type(2)').click()
        _wait(browser, lambda d: "hidden" in d.find_element(
            By.CSS_SELECTOR, f'#detail-words li[data-word="{top}"]').get_attribute("class"))
        assert rw_store.place_words(target).states == {"purple walls": "pinned", top: "hidden"}
        assert pin.get_attribute("value") == ""
        pin.send_keys("kitchen")
        browser.find_element(By.ID, "word-pin-save").click()
        _wait(browser, lambda d: "unknown word 'kitchen'" in d.find_element(By.ID, "words-status").text)
    finally:
        srv.stop()
