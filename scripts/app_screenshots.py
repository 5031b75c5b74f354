"""README screenshots with headless Chromium: docs/img/app.jpg (the demo after a run on the example pair)
and docs/img/report.jpg (an `oryon report` of the given evaluate runs).

    PYTHONPATH=src python scripts/app_screenshots.py runs/eval/oryon runs/eval/sift
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np

from oryon.app.browser import headless_chromium, running_demo_server
from oryon.evaluation.report import write_report

WIDTH = 1400


def save_jpeg(png: bytes, path: Path, width: int = 1100, max_height: int | None = None) -> None:
    """Screenshot PNG bytes -> JPEG, `width` px wide (cropped to max_height after scaling)."""
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    h = round(image.shape[0] * width / image.shape[1])
    image = cv2.resize(image, (width, h), interpolation=cv2.INTER_AREA)[:max_height]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), image, [cv2.IMWRITE_JPEG_QUALITY, 82])
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KB)")


def page_height(driver) -> int:
    return int(driver.execute_script("return document.documentElement.scrollHeight"))


def app_screenshot(out: Path) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from oryon.app.service import DemoService
    from oryon.config import PipelineConfig

    service = DemoService()
    service.cache.get(PipelineConfig())  # loaded before the first request, as `oryon app` does
    with running_demo_server(service) as url, headless_chromium(WIDTH, 1000) as driver:
        driver.get(url + "/")
        WebDriverWait(driver, 30).until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready") == "1")
        driver.find_element(By.ID, "run").click()
        WebDriverWait(driver, 300).until(lambda d: d.find_element(By.ID, "status").get_attribute("data-state"))
        driver.execute_script("viewer.yaw = 0.6; viewer.pitch = -0.35; viewer.draw();")  # show it is 3D
        driver.set_window_size(WIDTH, min(page_height(driver), 2400))
        save_jpeg(driver.get_screenshot_as_png(), out, max_height=1500)


def report_screenshot(runs: list[str], out: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp, headless_chromium(WIDTH, 1000) as driver:
        html = write_report(runs, Path(tmp) / "report.html")
        driver.get(html.as_uri())
        driver.set_window_size(WIDTH, min(page_height(driver), 3000))
        save_jpeg(driver.get_screenshot_as_png(), out, max_height=1800)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="output folders of `oryon evaluate` for the report")
    ap.add_argument("--out", default="docs/img")
    args = ap.parse_args()
    app_screenshot(Path(args.out) / "app.jpg")
    report_screenshot(args.runs, Path(args.out) / "report.jpg")


if __name__ == "__main__":
    main()
