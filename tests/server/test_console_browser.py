"""The web console in a real browser: headless Chromium (Debian's) driven by Selenium, with a fake
webcam playing y4m videos made from Massey photos.

Teaches three gestures through the Teach page (persons 1-3), then shows person 5's gesture to the
Live page and reads the label; a wrong token, a predict-only token on the Teach page, and a reload
in the middle of a job. Figures (webcam-to-label p50 from the page's own timestamps, time to teach
three gestures) are printed and written to $HAGIL_CONSOLE_FIGURES when set; screenshots of each page
go to $HAGIL_CONSOLE_SCREENSHOTS when set (docs/CONSOLE.md).
"""

from __future__ import annotations

import json
import os
import statistics
import time
from pathlib import Path

import pytest
from console_helpers import bearer, browser, console_server, http_call, photos, require_browser, write_y4m
from hardening_helpers import settings

require_browser()

from selenium.common.exceptions import StaleElementReferenceException  # noqa: E402
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402


def settled(driver, timeout: float, poll_frequency: float = 0.5) -> WebDriverWait:
    """A wait that reads again when the page re-rendered an element while it was being read (the
    pages redraw their lists after each call: a stale element is not a failure, only a retry)."""
    stale = (StaleElementReferenceException,)
    return WebDriverWait(driver, timeout, poll_frequency, ignored_exceptions=stale)


TEACH = "console-teach-0123456789abcdef"
READ = "console-read-0123456789abcdef"
GESTURES = ("a", "b", "l")
TEACHERS = (1, 2, 3)
STRANGER = 4
SHOTS = os.environ.get("HAGIL_CONSOLE_SCREENSHOTS")
pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("console-browser")
    tokens = [
        {"name": "teacher", "token": TEACH, "roles": ["teach"]},
        {"name": "reader", "token": READ, "roles": ["predict"]},
    ]
    config = settings(
        tmp,
        server={"console_port": 0},
        security={"tokens": tokens},
        model_defaults={"strategy_params": {}},  # the real training defaults: a user's wait
        # an incremental job long enough to reload the page in (a first class alone trains nothing)
        models={"reload": {"strategy_params": {"epochs_first": 3, "epochs_incremental": 1500}}},
    )
    with console_server(config) as (srv, port):
        yield srv, port, tmp


def video(tmp: Path, gesture: str, people: tuple[int, ...], limit: int = 10) -> Path:
    path = tmp / f"{gesture}-{'-'.join(map(str, people))}.y4m"
    if not path.exists():
        write_y4m(path, photos(gesture, people, limit))
    return path


def landmarks(cls: str) -> dict:
    from hardening_helpers import hands

    return {"dims": 3, "values": hands(cls).ravel().tolist()}


def text(d, element_id: str) -> str:
    return d.find_element(By.ID, element_id).text


def sign_in(d, port: int, token: str, model: str, page: str) -> None:
    d.get(f"http://127.0.0.1:{port}/#{page}")
    d.find_element(By.ID, "model").clear()
    d.find_element(By.ID, "model").send_keys(model)
    d.find_element(By.ID, "token").send_keys(token)
    d.find_element(By.ID, "token-save").click()


def shot(d, name: str) -> None:
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        d.save_screenshot(str(Path(SHOTS) / f"{name}.png"))


def record(d, kept_at_least: int = 20, seconds: float = 12.0) -> str:
    """Hold the record button until enough frames are kept (or ``seconds`` pass); the summary."""
    try:
        settled(d, 60).until(lambda d: "frames/s" in text(d, "teach-fps"))  # frames flowing
    except Exception:
        raise AssertionError(f"no frames on the Teach page: {text(d, 'status')!r}") from None
    hold = d.find_element(By.ID, "teach-hold")
    ActionChains(d).click_and_hold(hold).perform()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        kept = text(d, "teach-kept").split(" ")[0]
        if kept.isdigit() and int(kept) >= kept_at_least:
            break
        time.sleep(0.1)
    ActionChains(d).release(hold).perform()
    return text(d, "teach-kept")


