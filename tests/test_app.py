"""`oryon app` in a real headless Chromium: the example pair gives the pose of `oryon estimate`, bad input
shows a message in the page and the next request still works; plus the request parsing on its own."""
import base64
import json

import numpy as np
import pytest

from oryon.app.browser import find_chromium, headless_chromium, running_demo_server
from oryon.app.service import DemoService, EstimateRequest, parse_override_lines
from oryon.cli import main
from oryon.demo import example_dir
from oryon.errors import OryonInputError

requires_browser = pytest.mark.skipif(find_chromium() is None, reason="Debian chromium + chromium-driver not installed")


def test_override_lines_and_request_errors():
    assert parse_override_lines("registration.icp=true\n\n  # a comment\nmask_threshold=0.4  # lower\n") == [
        "registration.icp=true", "mask_threshold=0.4"]
    req = EstimateRequest.from_json({"prompt": "mug", "mask_threshold": "0.3", "solver": "ransac",
                                     "overrides": "matching.max_matches=123"})
    cfg = req.config()
    assert (cfg.mask_threshold, cfg.registration.solver, cfg.matching.max_matches) == (0.3, "ransac", 123)
    paper = EstimateRequest.from_json({"prompt": "mug", "profile": "paper", "solver": "ransac"}).config()
    assert (paper.mask_refine, paper.registration.solver) == ("none", "ransac")  # the form's field wins
    assert DemoService().example_defaults()["profiles"]["paper"]["solver"] == "spectral"
    for payload, message in (({"prompt": " "}, "prompt is empty"),
                             ({"prompt": "mug", "mask_threshold": "high"}, "mask threshold must be a number"),
                             ({"prompt": "mug", "anchor": {"depth": {"name": "d.png", "data": "%%%"}}}, "not valid base64"),
                             ({"prompt": "mug", "overrides": "matching.nope=1"}, "unknown config key"),
                             ({"prompt": "mug", "profile": "quick"}, "unknown profile")):
        with pytest.raises(OryonInputError, match=message):
            EstimateRequest.from_json(payload).config()


def test_uploaded_files_are_read_like_estimate_reads_them():
    """An uploaded intrinsics file in another accepted form ({fx, fy, cx, cy} + a depth scale field)
    gives the same view as the example's BOP camera entry; a broken upload names the user's file."""
    from oryon.app.service import load_request_views

    cam = json.loads((example_dir() / "anchor_camera.json").read_text())
    K = np.asarray(cam["cam_K"]).reshape(3, 3)
    fxfy = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    upload = {"name": "K.json", "data": base64.b64encode(json.dumps(fxfy).encode()).decode()}
    req = EstimateRequest.from_json({"prompt": "shoe", "anchor": {"intrinsics": upload, "depth_scale": cam["depth_scale"]}})
    anchor, query = load_request_views(req)
    ref, _ = load_request_views(EstimateRequest.from_json({"prompt": "shoe"}))
    np.testing.assert_allclose(anchor.K, ref.K)
    np.testing.assert_allclose(anchor.depth, ref.depth)
    bad = {"name": "my_depth.png", "data": base64.b64encode(b"not a png").decode()}
    with pytest.raises(OryonInputError, match="anchor: .*my_depth.png") as err:
        load_request_views(EstimateRequest.from_json({"prompt": "shoe", "anchor": {"depth": bad}}))
    assert "oryon-app-" not in str(err.value)  # no temp path in the message


def test_app_command_on_a_busy_port_is_an_input_error(capsys):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        assert main(["app", "--port", str(busy.getsockname()[1])]) == 2
    assert "cannot listen on 127.0.0.1:" in capsys.readouterr().err


def test_malformed_requests_answer_one_line_and_the_server_keeps_serving():
    """A body that is not JSON, or JSON that is not an object, answers 400 with one line (no traceback);
    the server then still answers, and serves no file outside its folders."""
    import urllib.error
    import urllib.request

    with running_demo_server() as url:
        for body, status, words in ((b"[1, 2]", 400, "must be a JSON object"), (b"{oops", 400, "not JSON")):
            req = urllib.request.Request(url + "/api/estimate", data=body, headers={"Content-Type": "application/json"})
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(req, timeout=30)
            assert err.value.code == status
            answer = json.loads(err.value.read())
            assert words in answer["error"] and "\n" not in answer["error"]
        with urllib.request.urlopen(url + "/api/defaults", timeout=30) as resp:
            assert json.loads(resp.read())["prompt"]
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(url + "/static/..%2Fservice.py", timeout=30)
        assert err.value.code == 404


@pytest.fixture(scope="module")
def page():
    """(driver, base URL, service) with the demo server and Chromium running; both stopped after."""
    service = DemoService()
    with running_demo_server(service) as url, headless_chromium() as driver:
        yield driver, url, service


