"""The report and the batch index in headless Chromium: the page is not blank and every image loaded."""

from __future__ import annotations

import pytest
from fake_result import make_result

from pipeline.report import write_report
from pipeline.report.browser import check_page, find_chromium, page_problems
from pipeline.report.html import page


@pytest.fixture(scope="module")
def chromium():
    if find_chromium() is None:
        pytest.fail("chromium is not installed: run `make setup` (Debian package chromium)")


def test_report_loads_every_image(chromium, tmp_path, monkeypatch):
    """A synthetic result here; tests/batch/test_batch_luigid.py checks real reports and a real index."""
    monkeypatch.setenv("WIR3D_CACHE", str(tmp_path / "cache"))
    out, _ = make_result(tmp_path)
    assert page_problems(write_report(out), tmp_path / "report.png") == []


def test_report_of_a_textured_result_shows_albedo_and_texture_lines(chromium, tmp_path, monkeypatch):
    import base64
    import io
    import re

    import numpy as np
    from PIL import Image

    monkeypatch.setenv("WIR3D_CACHE", str(tmp_path / "cache"))
    out, _ = make_result(tmp_path, textured=True)
    report = write_report(out)
    assert page_problems(report, tmp_path / "report.png") == []
    html = report.read_text()
    for what in ("albedo", "texture lines"):
        srcs = re.findall(rf'<img src="(data:image/png;base64,[^"]+)" alt="{what} \d+">', html)
        assert len(srcs) == 6, what
    lines = re.findall(r'<img src="data:image/png;base64,([^"]+)" alt="texture lines 0">', html)[0]
    ink = 1.0 - np.asarray(Image.open(io.BytesIO(base64.b64decode(lines))).convert("L"), np.float32) / 255.0
    rows = np.nonzero(ink.max(axis=1) > 0.5)[0]
    assert len(rows) and np.abs(rows - ink.shape[0] / 2).max() <= 2  # the colour border, not the outline


def test_the_check_sees_a_broken_image(chromium, tmp_path):
    bad = tmp_path / "bad.html"
    bad.write_text(page("broken", '<p>text</p><img src="data:image/png;base64,AAAA" alt="broken one">'))
    c = check_page(bad)
    assert c.images == "failed" and c.bad == "broken one"