def teach_on_page(d, name: str, timeout: float = 120) -> int:
    d.find_element(By.ID, "teach-name").clear()
    d.find_element(By.ID, "teach-name").send_keys(name)
    d.find_element(By.ID, "teach-submit").click()

    def done(d):
        confirm = d.find_element(By.ID, "teach-confirm")
        if confirm.is_displayed():  # the confusability warning, before anything is committed
            confirm.click()
        return d.find_element(By.ID, "teach-result").get_attribute("data-version") or (
            text(d, "teach-progress") == "failed" and "failed"
        )

    out = settled(d, timeout, poll_frequency=0.1).until(done)
    assert out != "failed", text(d, "status")
    return int(out)


def look_at_models_and_classes(d, version: int) -> None:
    """The Models page lists the versions with their lineage; Classes draws the exemplar hands."""
    d.get(d.current_url.split("#")[0] + "#models")
    settled(d, 30).until(
        lambda d: len(d.find_elements(By.CSS_SELECTOR, "#versions-list tbody tr")) == version
    )
    rows = d.find_elements(By.CSS_SELECTOR, "#versions-list tbody tr")
    assert rows[0].text.startswith(f"{version} (current) add a, b, l (+l)")
    assert len(d.find_elements(By.CSS_SELECTOR, "button.rollback")) == version - 1
    shot(d, "models")
    d.get(d.current_url.split("#")[0] + "#classes")
    settled(d, 30).until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#classes-list .card")) == 3)
    drawn = [c.get_attribute("data-hands") for c in d.find_elements(By.CSS_SELECTOR, "#classes-list canvas")]
    assert all(int(n) > 0 for n in drawn), drawn  # exemplar skeletons from the stored landmarks
    shot(d, "classes")


def evaluate_from_the_webcam(d, truth: str) -> None:
    """Evaluate: webcam frames with their true class; the matrix has an unknown column."""
    d.get(d.current_url.split("#")[0] + "#evaluate")
    d.find_element(By.ID, "eval-camera").click()
    d.find_element(By.ID, "eval-label").send_keys(truth)
    d.find_element(By.ID, "eval-capture").click()
    settled(d, 90).until(lambda d: "hands" in text(d, "eval-summary"))
    header = [c.text for c in d.find_elements(By.CSS_SELECTOR, "#eval-confusion thead td")]
    assert header[-2:] == ["unknown", "no hand"] and set(GESTURES) <= set(header), header
    assert d.find_element(By.CSS_SELECTOR, "#eval-confusion tbody tr td").text == truth
    shot(d, "evaluate")


def test_teach_three_gestures_then_label_a_strangers_gesture(console):
    srv, port, tmp = console
    model = "robot-1"
    user_seconds, kept = [], {}
    for gesture in GESTURES:
        d = browser(video(tmp, gesture, TEACHERS))
        try:
            sign_in(d, port, TEACH, model, "teach")
            t0 = time.monotonic()
            kept[gesture] = record(d)
            version = teach_on_page(d, gesture)
            user_seconds.append(time.monotonic() - t0)
            shot(d, "teach")
            if gesture == GESTURES[-1]:
                look_at_models_and_classes(d, version)
        finally:
            d.quit()
    status, versions, _ = http_call(port, "/v1/ListVersions", {"modelId": model}, bearer(TEACH))
    assert status == 200
    assert versions["versions"][-1]["classNames"] == list(GESTURES)
    assert int(versions["versions"][-1]["version"]) == version

    stranger = GESTURES[0]
    d = browser(video(tmp, stranger, (STRANGER,), limit=10))
    try:
        sign_in(d, port, READ, model, "live")
        settled(d, 90, poll_frequency=0.2).until(
            lambda d: d.execute_script("return window.hagilLive.latencies.length") >= 40
        )
        labels = d.execute_script("return window.hagilLive.labels")
        latencies = d.execute_script("return window.hagilLive.latencies")[5:]  # after the stream warmed up
        shot(d, "live")
        shown = text(d, "live-label")
        evaluate_from_the_webcam(d, stranger)
    finally:
        d.quit()
    p50 = statistics.median(latencies)
    figures = {
        "teach_seconds_per_gesture": [round(s, 1) for s in user_seconds],
        "teach_seconds_total": round(sum(user_seconds), 1),
        "kept": kept,
        "live_label": shown,
        "live_label_share": round(labels.count(stranger) / len(labels), 2),
        "live_closest_share": round(
            [lab.removeprefix("unknown (closest: ").removesuffix(")") for lab in labels].count(stranger)
            / len(labels),
            2,
        ),
        "webcam_to_label_ms_p50": round(p50, 1),
        "webcam_to_label_ms_p90": round(sorted(latencies)[int(0.9 * len(latencies))], 1),
        "frames": len(latencies),
    }
    print("console figures:", json.dumps(figures))
    if os.environ.get("HAGIL_CONSOLE_FIGURES"):
        Path(os.environ["HAGIL_CONSOLE_FIGURES"]).write_text(json.dumps(figures, indent=1))
    # the stranger's gesture, on the page: the label, or "unknown (closest: it)" where the open-set
    # threshold calls the new person's hand unknown (the share called known is in the figures)
    closest = [lab.removeprefix("unknown (closest: ").removesuffix(")") for lab in labels]
    assert closest.count(stranger) / len(closest) >= 0.8, labels
    assert sum(user_seconds) <= 60, figures
    assert p50 <= 100, figures