def _run_and_wait(driver, timeout=180):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    status = driver.find_element(By.ID, "status")
    driver.execute_script("arguments[0].dataset.state = ''", status)
    driver.find_element(By.ID, "run").click()
    WebDriverWait(driver, timeout).until(lambda d: status.get_attribute("data-state") in ("done", "error"))
    return status.get_attribute("data-state")


def _page_pose(driver) -> np.ndarray:
    from selenium.webdriver.common.by import By

    text = driver.find_element(By.ID, "pose-matrix").text
    return np.array([[float(v) for v in line.split()] for line in text.strip().splitlines()])


@requires_browser
def test_example_pair_in_the_browser_matches_estimate(page, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    driver, url, service = page
    driver.get(url + "/")
    WebDriverWait(driver, 30).until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready") == "1")
    info = json.loads((example_dir() / "example.json").read_text())
    assert driver.find_element(By.ID, "prompt").get_attribute("value") == info["prompt"]
    assert _run_and_wait(driver) == "done", driver.find_element(By.ID, "error").text
    pose_page = _page_pose(driver)

    d = example_dir()
    args = ["estimate", "--prompt", info["prompt"], "--out", str(tmp_path / "est")]
    for side in ("anchor", "query"):
        args += [f"--{side}-rgb", str(d / f"{side}_rgb.png"), f"--{side}-depth", str(d / f"{side}_depth.png"),
                 f"--{side}-intrinsics", str(d / f"{side}_camera.json")]
    assert main(args) == 0
    T_cli = np.asarray(json.loads((tmp_path / "est" / "pose.json").read_text())["T_aq"])
    np.testing.assert_allclose(pose_page, T_cli, atol=1.5e-3)  # the page prints 3 decimals

    # the results: three pictures, a pose.json to download, and a 3D view with points drawn
    for img in ("img-masks", "img-matches", "img-pose"):
        assert driver.execute_script(f"return document.getElementById('{img}').naturalWidth") > 100
    href = driver.find_element(By.ID, "download").get_attribute("href")
    downloaded = driver.execute_async_script(
        "fetch(arguments[0]).then(r => r.json()).then(arguments[1])", href)
    np.testing.assert_allclose(np.asarray(downloaded["T_aq"]), T_cli, atol=1e-6)
    lit = driver.execute_script("""
        const c = document.getElementById('viewer'), px = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let objects = 0, anchorObject = 0;
        for (let i = 0; i < px.length; i += 4) {
          if (px[i] === 255 && px[i + 1] === 200 && px[i + 2] === 0) objects++;
          if (px[i] === 0 && px[i + 1] === 200 && px[i + 2] === 255) anchorObject++;
        }
        return [objects, anchorObject];""")
    assert min(lit) > 200, lit  # both object clouds are visible in the 3D view
    assert service.cache.loads == 1
    from selenium.webdriver.support.ui import Select

    Select(driver.find_element(By.ID, "profile")).select_by_visible_text("paper")
    assert driver.find_element(By.ID, "solver").get_attribute("value") == "spectral"  # the profile's, shown
    assert [e for e in driver.get_log("browser") if e["level"] == "SEVERE"] == []  # no script errors


@requires_browser
def test_bad_input_shows_a_message_and_the_next_request_works(page, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    driver, url, service = page
    driver.get(url + "/")
    WebDriverWait(driver, 30).until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready") == "1")
    bad = tmp_path / "broken_depth.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n this is not an image")
    driver.find_element(By.CSS_SELECTOR, "#query [name=depth]").send_keys(str(bad))
    assert _run_and_wait(driver) == "error"
    error = driver.find_element(By.ID, "error")
    assert error.is_displayed()
    assert "query: cannot read depth image: broken_depth.png" in error.text
    assert "Traceback" not in driver.page_source

    driver.find_element(By.ID, "back-to-example").click()  # back to the example's files
    driver.find_element(By.ID, "overrides").send_keys("registration.no_such_key=1")
    assert _run_and_wait(driver) == "error"
    assert "unknown config key 'registration.no_such_key'" in driver.find_element(By.ID, "error").text

    driver.find_element(By.ID, "overrides").clear()
    driver.find_element(By.ID, "overrides").send_keys("registration.solver=ransac\nmatching.max_matches=200")
    assert _run_and_wait(driver) == "done", driver.find_element(By.ID, "error").text
    assert not driver.find_element(By.ID, "error").is_displayed()
    assert "registration.solver=ransac" in driver.find_element(By.ID, "status").text
    assert driver.find_element(By.ID, "pose-summary").text
    assert service.cache.loads <= 1  # settings changes reuse the loaded network