def test_a_wrong_token_is_refused_on_the_page(console):
    srv, port, tmp = console
    d = browser(None)
    try:
        sign_in(d, port, "not-a-token-0123456789abcdef", "robot-1", "models")
        settled(d, 30).until(lambda d: "401" in text(d, "status"))
        assert "invalid token" in text(d, "status") and "check the token" in text(d, "status")
        assert not d.find_elements(By.CSS_SELECTOR, "#models-list tbody tr")
        # the token is kept for this tab only, in sessionStorage, never in the URL or a cookie
        assert (
            d.execute_script("return sessionStorage.getItem('hagil.token')") == "not-a-token-0123456789abcdef"
        )
        assert "not-a-token" not in d.current_url and not d.get_cookies()
    finally:
        d.quit()


def test_a_predict_only_token_cannot_teach_from_the_page(console):
    srv, port, tmp = console
    before = [(m.model_id, m.num_versions) for m in srv.manager.registry.list_models()]
    d = browser(video(tmp, "b", TEACHERS))
    try:
        sign_in(d, port, READ, "robot-2", "teach")
        kept = record(d, kept_at_least=6)  # DetectHands is the predict role's: landmarks are drawn
        assert int(kept.split(" ")[0]) >= 5, kept
        d.find_element(By.ID, "teach-name").send_keys("b")
        d.find_element(By.ID, "teach-submit").click()
        settled(d, 60).until(lambda d: "403" in text(d, "status"))
        assert "'reader' may not call AddClass: it needs the 'teach' role" in text(d, "status")
        assert not d.find_element(By.ID, "teach-result").get_attribute("data-version")
    finally:
        d.quit()
    assert [(m.model_id, m.num_versions) for m in srv.manager.registry.list_models()] == before


def test_a_reload_in_the_middle_of_a_job_follows_it_to_its_end(console):
    srv, port, tmp = console
    model = "reload"
    body = {"modelId": model, "classes": [{"name": n, "landmarks": landmarks(n)} for n in ("x", "y")]}
    assert http_call(port, "/v1/AddClass", body, bearer(TEACH))[0] == 200
    d = browser(video(tmp, "l", TEACHERS))
    try:
        sign_in(d, port, TEACH, model, "teach")
        record(d, kept_at_least=10)
        d.find_element(By.ID, "teach-name").send_keys("l")
        d.find_element(By.ID, "teach-submit").click()
        settled(d, 60, poll_frequency=0.05).until(
            lambda d: d.find_element(By.ID, "teach-progress").get_attribute("data-stage") == "TRAINING"
        )
        d.refresh()
        status, jobs, _ = http_call(port, "/v1/ListJobs", {"modelId": model}, bearer(TEACH))
        assert jobs["jobs"][0]["state"] in ("QUEUED", "RUNNING"), jobs  # still running after the reload
        settled(d, 10).until(lambda d: "job " in text(d, "teach-progress"))  # followed with GetJob
        version = settled(d, 180, poll_frequency=0.2).until(
            lambda d: d.find_element(By.ID, "teach-result").get_attribute("data-version")
        )
        shot(d, "teach-after-reload")
    finally:
        d.quit()
    status, jobs, _ = http_call(port, "/v1/ListJobs", {"modelId": model}, bearer(TEACH))
    assert [j["state"] for j in jobs["jobs"]] == ["COMMITTED"] * 2  # not dropped, not sent twice
    assert jobs["jobs"][0]["version"] == version == "2"


def test_class_edits_and_rollback_from_the_pages(console):
    srv, port, tmp = console
    model = "edits"
    body = {
        "modelId": model,
        "classes": [{"name": n, "landmarks": landmarks(n)} for n in ("x", "y", "z", "w")],
    }
    assert http_call(port, "/v1/AddClass", body, bearer(TEACH))[0] == 200
    d = browser(None)
    try:
        sign_in(d, port, TEACH, model, "classes")

        def card(name):
            return d.find_element(By.CSS_SELECTOR, f'#classes-list .card[data-class="{name}"]')

        def classes():
            return [
                c.get_attribute("data-class") for c in d.find_elements(By.CSS_SELECTOR, "#classes-list .card")
            ]

        settled(d, 30).until(lambda d: classes() == ["x", "y", "z", "w"])
        card("x").find_element(By.CLASS_NAME, "rename-to").send_keys("x2")
        card("x").find_element(By.CLASS_NAME, "rename").click()
        settled(d, 30).until(lambda d: "x2" in classes())
        card("y").find_element(By.CLASS_NAME, "merge-pick").click()
        card("z").find_element(By.CLASS_NAME, "merge-pick").click()
        d.find_element(By.ID, "merge-into").send_keys("yz")
        d.find_element(By.ID, "merge-run").click()
        settled(d, 30).until(lambda d: "yz" in classes())
        card("w").find_element(By.CLASS_NAME, "remove").click()
        d.switch_to.alert.accept()  # "Remove class w?"
        settled(d, 30).until(lambda d: sorted(classes()) == ["x2", "yz"])
        d.get(f"http://127.0.0.1:{port}/#models")
        settled(d, 30).until(lambda d: d.find_elements(By.CSS_SELECTOR, 'button.rollback[data-version="1"]'))
        d.find_element(By.CSS_SELECTOR, 'button.rollback[data-version="1"]').click()
        settled(d, 30).until(lambda d: "rolled back to 1" in text(d, "status"))
    finally:
        d.quit()
    status, out, _ = http_call(port, "/v1/ListVersions", {"modelId": model}, bearer(TEACH))
    ops = [v["operation"] for v in out["versions"]]
    assert ops == ["add", "rename", "merge", "remove", "rollback"], ops
    assert out["versions"][-1]["classNames"] == ["x", "y", "z", "w"] and out["versions"][-1]["current"]


def test_the_pages_frame_selection_is_the_clients(console):
    """js/hands.js keeps the same frames as hagil_client.teaching.FrameSelector."""
    import numpy as np

    from hagil_client.teaching import FrameSelector

    _, port, _ = console
    rng = np.random.default_rng(7)
    base = rng.uniform(0.2, 0.8, (21, 3))
    frames = []
    for i in range(60):  # one hand moving by steps of various size, some frames with none or two
        step = base + rng.normal(0, 0.001 * (1 + i % 5), (21, 3))
        frames.append([] if i % 13 == 5 else [step, step + 0.1] if i % 17 == 3 else [step])
    py = FrameSelector()
    kept_py = [py.offer([type("H", (), {"landmarks": h})() for h in f]) for f in frames]
    d = browser(None)
    try:
        d.get(f"http://127.0.0.1:{port}/#models")
        kept_js = d.execute_async_script(
            "const [frames, done] = arguments;"
            "import('/static/js/hands.js').then((m) => { const s = new m.FrameSelector();"
            " done(frames.map((f) => s.offer(f))); });",
            [[h.tolist() for h in f] for f in frames],
        )
    finally:
        d.quit()
    assert kept_js == kept_py and py.stats.too_similar > 10 and py.stats.kept > 10
